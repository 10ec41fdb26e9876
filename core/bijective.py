"""Bijective refinement: ZoomOut's point-map step replaced by a one-to-one assignment.

Nearest-neighbour point maps are many-to-one: on FAUST 089 -> 090 the product's map hits 87% of the source
and leaves the rest unmatched. Here each point-map step is a linear assignment (every target vertex its own
source vertex, minimising the summed squared spectral distances; :func:`linear_assignment`),
and the functional map is fitted again from it, as in ZoomOut at a fixed size. Bijectivity is the constraint
that Discrete Optimization (Ren et al. 2021) and BCICP (Ren et al. 2018) add softly; an exact assignment gives
it in full, and iterating it improves the map itself.

Measured on FAUST 089 -> 090 (``docs/matching.md``), starting from the product's ZoomOut map:

=========  =============  ===============  ========
iteration  automatic (m)  5 landmarks (m)  coverage
=========  =============  ===============  ========
0 (NN)     0.0203         0.0164           87%
1          0.0192         0.0160           100%
3          0.0166         0.0130           100%
6          0.0158                          100%
=========  =============  ===============  ========

Why a dense solver and not a sparse one: on the same problem, SciPy's sparse
``min_weight_full_bipartite_matching`` on 15 candidates per vertex did not finish in 120 s, ``lap.lapmod``
returned maps twice as wrong (its candidate graph lacked a perfect matching), a hand-written auction had not
converged after 100,000 rounds, and the dense ``lap.lapjv`` took 61 s. Among dense solvers, lapx 0.11's
``lapjvh`` (bundled with the extension) finds the same optimum as SciPy's in 4.0-4.5 s against 5.4-7.2 s at
6,890 vertices (lapx's ``lapjvc`` 10 s, ``lapjvs`` 39 s, ``lapjvx`` 93 s); :func:`linear_assignment` uses it
when installed and SciPy otherwise. A round costs about 4.5 s there; its costs are an ``n2 x n1`` float64
array, so the refinement runs only up to :data:`MAX_ASSIGNMENT_CELLS` (larger inputs are matched on proxies by
default, :mod:`core.proxy`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from .errors import VolFMapsError
from .pointmap import nearest_neighbors, spectral_embeddings
from .progress import CancelFlag, ProgressCallback, Reporter

try:  # lapx (bundled with the extension): the same optimum as SciPy's solver, in about 60% of its time
    from lap import lapjvh as _lapjvh
except ImportError:  # another package named ``lap``, or none: SciPy's solver
    _lapjvh = None

__all__ = ["MAX_ASSIGNMENT_CELLS", "assignment_map", "bijective_refine", "inverse_map", "linear_assignment",
           "nearby_assignment", "squared_distances"]

#: Largest ``n_target * n_source`` the refinement assigns (costs of 8 bytes each: 1.3 GB at the limit;
#: two 12,000-vertex shapes). The default working resolution (8,000) keeps below it.
MAX_ASSIGNMENT_CELLS = 160_000_000


def assignment_map(
    C_12: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    features1: np.ndarray | None = None,
    features2: np.ndarray | None = None,
    child_process: bool = False,
    report: Reporter | None = None,
) -> np.ndarray:
    """One-to-one point map of a functional map: a linear assignment in the spectral embedding.

    Parameters
    ----------
    C_12 : (k2, k1) float ndarray
    phi1 : (n1, k1) float ndarray
        Shape 1's functions on the vertices that may be matched.
    phi2 : (n2, k2) float ndarray
    features1, features2 : (n1, d), (n2, d) float ndarrays, optional
        Corresponding functions appended to both embeddings (landmark constraints), as in
        :func:`core.pointmap.fmap_to_pointmap`.
    child_process : bool
        Solve in a child process (:mod:`core.child_process`): the solver cannot be interrupted (4-5 s
        at 6,890 vertices), so a cancel then ends the child within 0.1 s instead of waiting for it.
    report : Reporter, optional
        Its cancel flag is honoured before the solve and, with ``child_process``, during it.

    Returns
    -------
    (n2,) int ndarray
        ``p2p_21``. With ``n2 <= n1`` every target vertex gets a source vertex of its own; with ``n2 > n1``
        every source vertex is the image of exactly one target vertex chosen by the assignment, and the
        other target vertices take their nearest neighbour.
    """
    n1, n2 = len(phi1), len(phi2)
    if n1 * n2 > MAX_ASSIGNMENT_CELLS:
        raise VolFMapsError(
            f"a one-to-one assignment of {n2} x {n1} vertices needs {8 * n1 * n2 / 1e9:.1f} GB: lower "
            "working_vertices, or set bijective_iterations=0"
        )
    queries, points = spectral_embeddings(C_12, phi1, phi2, features1, features2)
    report = report or Reporter(None, None)
    report.check()
    if not child_process:
        return _assign(queries, points)
    from .child_process import call_in_child

    out, _ = call_in_child("bijective", "_assignment_arrays", {"queries": queries, "points": points}, {}, report,
                           "the one-to-one map")
    return out["p2p"]


def linear_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost assignment of a dense cost matrix, as :func:`scipy.optimize.linear_sum_assignment`.

    Solved by lapx's ``lapjvh`` (a Jonker-Volgenant solver) when it is installed, else by SciPy. Both find
    an optimum; on FAUST's 6,890 x 6,890 spectral costs the same one, in 4.0 s against 6.9 s (``lapjvh``
    precision native; ``docs/matching.md``).

    Parameters
    ----------
    cost : (n, m) float ndarray
        Finite costs (:class:`~core.errors.VolFMapsError` otherwise).

    Returns
    -------
    rows, cols : (min(n, m),) int64 ndarrays
        Row ``rows[i]`` is assigned column ``cols[i]``; ``rows`` ascending.
    """
    cost = np.asarray(cost, dtype=np.float64)
    if not np.isfinite(cost).all():  # lapjvh's result is undefined on them; SciPy's error names no cause
        raise VolFMapsError("the one-to-one assignment got non-finite costs (a NaN or infinite spectral "
                            "embedding: check the meshes for degenerate parts, or set bijective_iterations=0)")
    if _lapjvh is None or min(cost.shape) == 0:
        rows, cols = linear_sum_assignment(cost)
        return rows.astype(np.int64), cols.astype(np.int64)
    rows, cols = _lapjvh(cost, extend_cost=cost.shape[0] != cost.shape[1], return_cost=False)
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    order = np.argsort(rows, kind="stable")
    return rows[order], cols[order]


