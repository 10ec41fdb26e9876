import numpy as np
import pytest

from core import eigen_basis, metrics
from core.shapes import ball_tet_mesh, box_tet_mesh, twisted_bar
from core.spectral_metrics import (
    boundary_trace_reconstruction_error,
    eigenvalue_relative_difference,
    fmap_laplacian_commutativity,
    fmap_orthogonality,
    geodesic_distances,
    geodesic_distortion,
    offset_difference,
    spectrum_comparison,
    weyl_compensate,
)


def test_eigenvalue_differences_by_hand():
    a = np.array([0.0, 1.0, 2.0, 4.0])
    b = np.array([0.0, 1.1, 2.0, 3.0])
    assert np.allclose(eigenvalue_relative_difference(a, b), [0.1, 0.0, 0.25])
    assert np.allclose(offset_difference(a, b), [0.1, 0.1, 1.0])
    assert np.allclose(weyl_compensate([0, 4.0], 3), [0, 8.0])
    assert np.allclose(weyl_compensate([0, 4.0], 2), [0, 4.0])


def test_weyl_compensated_offsets_are_flat_for_volumes():
    res = spectrum_comparison(box_tet_mesh(10), box_tet_mesh(10, (1.0, 1.0, 1.0)), k=40)
    assert np.allclose(res["relative"], 0, atol=1e-9)
    lam = weyl_compensate(res["evals_m"], 3)
    # lambda^(3/2) grows about linearly (Weyl): compare the slopes of the two halves
    first = np.polyfit(np.arange(1, 20), lam[1:20], 1)[0]
    second = np.polyfit(np.arange(20, 40), lam[20:40], 1)[0]
    assert 0.5 < first / second < 2.0


def test_ground_truth_map_of_same_mesh_is_identity_up_to_sign():
    mesh = ball_tet_mesh(6)
    b = eigen_basis(mesh, 10)
    C = b.functions.T @ (b.mass @ b.functions)
    assert fmap_orthogonality(C) < 1e-12
    assert fmap_laplacian_commutativity(C, b.evals, b.evals) < 1e-12


def test_ground_truth_map_of_a_deformation_is_nearly_orthogonal():
    rest, bent = twisted_bar((16, 4, 4), twist=0.3)
    ba, bb = eigen_basis(rest, 10), eigen_basis(bent, 10)
    C = bb.functions.T @ (bb.mass @ ba.functions)
    assert fmap_orthogonality(C) < 0.2
    swapped = C[::-1]
    assert fmap_laplacian_commutativity(C, ba.evals, bb.evals) < fmap_laplacian_commutativity(
        swapped, ba.evals, bb.evals
    )


def test_boundary_trace_reconstruction_error_in_unit_range_and_decreasing():
    mesh = ball_tet_mesh(8)
    vol = eigen_basis(mesh, 60)
    surf = eigen_basis(mesh.boundary.surface, 20)
    traces = vol.boundary_trace(mesh.boundary.vertex_ids)
    means = []
    for k in (10, 20, 40, 60):
        err = boundary_trace_reconstruction_error(traces[:, :k], surf.functions, surf.mass)
        assert np.all(err >= -1e-12) and np.all(err <= 1 + 1e-12)
        means.append(err.mean())
    assert all(a >= b - 1e-12 for a, b in zip(means, means[1:]))
    assert means[-1] < 0.5 * means[0]


def test_dijkstra_distances_on_convex_box():
    mesh = box_tet_mesh(6)
    d = geodesic_distances(mesh, 0)[0]
    euclid = np.linalg.norm(mesh.vertices - mesh.vertices[0], axis=1)
    assert np.all(d >= euclid - 1e-12)
    assert d.max() <= euclid.max() * np.sqrt(3) + 1e-9  # path along axis-aligned edges at worst
    surf = mesh.boundary.surface
    ds = geodesic_distances(surf, 0)[0]
    far = np.argmax(np.linalg.norm(surf.vertices - surf.vertices[0], axis=1))
    assert ds[far] >= np.linalg.norm(surf.vertices[far] - surf.vertices[0]) - 1e-12


