"""Retopology at wrap quality: the source mesh on the target surface, relaxed."""

import numpy as np
import pytest
from conftest import data_file

from core import MatchOptions, TriMesh, match, mend_defects, read_mesh, wrap, wrap_defects
from core.errors import VolFMapsError
from core.pointmap import farthest_point_sampling
from core.shapes import box_surface, icosphere
from core.wrapping import facing_images, wrap_quality


def _normals(mesh):
    V, F = mesh.vertices, mesh.faces
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def test_wrap_of_a_same_connectivity_pair_lands_on_the_truth():
    sphere = icosphere(3)
    target = TriMesh(sphere.vertices * [1.4, 1.0, 0.7], sphere.faces)
    r = match(sphere, target, MatchOptions(correspondence="identity", transfer_volume=False, n_eigen=60, k_final=40))
    wrapped = wrap(r)
    assert np.array_equal(wrapped.faces, sphere.faces)
    error = np.linalg.norm(wrapped.vertices - target.vertices, axis=1).mean()
    assert error < 0.01  # measured 0.0068: relaxation slides vertices a little; the target's size is ~1.4
    q = wrap_quality(wrapped, target, _normals(target))
    assert q["max_surface_distance"] < 1e-6 and q["flipped_faces"] == 0.0 and q["min_vertex_distance"] > 1e-3


def test_wrap_on_faust_removes_most_collapses_and_flips():
    """FAUST 089 -> 090 with 5 landmarks. With nearest-neighbour maps, snapping to the matched vertices (the old
    Retopologize) flipped 29% of the faces and collapsed vertices onto each other. The default map is now
    one-to-one (FAUST shares a template): snapped, no two vertices meet and 7.1% of the faces flip; after wrap
    (30 steps, normal-aware projection) the error is 0.0081 m and 0.24-0.41% of the faces flip (1.4% with the old
    12 steps and nearest-point projection), every vertex on the surface, the closest pair 3.9e-5 of the
    diagonal apart: issue 12's bars (0.015 m, 1e-3, 1e-5, 0.5%). Since session 31 (the target's basis at the source's
    size) the map is 0.0079 m off and the wrap flipped 1.01% of the faces: a strip of one hand's fingers sent by the
    map to the facing side of the next finger. Images that face against their neighbourhood's rotation are re-snapped
    (``facing_images``): 0.33% since session 32. Two vertices the projection put on one point are moved apart on the
    surface (the closest pair 3.9e-5)."""
    folder = data_file("surface/faust/tr_reg_089.off").parent
    src, tgt = read_mesh(folder / "tr_reg_089.off"), read_mesh(folder / "tr_reg_090.off")
    lm = farthest_point_sampling(tgt.vertices, 5)
    r = match(src, tgt, MatchOptions(correspondence="landmarks", landmarks=np.column_stack([lm, lm]),
                                     transfer_volume=False))
    snapped = TriMesh(tgt.vertices[r.source_surface_map], src.faces)
    how: dict = {}
    wrapped = wrap(r, stats=how)
    unmended = wrap(r, mend_steps=0)
    before, after = (wrap_quality(m, tgt, _normals(tgt)) for m in (snapped, wrapped))
    # mending lowers the flags and does not buy that with faces flipped against the truth
    assert how["defects"] < how["defects_before_mend"] == int(wrap_defects(unmended, tgt, src).sum())
    assert after["flipped_faces"] <= wrap_quality(unmended, tgt, _normals(tgt))["flipped_faces"]
    assert r.diagnostics["initial_map_kept"] == "20"  # two poses: the registration guided by the landmarks is not
    # compared (registration_residual measured 0.69, above LANDMARK_REGISTRATION_RESIDUAL)
    assert r.diagnostics["one_to_one"]["iterations"] >= 1
    assert before["min_vertex_distance"] > 0.0 and before["flipped_faces"] > 0.03
    assert after["max_surface_distance"] < 1e-3 and after["min_vertex_distance"] > 1e-5
    assert after["flipped_faces"] <= 0.005  # issue 12's bar; 0.33% (0.41% until session 31, 1.01% in it)
    error = np.linalg.norm(wrapped.vertices - tgt.vertices, axis=1).mean()
    assert error < 0.0100


