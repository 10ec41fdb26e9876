"""Property-based checks of the element operators on random tetrahedra."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from core.mesh import tet_signed_volumes
from core.operators import tet_cotangent_stiffness, tet_mass

coords = arrays(np.float64, (4, 3), elements=st.floats(-10, 10, allow_nan=False, width=64))


@settings(max_examples=200, deadline=None)
@given(coords)
def test_single_tet_stiffness_is_the_p1_gram_of_gradients(v):
    t = np.array([[0, 1, 2, 3]])
    vol = abs(tet_signed_volumes(v, t)[0])
    scale = np.ptp(v, axis=0).max()
    if scale < 1e-3 or vol < 1e-3 * scale**3:
        return  # near-degenerate: the operator rejects these through check_elements()
    S = tet_cotangent_stiffness(v, t).toarray()
    J = (v[1:] - v[0]).T
    g = np.linalg.inv(J)
    grads = np.vstack([-g.sum(axis=0), g])
    assert np.allclose(S, vol * grads @ grads.T, rtol=1e-8, atol=1e-10 * np.abs(S).max())
    assert np.allclose(S.sum(axis=1), 0, atol=1e-9 * np.abs(S).max())
    assert np.linalg.eigvalsh(S).min() > -1e-9 * np.abs(S).max()
    assert np.isclose(tet_mass(v, t).sum(), vol, rtol=1e-12)


# ------------------------------------------------------------------------------------------------
# robustness: any option value and any damaged mesh give a result or a VolFMapsError, nothing else

_ANY = st.one_of(st.none(), st.booleans(), st.integers(-5, 500), st.floats(allow_nan=True, allow_infinity=True),
                 st.text(max_size=8), st.lists(st.integers(-3, 30), max_size=4))
_FIELDS = ["correspondence", "basis", "space", "n_eigen", "k_init", "k_final", "zoomout_step", "zoomout",
           "fast_samples", "n_descriptors", "descriptor_subsample", "orientation_weight", "icp_iterations",
           "preset", "edge_length_fac", "mass", "orthoprods_k", "transfer_volume", "placement", "untangle",
           "retry_mirrored", "landmarks"]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(_FIELDS), _ANY)
def test_any_option_value_is_accepted_or_refused_with_a_clear_error(name, value):
    from core import MatchOptions, VolFMapsError

    try:
        MatchOptions(**{name: value}).validated()
    except VolFMapsError as exc:
        assert len(str(exc)) >= 20


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(0, 12), st.just(3)),
              elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
       arrays(np.int64, st.tuples(st.integers(0, 12), st.just(3)), elements=st.integers(-2, 14)))
def test_damaged_triangle_meshes_are_refused_with_a_clear_error(vertices, faces):
    from core import TriMesh, VolFMapsError

    try:
        mesh = TriMesh(vertices, faces)
    except VolFMapsError as exc:
        assert len(str(exc)) >= 20
        return
    assert np.isfinite(mesh.vertices).all() and (mesh.faces < mesh.n_vertices).all()


def test_a_match_on_tiny_tet_meshes_with_random_options_never_escapes():
    """A quick end-to-end sweep: random valid-looking options on a small pair; only VolFMapsError may escape."""
    from core import MatchOptions, VolFMapsError, match
    from core.shapes import twisted_bar

    rest, bent = twisted_bar((6, 2, 2))
    rng = np.random.default_rng(0)
    for _ in range(6):
        options = MatchOptions(n_eigen=int(rng.integers(3, 40)), k_final=int(rng.integers(2, 40)),
                               k_init=int(rng.integers(1, 20)), correspondence=str(rng.choice(["auto", "identity"])),
                               space=str(rng.choice(["surface", "volume"])), basis=str(rng.choice(["lbo", "cmh"])))
        try:
            r = match(rest, bent, options)
        except VolFMapsError as exc:
            assert len(str(exc)) >= 20
            continue
        assert np.isfinite(r.transferred_volume.vertices).all()
        assert r.surface_map.min() >= 0 and r.surface_map.max() < r.source_surface.n_vertices