def squared_distances(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """All squared Euclidean distances, ``|q|^2 - 2 q.p + |p|^2`` by one matrix product.

    SciPy's ``cdist`` loops over the pairs: on FAUST's 6,890 x 6,890 spectral embeddings (120 dimensions) it
    took 2.9 s a round, this 0.3 s. Cancellation leaves absolute errors of about 1e-15 x the squared norms.

    Parameters
    ----------
    queries : (n2, d) float ndarray
    points : (n1, d) float ndarray

    Returns
    -------
    (n2, n1) float64 ndarray
    """
    queries = np.asarray(queries, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    cost = queries @ points.T
    cost *= -2.0
    cost += np.einsum("ij,ij->i", queries, queries)[:, None]
    cost += np.einsum("ij,ij->i", points, points)[None, :]
    return cost


def _assign(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The assignment of :func:`assignment_map` between two embeddings, (n2, d) queries and (n1, d) points."""
    n1, n2 = len(points), len(queries)
    cost = squared_distances(queries, points)
    p2p = np.empty(n2, dtype=np.int64)
    if n2 == n1:  # reduced costs, same optimum: 15% faster for SciPy's solver (FAUST: 6.5 -> 5.5 s), 8% for lapjvh
        cost -= cost.min(axis=1, keepdims=True)
        cost -= cost.min(axis=0, keepdims=True)
    if n2 <= n1:
        rows, cols = linear_assignment(cost)
        p2p[rows] = cols
    else:
        sources, targets = linear_assignment(cost.T)
        p2p[:] = np.argmin(cost, axis=1)
        p2p[targets] = sources
    return p2p


def _assignment_arrays(queries: np.ndarray, points: np.ndarray) -> tuple[dict, dict]:
    """:func:`_assign` for :func:`assignment_map`'s child process."""
    return {"p2p": _assign(queries, points)}, {}


def inverse_map(p2p_21: np.ndarray, n1: int, fallback_12: np.ndarray) -> np.ndarray:
    """The other direction of a (partly) one-to-one map: each source vertex's preimage, else ``fallback_12``.

    Parameters
    ----------
    p2p_21 : (n2,) int ndarray
    n1 : int
    fallback_12 : (n1,) int ndarray
        Used where no target vertex maps to a source vertex.

    Returns
    -------
    (n1,) int ndarray
        Where several target vertices map to one source vertex, the last of them.
    """
    p2p_12 = np.array(fallback_12, dtype=np.int64, copy=True)
    p2p_12[np.asarray(p2p_21, dtype=np.int64)] = np.arange(len(p2p_21))
    return p2p_12[:n1]


def bijective_refine(
    C_12: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    weights2: np.ndarray,
    iterations: int,
    features1: np.ndarray | None = None,
    features2: np.ndarray | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
    tolerance: float = 0.0,
    unstable: tuple[float, float] | None = None,
    child_process: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, list[float]]:
    """Alternate one-to-one point maps and functional maps fitted to them, at the size of ``C_12``.

    Parameters
    ----------
    C_12 : (k2, k1) float ndarray
        The starting map (ZoomOut's).
    phi1 : (n1, k1) float ndarray
    phi2 : (n2, k2) float ndarray
    weights2 : (n2,) float ndarray
        Lumped masses of shape 2's vertices: the fit is ``argmin_C sum_i w_i |C^T phi2_i - phi1_p(i)|^2``
        (for a mass-orthonormal basis, ``Phi2^T A2 Phi1[p]`` as in ZoomOut).
    iterations : int
        Assignments (each about 4.5 s at 6,890 vertices). At least 1.
    features1, features2 : optional
        See :func:`assignment_map`.
    progress, cancel
        See :mod:`core.progress`; cancel is checked between assignments (during them too with ``child_process``).
    tolerance : float
        Stop early once an assignment changes the images of fewer than this share of target vertices
        (0: run every iteration).
    unstable : (float, float), optional
        ``(first, later)``: give up when the first assignment changes more than ``first`` of the
        nearest-neighbour map, or a later one more than ``later`` of the previous assignment. Such a map is
        far from any one-to-one map and does not settle: on TOSCA cat -> lion (automatic) the rounds kept
        changing 71-93% of the images, the error rose from 0.197 to 0.249 and each round took 36 s.
    child_process : bool
        Solve each assignment in a child process (see :func:`assignment_map`), so a cancel is honoured
        within 0.1 s and not only between assignments.

    Returns
    -------
    C : (k2, k1) float ndarray
        Fitted to the last assignment (``C_12`` itself when it gave up).
    p2p_21 : (n2,) int ndarray or None
        The last assignment; None when it gave up (``unstable``).
    changed : list of float
        Share of target vertices whose image changed, per iteration (the first against the nearest-neighbour map).
    """
    report = Reporter(progress, cancel)
    if int(iterations) < 1:
        raise VolFMapsError("bijective_refine needs at least 1 iteration")
    sqrt_w = np.sqrt(np.maximum(np.asarray(weights2, dtype=np.float64), 0.0))[:, None]
    k2, k1 = C_12.shape
    queries, points = spectral_embeddings(C_12, phi1, phi2, features1, features2)
    previous = nearest_neighbors(queries, points)
    C = np.array(C_12, dtype=np.float64)
    changed: list[float] = []
    for it in range(int(iterations)):
        report(it / int(iterations), f"one-to-one map {it + 1}/{iterations}")
        p2p = assignment_map(C, phi1, phi2, features1, features2, child_process, report)
        changed.append(float(np.mean(p2p != previous)))
        if unstable is not None and changed[-1] > unstable[0 if it == 0 else 1]:
            return np.array(C_12, dtype=np.float64), None, changed
        previous = p2p
        C = np.linalg.lstsq(sqrt_w * phi2[:, :k2], sqrt_w * phi1[p2p, :k1], rcond=None)[0]
        if changed[-1] < tolerance:
            break
    report(1.0, "one-to-one map done")
    return C, previous, changed


def _balanced_blocks(points: np.ndarray, size: int) -> list[np.ndarray]:
    """Index sets of ``points`` cut at coordinate medians (the widest axis each time) to at most ``size``."""
    blocks, stack = [], [np.arange(len(points))]
    while stack:
        ids = stack.pop()
        if len(ids) <= size:
            blocks.append(ids)
            continue
        axis = int(np.argmax(np.ptp(points[ids], axis=0)))
        order = ids[np.argsort(points[ids, axis], kind="stable")]
        half = len(order) // 2
        stack += [order[:half], order[half:]]
    return blocks


def nearby_assignment(queries: np.ndarray, points: np.ndarray, block_size: int = 1500) -> np.ndarray:
    """A one-to-one map between two point sets that nearly coincide (a placed volume and its target).

    On armadillo03 (Su et al., 27,211 tet vertices, its volume placed by the default match), against the
    nearest placed vertex: coverage 84.0% -> 98.9%, mean error 0.0171 -> 0.0155 x cbrt(volume), in 0.8 s
    with blocks of 1,500 (500: 98.0%, 0.0161; 3,000: 99.5%, 0.0171).

    The queries are cut into spatial blocks of at most ``block_size``; each point joins the block of its
    nearest query, and each block is solved as a linear assignment of squared distances. Queries left over
    (a block with fewer points than queries) take their nearest point.

    Parameters
    ----------
    queries : (n2, d) float ndarray
    points : (n1, d) float ndarray
    block_size : int

    Returns
    -------
    (n2,) int ndarray
        For each query a point index; distinct within each block.
    """
    from scipy.spatial import cKDTree

    nearest = cKDTree(points).query(queries)[1]
    owner = np.empty(len(queries), dtype=np.int64)
    blocks = _balanced_blocks(queries, max(int(block_size), 1))
    for b, ids in enumerate(blocks):
        owner[ids] = b
    point_block = owner[cKDTree(queries).query(points)[1]]
    members = np.argsort(point_block, kind="stable")
    starts = np.searchsorted(point_block[members], np.arange(len(blocks) + 1))
    p2p = nearest.copy()
    for b, ids in enumerate(blocks):
        mine = members[starts[b]:starts[b + 1]]
        if len(mine) == 0:
            continue
        cost = cdist(queries[ids], points[mine], "sqeuclidean")
        rows, cols = linear_assignment(cost)
        p2p[ids[rows]] = mine[cols]
    return p2p