def test_geodesic_distortion_zero_for_isometry():
    mesh = box_tet_mesh(4)
    d = geodesic_distances(mesh, [0, 5])
    pairs = np.array([[0, 10, 10], [1, 20, 20]])
    assert np.allclose(geodesic_distortion(d, d, pairs), 0)
    assert np.allclose(geodesic_distortion(d, 2 * d, pairs), 1)
    with pytest.raises(Exception, match="source vertices"):
        geodesic_distances(mesh, [mesh.n_vertices])


def test_orientation_reversal_tells_rotations_from_mirror_images():
    from scipy.spatial import cKDTree

    from core import TriMesh, VolFMapsError
    from core.shapes import icosphere

    sphere = icosphere(3)
    v = sphere.vertices * [1.0, 0.8, 0.6]
    ellipsoid = TriMesh(v, sphere.faces)
    ident = np.arange(len(v))
    tree = cKDTree(v)
    half_turn = tree.query(v * [-1, -1, 1])[1]  # rotation by pi about z: orientation-preserving
    mirror = tree.query(v * [-1, 1, 1])[1]  # reflection in x
    assert metrics.orientation_reversal(ident, ellipsoid, ellipsoid) == 0.0
    assert metrics.orientation_reversal(half_turn, ellipsoid, ellipsoid) < 0.02
    assert metrics.orientation_reversal(mirror, ellipsoid, ellipsoid) > 0.98
    inward = TriMesh(v, sphere.faces[:, ::-1])  # inward-wound copies change nothing
    assert metrics.orientation_reversal(ident, inward, ellipsoid) == 0.0
    assert metrics.orientation_reversal(mirror, ellipsoid, inward) > 0.98
    collapsed = np.zeros(len(v), dtype=int)  # every face maps to one vertex: nothing to judge
    assert np.isnan(metrics.orientation_reversal(collapsed, ellipsoid, ellipsoid))
    with pytest.raises(VolFMapsError, match="one entry per target vertex"):
        metrics.orientation_reversal(ident[:-1], ellipsoid, ellipsoid)
    with pytest.raises(VolFMapsError, match="vertex indices"):
        metrics.orientation_reversal(ident + 1, ellipsoid, ellipsoid)


def test_cycle_distance_is_zero_for_inverse_maps_and_the_round_trip_otherwise():
    from core import TriMesh, VolFMapsError
    from core.shapes import icosphere

    sphere = icosphere(3)
    n = sphere.n_vertices
    ident = np.arange(n)
    shuffle = np.random.default_rng(0).permutation(n)
    assert metrics.cycle_distance(shuffle, np.argsort(shuffle), sphere, sphere) == 0.0
    # everything sent to vertex 0 and back to 0: the mean distance to vertex 0, here and there
    collapse = np.zeros(n, dtype=int)
    to_zero = np.linalg.norm(sphere.vertices - sphere.vertices[0], axis=1).mean() / np.sqrt(sphere.area)
    assert metrics.cycle_distance(collapse, collapse, sphere, sphere) == pytest.approx(to_zero, rel=1e-12)
    # one direction the identity, the other a collapse: both round trips are the collapse
    assert metrics.cycle_distance(ident, collapse, sphere, sphere) == pytest.approx(to_zero, rel=1e-12)
    big = TriMesh(sphere.vertices * 3.0, sphere.faces)  # scaled copies: the distance is scale-free
    assert metrics.cycle_distance(collapse, collapse, sphere, big) == pytest.approx(to_zero, rel=1e-12)
    with pytest.raises(VolFMapsError, match="shapes"):
        metrics.cycle_distance(ident[:-1], ident, sphere, sphere)
    with pytest.raises(VolFMapsError, match="vertex indices"):
        metrics.cycle_distance(ident + 1, ident, sphere, sphere)