def test_mend_defects_unfolds_a_vertex_pushed_over_its_neighbour():
    """A sphere laid on itself at twice the size, one vertex pushed over a neighbour (two faces fold): mending brings
    it back towards its place and leaves no defect, moving only the fold's vertices and their ring; with no step it
    changes nothing, and it refuses positions that do not fit the faces."""
    sphere = icosphere(3)
    target = TriMesh(sphere.vertices * 2.0, sphere.faces)
    P = target.vertices.copy()
    neighbour = sphere.faces[np.flatnonzero((sphere.faces == 0).any(axis=1))[0]]
    u = int(neighbour[neighbour != 0][0])
    pushed = 2.0 * P[u] - P[0]
    P[0] = 2.0 * pushed / np.linalg.norm(pushed)
    folded = wrap_defects(TriMesh(P, sphere.faces), target, sphere)
    assert folded.sum() >= 2
    how: dict = {}
    mended = mend_defects(P, sphere.faces, target.vertices, target, stats=how)
    assert how == {"defects_before_mend": int(folded.sum()), "defects": 0}
    assert not wrap_defects(TriMesh(mended, sphere.faces), target, sphere).any()
    edge = np.linalg.norm(P[u] - target.vertices[0])
    off = [np.linalg.norm(Q[0] - target.vertices[0]) for Q in (P, mended)]
    assert off[1] < 0.6 * off[0]  # mending stops once nothing is folded: measured 0.24 from 0.48 (one edge)
    assert np.allclose(np.linalg.norm(mended, axis=1), 2.0, atol=0.02)  # on the target (its flat faces)
    far = np.linalg.norm(target.vertices - target.vertices[0], axis=1) > 6 * edge
    assert np.array_equal(mended[far], P[far])
    assert np.array_equal(mend_defects(P, sphere.faces, target.vertices, target, steps=0), P)
    with pytest.raises(VolFMapsError, match="positions and rest"):
        mend_defects(P[:-1], sphere.faces, target.vertices, target)


def test_wrap_of_a_messy_surface_stays_finite():
    """One vertex per face corner (an unwelded export) plus a zero-area face on three coincident vertices: the
    cotangent weights there are not finite and, before the fix, the solve was singular (trimesh_wallhole.obj
    in the add-on sweep)."""
    sphere = icosphere(2)
    corners = sphere.vertices[sphere.faces].reshape(-1, 3)
    vertices = np.vstack([corners, np.repeat(corners[:1], 3, axis=0)])
    faces = np.vstack([np.arange(len(corners)).reshape(-1, 3), len(corners) + np.arange(3)[None]])
    messy = TriMesh(vertices, faces)
    target = TriMesh(vertices * [1.2, 1.0, 0.9], faces)
    r = match(messy, target, MatchOptions(correspondence="identity", transfer_volume=False, n_eigen=40, k_final=30))
    wrapped = wrap(r, iterations=10)
    assert np.isfinite(wrapped.vertices).all()
    assert wrap_quality(wrapped, target)["max_surface_distance"] < 1e-6


def test_wrap_refuses_bad_settings():
    sphere = icosphere(2)
    r = match(sphere, sphere, MatchOptions(correspondence="identity", transfer_volume=False, n_eigen=30, k_final=20))
    with pytest.raises(Exception, match="iterations"):
        wrap(r, pull=float("nan"))


def test_wrap_defects_finds_a_flipped_and_a_collapsed_face():
    sphere = icosphere(2)
    target = TriMesh(sphere.vertices * 2.0, sphere.faces)
    assert not wrap_defects(target, target, sphere).any()  # the sphere on itself, at twice the size
    flipped = sphere.faces.copy()
    flipped[7] = flipped[7, ::-1]
    assert np.flatnonzero(wrap_defects(TriMesh(target.vertices, flipped), target)).tolist() == [7]
    collapsed = target.vertices.copy()
    a, b, c = sphere.faces[3]
    collapsed[a] = collapsed[b] + 1e-3 * (collapsed[c] - collapsed[b])  # face 3 nearly a segment
    defects = wrap_defects(TriMesh(collapsed, sphere.faces), target, sphere)
    assert defects[3]
    # a face of no area on the source (three coincident vertices of a messy export) is not the wrap's defect
    vertices = np.vstack([sphere.vertices, np.repeat(sphere.vertices[:1], 3, axis=0)])
    faces = np.vstack([sphere.faces, sphere.n_vertices + np.arange(3)[None]])
    messy = TriMesh(vertices, faces)
    assert not wrap_defects(TriMesh(vertices * 2.0, faces), target, messy).any()
    assert wrap_defects(TriMesh(vertices * 2.0, faces), target)[-1]  # without the source it counts as collapsed
    with pytest.raises(VolFMapsError, match="same faces"):
        wrap_defects(target, target, TriMesh(sphere.vertices, flipped))


def test_images_sent_across_a_thin_gap_are_brought_back_to_the_side_that_faces_right():
    """A slab 0.05 thick: 25 vertices in the middle of its top sent to the bottom vertex under them (what a spectral
    map does between two fingers) face against their neighbourhood's rotation and come back, each to the vertex
    above it; every other image is kept, and a target oriented inside out is judged with its normals reversed."""
    slab = box_surface((2.0, 2.0, 0.05), 8)
    V = slab.vertices
    top = np.flatnonzero((V[:, 2] > 0.049) & (np.abs(V[:, 0] - 1) < 0.6) & (np.abs(V[:, 1] - 1) < 0.6))
    below = np.argmin(np.linalg.norm(V[top][:, None] * [1, 1, 0] - V[None], axis=2), axis=1)
    assert len(top) == 25 and np.all(V[below, 2] == 0)
    images = np.arange(slab.n_vertices)
    images[top] = below
    assert np.array_equal(facing_images(slab, slab, images), np.arange(slab.n_vertices))
    inside_out = TriMesh(V, slab.faces[:, ::-1])
    assert np.array_equal(facing_images(slab, inside_out, np.arange(slab.n_vertices)), np.arange(slab.n_vertices))


