"""Landmark pairs: stored on the objects, read with the ``landmark_*`` vertex groups, picked by ray casts.

Clicked landmarks live in the custom property ``volfmaps_landmarks`` of each object, a list of vertex indices:
entry ``k`` of the source pairs with entry ``k`` of the target. Custom properties are saved with the .blend
file and restored by Undo, so pairs survive both. Vertex-group landmarks (groups named ``<prefix>*`` on both
meshes, paired by name) keep working and are used together with the clicked ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from .bridge import BlenderInputError, mesh_triangles, mesh_vertices

STORE = "volfmaps_landmarks"


def stored_landmarks(obj) -> list[int]:
    """The vertex indices clicked on ``obj`` (in pairing order; [] when none)."""
    if obj is None or STORE not in obj.keys():
        return []
    return [int(i) for i in obj[STORE]]


def store_landmarks(obj, indices) -> None:
    """Replace the clicked landmarks of ``obj`` (an empty list removes the property)."""
    indices = [int(i) for i in indices]
    if indices:
        obj[STORE] = indices
    elif STORE in obj.keys():
        del obj[STORE]


def clicked_pairs(source, target) -> np.ndarray:
    """(m, 2) int: the complete clicked pairs (a trailing unpaired click is left out).

    Raises
    ------
    BlenderInputError
        When a stored index is past the end of its mesh (the mesh was edited after the clicks).
    """
    a, b = stored_landmarks(source), stored_landmarks(target)
    m = min(len(a), len(b))
    pairs = np.array([a[:m], b[:m]], dtype=np.int64).T.reshape(-1, 2)
    for column, obj in ((0, source), (1, target)):
        n = len(obj.data.vertices)
        bad = np.flatnonzero((pairs[:, column] < 0) | (pairs[:, column] >= n))
        if bad.size:
            raise BlenderInputError(
                f"landmark {int(bad[0]) + 1} of '{obj.name}' points to vertex {int(pairs[bad[0], column])}, but the "
                f"mesh has {n} vertices (it was edited after the landmarks were placed): Clear the landmarks and "
                "place them again"
            )
    return pairs


def group_pairs(source, target, prefix: str) -> np.ndarray:
    """(m, 2) int: for vertex groups named ``prefix*`` on both meshes, their first vertices, by name."""
    def first_vertices(obj):
        names = {g.index: g.name for g in obj.vertex_groups if g.name.startswith(prefix)}
        found: dict[str, int] = {}
        if not names:
            return found
        for v in obj.data.vertices:  # landmark groups are tiny; this runs once per match
            for g in v.groups:
                name = names.get(g.group)
                if name is not None and g.weight > 0 and name not in found:
                    found[name] = v.index
        return found

    a, b = first_vertices(source), first_vertices(target)
    common = sorted(set(a) & set(b))
    return np.array([[a[n], b[n]] for n in common], dtype=np.int64).reshape(-1, 2)


def landmark_pairs(source, target, prefix: str) -> np.ndarray:
    """(m, 2) int: clicked pairs, then vertex-group pairs, without repeated vertices.

    Raises
    ------
    BlenderInputError
        When there is no pair at all.
    """
    pairs = np.concatenate([clicked_pairs(source, target), group_pairs(source, target, prefix)])
    keep = _first_occurrences(pairs[:, 0]) & _first_occurrences(pairs[:, 1])
    pairs = pairs[keep]
    if len(pairs) == 0:
        raise BlenderInputError(
            "no landmark pairs: click pairs with Place Landmarks, or add vertex groups named "
            f"'{prefix}...' with the same names on both meshes, one vertex each"
        )
    return pairs


def count_pairs(source, target, prefix: str) -> tuple[int, int]:
    """(clicked pairs, vertex-group pairs) of a source and target, for the panel."""
    if source is None or target is None:
        return 0, 0
    a, b = stored_landmarks(source), stored_landmarks(target)
    return min(len(a), len(b)), len(group_pairs(source, target, prefix))


def _first_occurrences(values: np.ndarray) -> np.ndarray:
    keep = np.zeros(len(values), dtype=bool)
    keep[np.unique(values, return_index=True)[1]] = True
    return keep


@dataclass(frozen=True)
class Hit:
    """Where a ray met a mesh: which role ('source' / 'target'), its nearest vertex, the point hit."""

    role: str
    vertex: int
    location: tuple[float, float, float]
    distance: float


class SurfacePicker:
    """Ray casts against the world-space triangles of the source and target, as the core reads them.

    The trees are built from the objects' own mesh data (modifiers not applied), so a picked vertex index is
    the index the match uses.

    Parameters
    ----------
    objects : dict
        ``{'source': obj, 'target': obj}``.
    """

    def __init__(self, objects: dict):
        self.vertices: dict[str, np.ndarray] = {}
        self.trees: dict[str, BVHTree] = {}
        self.triangles: dict[str, np.ndarray] = {}
        for role, obj in objects.items():
            v, t = mesh_vertices(obj), mesh_triangles(obj)
            self.vertices[role], self.triangles[role] = v, t
            self.trees[role] = BVHTree.FromPolygons(v.tolist(), t.tolist())

    def cast(self, origin, direction, roles=None) -> Hit | None:
        """The nearest hit along the ray ``origin + t * direction`` (world space), or None.

        Parameters
        ----------
        origin, direction : (3,) float
        roles : iterable of str, optional
            Only these meshes (default: both).
        """
        best = None
        for role in roles or self.trees:
            location, _normal, triangle, distance = self.trees[role].ray_cast(Vector(origin), Vector(direction))
            if location is None or (best is not None and distance >= best.distance):
                continue
            corners = self.triangles[role][triangle]
            nearest = corners[np.argmin(np.linalg.norm(self.vertices[role][corners] - np.array(location), axis=1))]
            best = Hit(role, int(nearest), tuple(location), float(distance))
        return best

    def position(self, role: str, vertex: int) -> np.ndarray:
        """(3,) float: the world position of a vertex of the source or target."""
        return self.vertices[role][vertex]

    def pick_radius(self, role: str) -> float:
        """Distance within which a click selects an existing marker: 2% of the mesh's bounding-box diagonal."""
        v = self.vertices[role]
        return 0.02 * float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
