"""Working-resolution proxies (core.proxy): dense inputs matched on decimated stand-ins, maps lifted back.

Known correspondences on generated shapes: a dense bumpy blob and a smooth deformation of it (same
vertex numbering), so the truth is the identity at every vertex.
"""

import numpy as np
import pytest

import core
from core import MatchOptions, VolFMapsError, match
from core.pointmap import farthest_point_sampling
from core.proxy import decimate, lift_vertex_map, make_proxies, relax_on
from core.shapes import icosphere, subdivide

pytest.importorskip("fast_simplification")


def _shape_quality(mesh):
    v, f = mesh.vertices, mesh.faces
    e = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2)
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) / 2
    return 4 * np.sqrt(3) * area / (e**2).sum(axis=1)


@pytest.fixture(scope="module")
def pair():
    sphere = icosphere(5)  # 10,242 vertices
    x, y, z = sphere.vertices.T
    blob = sphere.vertices * np.column_stack([1.6 + 0.3 * np.tanh(3 * x), 1.0 + 0.25 * y**2, 0.7 + 0.2 * z])[:, :3]
    source = core.TriMesh(blob, sphere.faces)
    bx, by, bz = blob.T
    bent = np.column_stack([bx, by + 0.25 * bx**2, bz + 0.1 * np.sin(2 * by)])
    return source, core.TriMesh(bent, sphere.faces)


def test_decimated_proxy_is_on_the_input_and_well_shaped():
    """Midpoint subdivision makes flat regions, where quadric decimation alone leaves slivers; the relaxed proxy
    lies on the input and its worst triangle is far from degenerate."""
    dense = subdivide(icosphere(3), 2)  # 10,242 vertices, flat patches
    raw, _ = decimate(dense, 1500)
    assert 1300 <= raw.n_vertices <= 1700
    relaxed = relax_on(raw, dense)
    assert _shape_quality(relaxed).min() > 10 * _shape_quality(raw).min()
    assert (_shape_quality(relaxed) < 0.1).mean() < 0.01
    from core.proxy import sliver_share
    assert sliver_share(relaxed) == pytest.approx((_shape_quality(relaxed) < 0.1).mean())
    assert sliver_share(raw) > sliver_share(relaxed)
    from core.tetrahedralize import locate_on_surface
    assert locate_on_surface(relaxed.vertices, dense)[2].max() < 1e-9


def test_remeshed_proxy_of_a_very_flat_input_has_no_slivers():
    """Subdivided four times, a sphere is flat patches of 256 triangles: smoothing alone leaves slivers (bad
    connectivity), flips and smoothing together leave none, on the input, still a closed sphere."""
    from core.proxy import remesh_on, sliver_share
    from core.tetrahedralize import locate_on_surface

    dense = subdivide(icosphere(2), 4)  # 40,962 vertices
    raw, _ = decimate(dense, 1500)
    smoothed, remeshed = relax_on(raw, dense), remesh_on(raw, dense)
    assert sliver_share(smoothed) > 0.01
    assert sliver_share(remeshed) == 0.0
    assert _shape_quality(remeshed).min() > 10 * _shape_quality(smoothed).min()
    assert len(remeshed.faces) == len(raw.faces)
    assert remeshed.n_vertices - len(remeshed.edges()) + len(remeshed.faces) == 2
    assert locate_on_surface(remeshed.vertices, dense)[2].max() < 1e-9


def test_lifting_a_proxy_identity_gives_the_identity(pair):
    """Two shapes with one numbering get proxies with one numbering (the source's proxy carried through the
    shared faces); the proxy identity lifts to a map within about one proxy edge of the identity."""
    source, target = pair
    proxies = make_proxies(source, target, 2000, same_numbering=True)
    assert np.array_equal(proxies[0].surface.faces, proxies[1].surface.faces)
    lifted = lift_vertex_map(np.arange(proxies[1].surface.n_vertices), proxies[1], target, proxies[0], source)
    err = np.linalg.norm(source.vertices[lifted] - source.vertices, axis=1)
    edge = np.linalg.norm(np.diff(proxies[0].surface.vertices[proxies[0].surface.faces[:, :2]], axis=1), axis=2)
    assert err.mean() < 0.3 * edge.mean()
    assert np.median(err) < 0.05 * edge.mean()


