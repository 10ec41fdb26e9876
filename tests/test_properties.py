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
           "retry_mirrored", "landmarks", "working_vertices", "multi_start", "landmark_weight", "full_coverage",
           "bijective_iterations", "assignment_candidates",
           "candidate_rings"]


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
    for _ in range(10):
        options = MatchOptions(n_eigen=int(rng.integers(3, 40)), k_final=int(rng.integers(2, 40)),
                               k_init=int(rng.integers(1, 20)), correspondence=str(rng.choice(["auto", "identity"])),
                               space=str(rng.choice(["surface", "volume"])), basis=str(rng.choice(["lbo", "cmh"])),
                               untangle=bool(rng.integers(2)), placement=str(rng.choice(["auto", "boundary", "alg1"])),
                               full_coverage=bool(rng.integers(2)))
        try:
            r = match(rest, bent, options)
        except VolFMapsError as exc:
            assert len(str(exc)) >= 20
            continue
        assert np.isfinite(r.transferred_volume.vertices).all()
        assert r.surface_map.min() >= 0 and r.surface_map.max() < r.source_surface.n_vertices


# ------------------------------------------------------------------------------------------------
# readers and fTetWild: damaged files and damaged surfaces give a mesh or a VolFMapsError

_FORMATS = [".off", ".obj", ".ply", ".stl", ".mesh"]


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(_FORMATS), st.sampled_from(["truncate", "flip bytes", "garbage line", "empty"]),
       st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_damaged_mesh_files_are_read_or_refused_clearly(suffix, damage, where, seed):
    import tempfile
    from pathlib import Path

    import core
    from core.shapes import icosphere

    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"mesh{suffix}"
        core.write_mesh(path, icosphere(1))
        blob = bytearray(path.read_bytes())
        at = int(where * len(blob))
        if damage == "truncate":
            blob = blob[:at]
        elif damage == "flip bytes":
            for i in rng.integers(0, len(blob), size=8):
                blob[i] = int(rng.integers(0, 256))
        elif damage == "garbage line":
            blob[at:at] = b"\n1e999 nan -7 x 3.5.5\n"
        else:
            blob = bytearray()
        path.write_bytes(bytes(blob))
        try:
            mesh = core.read_mesh(path)
        except core.VolFMapsError as exc:
            assert len(str(exc)) >= 20
            return
        assert np.isfinite(mesh.vertices).all()
        cells = mesh.tets if isinstance(mesh, core.TetMesh) else mesh.faces
        assert cells.size == 0 or (cells.min() >= 0 and cells.max() < mesh.n_vertices)


@settings(max_examples=8, deadline=None)
@given(st.floats(0.0, 0.5), st.floats(0.0, 0.6), st.booleans(), st.booleans(), st.integers(0, 2**31 - 1))
def test_tetrahedralize_on_damaged_surfaces_gives_valid_tets_or_a_clear_error(noise, dropped, duplicate, flip, seed):
    import core
    from core.shapes import icosphere

    rng = np.random.default_rng(seed)
    sphere = icosphere(2)
    v = sphere.vertices + noise * rng.normal(size=sphere.vertices.shape)
    f = sphere.faces[rng.random(len(sphere.faces)) >= dropped]
    if duplicate:
        f = np.vstack([f, f[: len(f) // 3]])
    if flip and len(f):
        f = f.copy()
        f[::2] = f[::2, ::-1]
    try:
        tets, embedding = core.tetrahedralize(core.TriMesh(v, f), "draft")
    except core.VolFMapsError as exc:
        assert len(str(exc)) >= 20
        return
    assert np.isfinite(tets.vertices).all()
    assert (tets.signed_volumes > 0).all()
    assert embedding.face.shape == (len(v),)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 60), st.integers(1, 70), st.integers(0, 2**32 - 1),
       st.sampled_from([1e-200, 1e-6, 1.0, 1e8, 1e300]))
def test_sparse_assignment_is_a_permutation_between_the_optimum_and_its_backbone(n, candidates, seed, scale):
    from scipy.optimize import linear_sum_assignment

    from core.bijective import sparse_assignment

    rng = np.random.default_rng(seed)
    cost = rng.random((n, n)) ** 3 * scale  # many near-zero costs
    if seed % 3 == 0:
        cost = np.round(cost / scale * 4) * scale  # ties
    backbone = rng.permutation(n)
    p2p = sparse_assignment(cost, candidates, backbone)
    assert np.array_equal(np.sort(p2p), np.arange(n))
    rows, cols = linear_sum_assignment(cost)
    total, best, start = (cost[np.arange(n), p].sum() for p in (p2p, cols[np.argsort(rows)], backbone))
    assert best * (1 - 1e-9) - 1e-300 <= total <= start * (1 + 1e-9) + 1e-300
