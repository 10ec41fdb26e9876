"""Rigid self-symmetries of a shape: the proper rotations that carry its vertices onto its vertices.

Intrinsic maps cannot tell a shape from its symmetric copies: on a bar with a square section every quarter turn
about its axis and every end-to-end half turn is an isometry. Where the source has such a symmetry S, a candidate
map m has a twin S o m that fits the descriptors as well; :func:`core.pipeline.match` refines, for each candidate,
the twin that lies nearest to where the shapes lie, and ranks it with the rest
(:attr:`core.MatchOptions.symmetric_starts`). Only proper rotations are looked for: a mirror image reverses
orientation, which the orientation term and the mirrored retry handle.

The search is written here rather than taken from a library: it is 23 candidate rotations (about the principal axes
of the vertex cloud, their bisectors and diagonals), each checked with one k-d tree query.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["rigid_symmetries", "SYMMETRY_TOLERANCE"]

#: A rotation counts as a symmetry when the rotated vertices lie within this share of the mean edge length of a
#: vertex (on average), and no two land on the same one.
SYMMETRY_TOLERANCE = 0.1

#: Turns tried about each principal axis, in degrees.
_ANGLES_DEG = (90.0, 180.0, 270.0)

#: Vertices checked first (a fixed, evenly spread subset): most rotations of a shape without symmetry are
#: ruled out on them, before the query of every vertex.
_PRECHECK_VERTICES = 500


def _rotation(axis: np.ndarray, degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``degrees`` about the unit ``axis`` (Rodrigues)."""
    a = np.radians(degrees)
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


def _turns(axes: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """The rotations tried, in the frame ``axes`` (rows): quarter, half and three-quarter turns about each axis,
    half turns about each bisector of two of them (a square section's diagonals), and third turns about the
    frame's four diagonals (a cube's corners)."""
    turns = [(axis, angle) for axis in axes for angle in _ANGLES_DEG]
    for i in range(3):
        for j in range(i + 1, 3):
            for sign in (1.0, -1.0):
                turns.append(((axes[i] + sign * axes[j]) / np.sqrt(2.0), 180.0))
    for sign_a in (1.0, -1.0):
        for sign_b in (1.0, -1.0):
            diagonal = (sign_a * axes[0] + sign_b * axes[1] + axes[2]) / np.sqrt(3.0)
            turns += [(diagonal, 120.0), (diagonal, 240.0)]
    return turns


def _frame(centred: np.ndarray) -> np.ndarray:
    """(3, 3) rows: the principal axes of the vertices. Where two variances are equal (a square section) their
    plane's axes are undetermined: there the first is the direction to the vertex farthest from the third axis
    (a corner), the second at right angles to both."""
    variances, axes = np.linalg.eigh(centred.T @ centred)
    axes = axes.T
    tie = 1e-6 * max(float(variances.max()), 1e-300)
    for i, j, k in ((0, 1, 2), (1, 2, 0)):
        if abs(variances[i] - variances[j]) <= tie < abs(variances[k] - variances[i]):
            in_plane = centred - np.outer(centred @ axes[k], axes[k])
            far = in_plane[int(np.argmax(np.einsum("ij,ij->i", in_plane, in_plane)))]
            if not np.linalg.norm(far) > 0:  # every vertex on one line: nothing to fix the plane's axes by
                return axes
            first = far / np.linalg.norm(far)
            return np.array([first, np.cross(axes[k], first), axes[k]])
    return axes


def rigid_symmetries(vertices: np.ndarray, mean_edge: float,
                     tolerance: float = SYMMETRY_TOLERANCE) -> list[np.ndarray]:
    """The proper rotations about the centroid that map the vertex set onto itself, as vertex permutations.

    Tried: 90, 180 and 270 degrees about each principal axis of the vertices, 180 degrees about each bisector of two
    principal axes and 120 and 240 degrees about the diagonals of the principal frame: every rotation of a box, a
    square bar or a cube whose faces are aligned with its principal axes. The identity is not returned; rotations
    giving the same permutation are returned once. Where all three variances are equal (a cube, a sphere) the
    principal axes are whatever the eigen-solver returns, and a cube turned away from them is not recognised.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    mean_edge : float
        The mesh's mean edge length, the scale of ``tolerance``.
    tolerance : float
        Mean distance from a rotated vertex to its nearest vertex, as a share of ``mean_edge``.

    Returns
    -------
    list of (n,) int64 ndarrays
        ``S[i]`` is the vertex the symmetry takes vertex ``i`` to; each is a permutation. Empty for shapes
        without such a symmetry (bodies, animals, and as a rule fTetWild's meshes of symmetric shapes, whose
        vertices it does not place symmetrically).
    """
    points = np.asarray(vertices, dtype=np.float64)
    n = len(points)
    if points.ndim != 2 or points.shape[1] != 3 or n < 4 or not np.isfinite(points).all() \
            or not (np.isfinite(mean_edge) and mean_edge > 0):
        return []
    centred = points - points.mean(axis=0)
    tree = cKDTree(centred)
    sample = centred[np.linspace(0, n - 1, min(n, _PRECHECK_VERTICES)).astype(np.int64)]
    limit = tolerance * mean_edge
    found: list[np.ndarray] = []
    seen = {np.arange(n).tobytes()}
    for axis, angle in _turns(_frame(centred)):
        rotation = _rotation(axis, angle)
        if tree.query(sample @ rotation.T)[0].mean() > 2.0 * limit:
            continue
        distance, image = tree.query(centred @ rotation.T)
        if distance.mean() > limit or len(np.unique(image)) != n:
            continue
        key = image.astype(np.int64).tobytes()
        if key not in seen:
            seen.add(key)
            found.append(image.astype(np.int64))
    return found