def test_shapes_sharing_a_mesh_get_proxies_sharing_a_mesh(pair, monkeypatch):
    """Without being told the correspondence: the target's proxy is the source's carried to the target's pose
    (so the one-to-one refinement runs on them), it lies on the target and folds no more than an independent
    decimation; a "pose" that would fold it gets an independent proxy instead."""
    from core.pipeline import shared_mesh
    from core.proxy import MAX_CARRIED_FOLDED, carry_proxy
    from core.tetrahedralize import locate_on_surface

    source, target = pair
    proxies = make_proxies(source, target, 2000)
    assert shared_mesh(proxies[0].surface, proxies[1].surface)
    assert locate_on_surface(proxies[1].surface.vertices, target)[2].max() < 1e-9
    _, folded = carry_proxy(proxies[0].surface, source, target)
    assert folded < 0.005
    # the same faces listed in another order and rewound: the same mesh, carried alike
    relisted = core.TriMesh(target.vertices, target.faces[::-1, ::-1])
    assert carry_proxy(proxies[0].surface, source, relisted)[1] == folded
    assert shared_mesh(*(p.surface for p in make_proxies(source, relisted, 2000)))
    scrambled = core.TriMesh(target.vertices[np.random.default_rng(0).permutation(target.n_vertices)], target.faces)
    assert carry_proxy(proxies[0].surface, source, scrambled)[1] > MAX_CARRIED_FOLDED
    monkeypatch.setattr(core.proxy, "MAX_CARRIED_FOLDED", -1.0)  # as if it folded: decimated on its own
    assert not shared_mesh(*(p.surface for p in make_proxies(source, target, 2000)))


def test_match_on_proxies_is_as_accurate_as_full_resolution(pair):
    """Landmarks on a 10k-vertex pair: proxies of 2k vertices give about the full-resolution error, on every
    input vertex, and a placed volume without inverted tets."""
    source, target = pair
    ids = farthest_point_sampling(source.vertices, 6)
    lm = np.column_stack([ids, ids])
    # the landmarks' own map on both (the registration, kept on this pair that lies alike, has no rounds)
    full = match(source, target, MatchOptions(correspondence="landmarks", landmarks=lm, working_vertices=None,
                                               transfer_volume=False, bijective_iterations=0, registered_start=False))
    proxy = match(source, target, MatchOptions(correspondence="landmarks", landmarks=lm, working_vertices=2000,
                                               registered_start=False))
    assert proxy.surface_map.shape == (target.n_vertices,)
    assert proxy.source_surface_map.shape == (source.n_vertices,)
    assert proxy.diagnostics["proxy"]["source_vertices"] < 2500
    assert proxy.diagnostics["one_to_one"]["iterations"] > 0  # the proxies share one mesh, as the inputs do

    def error(r):
        return np.linalg.norm(source.vertices[r.surface_map] - source.vertices, axis=1).mean()

    diagonal = np.linalg.norm(np.ptp(source.vertices, axis=0))
    assert error(full) < 0.02 * diagonal  # the map is right
    assert error(proxy) < 1.5 * error(full) + 0.005 * diagonal
    assert proxy.diagnostics["flipped_tets"] == 0
    assert proxy.transferred_volume.n_vertices == proxy.source_tets.n_vertices
    assert proxy.source_embedding.interpolate(proxy.source_basis.functions[:, :3]).shape == (source.n_vertices, 3)


def test_working_vertices_is_validated():
    for bad in (50, "8000", 1.5, True):
        with pytest.raises(VolFMapsError, match="working_vertices"):
            MatchOptions(working_vertices=bad).validated()