def test_wrap_starts_from_the_map_without_a_placed_volume_and_on_a_tie():
    """``start="auto"`` compares the two starts only where the match placed a volume, and keeps the matched
    vertices, without relaxing the volume, when they leave no defect (the identity map of a sphere)."""
    sphere = icosphere(3)
    target = TriMesh(sphere.vertices * [1.4, 1.0, 0.7], sphere.faces)
    flat = match(sphere, target, MatchOptions(correspondence="identity", transfer_volume=False, n_eigen=60,
                                              k_final=40))
    how: dict = {}
    wrapped = wrap(flat, stats=how)
    assert how == {"steps_at_choice": 30, "start": "map", "defects_before_mend": 0, "defects": 0}
    assert np.array_equal(wrapped.vertices, wrap(flat, start="map").vertices)
    with pytest.raises(VolFMapsError, match="placed volume"):
        wrap(flat, start="volume")
    with pytest.raises(VolFMapsError, match="start must be one of"):
        wrap(flat, start="surface")
    placed = match(sphere, target, MatchOptions(correspondence="identity", n_eigen=60, k_final=40))
    how = {}
    wrapped = wrap(placed, stats=how)
    assert how == {"steps_at_choice": 10, "defects_at_choice": {"map": 0}, "start": "map", "defects_before_mend": 0,
                   "defects": 0}  # the volume not needed
    assert np.array_equal(wrapped.vertices, wrap(placed, start="map").vertices)
    through_volume = wrap(placed, start="volume")  # the tets' resolution: close, not exact
    assert 0.0 < np.linalg.norm(through_volume.vertices - target.vertices, axis=1).mean() < 0.05
    assert not wrap_defects(through_volume, target, sphere).any()


def test_wrap_of_cat_onto_lion_starts_through_the_placed_volume():
    """Cat (7,207 vertices) -> lion (5,000), automatic: the map sends several cat vertices to one lion vertex, and
    from those snapped images 57% of the faces start collapsed or flipped; relaxed, 1,318 of 14,410 stay flagged.
    Carried through the placed volume (never inverted) the start folds 4-5% and the wrap flags 354-468 (four
    fTetWild draws), and lies closer to the approximate truth (0.0329-0.0331 against 0.0342 x sqrt(area)).
    Mending (:func:`mend_defects`) then unfolds most of what is left: 440 -> 136 in one run (the map's start
    1,318 -> 193), at the same error."""
    folder = data_file("surface/lion_cat/cat-00.off").parent
    cat, lion = read_mesh(folder / "cat-00.off"), read_mesh(folder / "lion-00.off")
    truth = np.loadtxt(folder / "lion2cat", dtype=np.int64).ravel()  # line i: the cat vertex of lion vertex i
    r = match(cat, lion)
    from_map = wrap(r, start="map", mend_steps=0)
    unmended = wrap(r, mend_steps=0)
    how: dict = {}
    wrapped = wrap(r, stats=how)
    assert how["start"] == "volume"
    flagged = [int(wrap_defects(w, lion, cat).sum()) for w in (from_map, unmended, wrapped)]
    assert flagged[1] <= 0.5 * flagged[0], flagged  # measured 0.27-0.36 x
    assert flagged[2] <= 0.5 * flagged[1], flagged  # measured 0.31 x
    errors = [np.linalg.norm(w.vertices[truth] - lion.vertices, axis=1).mean() / np.sqrt(lion.area)
              for w in (from_map, unmended, wrapped)]
    assert errors[1] <= 1.02 * errors[0] and errors[2] <= 1.02 * errors[1], errors


def test_a_volume_that_carries_vertices_nowhere_leaves_the_map(monkeypatch):
    """A placed volume whose carried points are not finite: ``"auto"`` keeps the map, ``"volume"`` says why it
    cannot start there (both with the map judged defective, so the volume start is reached)."""
    from core import wrapping

    sphere = icosphere(2)
    placed = match(sphere, TriMesh(sphere.vertices * [1.2, 1.0, 0.8], sphere.faces),
                   MatchOptions(correspondence="identity", n_eigen=40, k_final=30))
    monkeypatch.setattr(wrapping, "transfer_points", lambda result, points: np.full(points.shape, np.nan))
    monkeypatch.setattr(wrapping, "wrap_defects", lambda wrapped, target, rest=None: np.ones(wrapped.n_faces, bool))
    how: dict = {}
    wrapped = wrap(placed, stats=how)
    assert {k: how[k] for k in ("steps_at_choice", "defects_at_choice", "start")} == \
        {"steps_at_choice": 10, "defects_at_choice": {"map": sphere.n_faces}, "start": "map"}
    assert np.isfinite(wrapped.vertices).all()
    with pytest.raises(VolFMapsError, match="no finite place"):
        wrap(placed, start="volume")
