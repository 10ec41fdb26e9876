"""Procedurally generated meshes: built-in examples and test shapes with known answers."""

from __future__ import annotations

import numpy as np

from .mesh import TetMesh, TriMesh

__all__ = ["box_tet_mesh", "ball_tet_mesh", "box_surface", "creature", "fibonacci_sphere", "icosphere", "subdivide",
           "twisted_bar"]

# Kuhn (Freudenthal) split of the unit cube into six tets sharing the diagonal 0-7;
# corners are numbered by bits (x, y, z) = (c & 1, c >> 1 & 1, c >> 2 & 1).
_KUHN = np.array(
    [[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]],
    dtype=np.int64,
)


def box_tet_mesh(
    resolution: int | tuple[int, int, int] = 8,
    size: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> TetMesh:
    """A box ``[0, size]`` split into a regular grid of cubes, six tets per cube (Kuhn split).

    Parameters
    ----------
    resolution : int or (3,) ints
        Cells along x, y, z.
    size : (3,) floats
        Edge lengths of the box.

    Returns
    -------
    TetMesh
        ``(nx+1)(ny+1)(nz+1)`` vertices and ``6 nx ny nz`` positively oriented tets.
    """
    nx, ny, nz = (resolution,) * 3 if np.isscalar(resolution) else resolution
    xs = np.linspace(0.0, size[0], nx + 1)
    ys = np.linspace(0.0, size[1], ny + 1)
    zs = np.linspace(0.0, size[2], nz + 1)
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="ij")
    vertices = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])

    def vid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    corners = np.stack(
        [vid(i + (c & 1), j + (c >> 1 & 1), k + (c >> 2 & 1)) for c in range(8)], axis=1
    )
    tets = corners[:, _KUHN].reshape(-1, 4)
    return TetMesh(vertices, tets).oriented()


def ball_tet_mesh(resolution: int = 8, radius: float = 1.0) -> TetMesh:
    """A ball made by mapping a cube grid radially onto the sphere (no slivers, all tets valid).

    Parameters
    ----------
    resolution : int
        Cells along each axis of the underlying cube ``[-1, 1]^3``.
    radius : float

    Returns
    -------
    TetMesh
    """
    cube = box_tet_mesh(resolution, (2.0, 2.0, 2.0))
    p = cube.vertices - 1.0
    linf = np.abs(p).max(axis=1)
    l2 = np.linalg.norm(p, axis=1)
    scale = np.divide(linf, l2, out=np.zeros_like(l2), where=l2 > 0)
    return TetMesh(p * scale[:, None] * radius, cube.tets).oriented()


def _midpoint_split(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle split into four at its edge midpoints; the old vertices keep their ids."""
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inverse = np.unique(edges, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    mids = 0.5 * (v[uniq[:, 0]] + v[uniq[:, 1]])
    m = inverse.reshape(3, -1).T + len(v)  # midpoints of edges 01, 12, 20 per face
    f = np.concatenate([
        np.column_stack([f[:, 0], m[:, 0], m[:, 2]]),
        np.column_stack([f[:, 1], m[:, 1], m[:, 0]]),
        np.column_stack([f[:, 2], m[:, 2], m[:, 1]]),
        m,
    ])
    return np.vstack([v, mids]), f


def subdivide(surface: TriMesh, times: int = 1) -> TriMesh:
    """Midpoint subdivision (the shape is unchanged, each face becomes four).

    Two meshes with one connectivity stay in vertex-to-vertex correspondence, and the input's vertices keep
    their ids: dense test pairs with a known map (FAUST subdivided twice has 110,210 vertices).

    Parameters
    ----------
    surface : TriMesh
    times : int

    Returns
    -------
    TriMesh
        ``surface.n_vertices + n_edges`` vertices after one step.
    """
    v, f = surface.vertices, surface.faces
    for _ in range(int(times)):
        v, f = _midpoint_split(v, f)
    return TriMesh(v, f)


def icosphere(subdivisions: int = 3, radius: float = 1.0) -> TriMesh:
    """A geodesic sphere: an icosahedron subdivided ``subdivisions`` times, outward oriented.

    Parameters
    ----------
    subdivisions : int
    radius : float

    Returns
    -------
    TriMesh
        ``10 * 4**subdivisions + 2`` vertices.
    """
    t = (1.0 + 5**0.5) / 2.0
    v = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=np.float64,
    )
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )
    for _ in range(subdivisions):
        v, f = _midpoint_split(v, f)
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * radius
    return TriMesh(v, f)


#: A four-legged creature's parts as bumps on the sphere: direction, height and angular width (1 - cos).
_CREATURE_PARTS = (
    ((0.55, 0.5, -1.0), 0.9, 0.05, "leg"), ((0.55, -0.5, -1.0), 0.9, 0.05, "leg"),
    ((-0.55, 0.5, -1.0), 0.9, 0.05, "leg"), ((-0.55, -0.5, -1.0), 0.9, 0.05, "leg"),
    ((1.0, 0.0, 0.6), 0.55, 0.12, "head"), ((-1.0, 0.0, 0.25), 0.6, 0.025, "tail"),
)


def fibonacci_sphere(n_vertices: int = 2500) -> TriMesh:
    """A unit sphere meshed on the Fibonacci lattice (its convex hull): any vertex count, near-uniform triangles.

    Parameters
    ----------
    n_vertices : int
        At least 4.

    Returns
    -------
    TriMesh
        Outward oriented, ``2 * n_vertices - 4`` faces.
    """
    from scipy.spatial import ConvexHull

    i = np.arange(n_vertices) + 0.5
    z = 1.0 - 2.0 * i / n_vertices
    theta = np.pi * (1.0 + 5**0.5) * i
    rho = np.sqrt(1.0 - z**2)
    v = np.column_stack([rho * np.cos(theta), rho * np.sin(theta), z])
    f = ConvexHull(v).simplices.astype(np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) < 0
    f[inward] = f[inward][:, ::-1]
    return TriMesh(v, f)


def creature(n_vertices: int = 2500, limb_length: float = 1.0, torso_width: float = 1.0) -> tuple[TriMesh, np.ndarray]:
    """A four-legged creature with a head and a tail: test pairs with a known, non-isometric truth.

    Each point of the unit sphere (:func:`fibonacci_sphere`), direction ``u``, is moved to ``r(u) u`` with ``r``
    one plus a bump per part (legs, head, tail), and the body is then stretched to 1.3 x its length and
    ``torso_width`` x its width. Two creatures with different ``limb_length`` or ``torso_width`` are not
    isometric, and with different ``n_vertices`` they are meshed differently; their truth is the direction ``u``.

    Parameters
    ----------
    n_vertices : int
    limb_length : float
        Scales the legs' and the tail's heights (1: legs 0.9 x the body's radius).
    torso_width : float
        Scales the body across (y).

    Returns
    -------
    surface : TriMesh
    directions : (n_vertices, 3) float ndarray
        Each vertex's direction ``u`` on the unit sphere (the parameter two creatures share).
    """
    sphere = fibonacci_sphere(n_vertices)
    u = sphere.vertices
    r = np.ones(len(u))
    for direction, height, width, part in _CREATURE_PARTS:
        d = np.asarray(direction) / np.linalg.norm(direction)
        scale = 1.0 if part == "head" else limb_length
        r += height * scale * np.exp(-(1.0 - u @ d) / width)
    v = r[:, None] * u * np.array([1.3, torso_width, 1.0])
    return TriMesh(v, sphere.faces), u


def box_surface(size: tuple[float, float, float] = (1.0, 1.0, 1.0), resolution: int = 4) -> TriMesh:
    """The outward-oriented boundary of :func:`box_tet_mesh` as a closed surface.

    Parameters
    ----------
    size : (3,) floats
    resolution : int

    Returns
    -------
    TriMesh
    """
    return box_tet_mesh(resolution, size).boundary.surface


def twisted_bar(
    resolution: tuple[int, int, int] = (16, 4, 4),
    length: float = 4.0,
    width: float = 1.0,
    twist: float = np.pi / 2,
    bend: float = 0.0,
) -> tuple[TetMesh, TetMesh]:
    """A bar and the same bar twisted about its axis and bent, with identical connectivity.

    The deformation is a known ground truth: vertex ``i`` of one corresponds to vertex ``i`` of
    the other.

    Parameters
    ----------
    resolution : (3,) ints
        Cells along the length and the two widths.
    length, width : float
    twist : float
        Total twist angle (radians) from one end to the other.
    bend : float
        Total bending angle (radians) of the bar's axis in the x-z plane; 0 for none.

    Returns
    -------
    rest, deformed : TetMesh
    """
    rest = box_tet_mesh(resolution, (length, width, width))
    p = rest.vertices - np.array([0.0, width / 2, width / 2])
    angle = twist * p[:, 0] / length
    c, s = np.cos(angle), np.sin(angle)
    y = c * p[:, 1] - s * p[:, 2]
    z = s * p[:, 1] + c * p[:, 2]
    x = p[:, 0]
    if bend != 0.0:
        radius = length / bend
        theta = x / radius
        x, z = (radius - z) * np.sin(theta), radius - (radius - z) * np.cos(theta)
    deformed = TetMesh(np.column_stack([x, y, z]), rest.tets)
    return TetMesh(p, rest.tets), deformed


def deform_with_surface(tet_mesh: TetMesh, surface: TriMesh, deformed_vertices: np.ndarray) -> TetMesh:
    """Carry a tet mesh along a deformation of the surface it fills (same connectivity).

    The boundary vertices of ``tet_mesh`` are located on ``surface`` (closest point, barycentric
    weights), moved with the same weights on the deformed surface, and the interior follows by
    harmonic extension (the cotangent stiffness of ``tet_mesh``, Dirichlet on the boundary). This
    turns two registered surfaces (e.g. FAUST poses) into a same-connectivity volume pair whose
    ground truth is the identity.

    Parameters
    ----------
    tet_mesh : TetMesh
        A tetrahedralisation of ``surface``'s interior.
    surface : TriMesh
    deformed_vertices : (surface.n_vertices, 3) float ndarray
        The surface's vertices after the deformation.

    Returns
    -------
    TetMesh
        Same tets, new vertex positions (a few tets may invert where the interior folds).
    """
    from .errors import MeshError
    from .placement import harmonic_interior
    from .tetrahedralize import locate_on_surface

    deformed_vertices = np.asarray(deformed_vertices, dtype=np.float64)
    if deformed_vertices.shape != surface.vertices.shape:
        raise MeshError(
            f"deformed_vertices must be {surface.vertices.shape} like the surface's, got {deformed_vertices.shape}"
        )
    bnd = tet_mesh.boundary.vertex_ids
    face, weights, _ = locate_on_surface(tet_mesh.vertices[bnd], surface)
    moved = np.einsum("ij,ijk->ik", weights, deformed_vertices[surface.faces[face]])
    return TetMesh(harmonic_interior(tet_mesh, bnd, moved), tet_mesh.tets)
