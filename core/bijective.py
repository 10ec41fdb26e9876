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

Dense and sparse solvers: on the same problem, SciPy's sparse ``min_weight_full_bipartite_matching`` on 15
candidates per vertex did not finish in 120 s, a hand-written auction had not converged after 100,000 rounds,
and the dense ``lap.lapjv`` took 61 s. Among dense solvers, lapx 0.11's ``lapjvh`` (bundled with the extension)
finds the same optimum as SciPy's in 4.0-4.5 s against 5.4-7.2 s at 6,890 vertices (lapx's ``lapjvc`` 10 s,
``lapjvs`` 39 s, ``lapjvx`` 93 s); :func:`linear_assignment` uses it when installed and SciPy otherwise.
lapx's sparse ``lapmod`` had returned maps twice as wrong on plain nearest-neighbour candidates, whose graph
lacked a one-to-one map; with the previous round's map added to the candidates (:func:`sparse_assignment`) one
always exists. :func:`core.match`'s refinement: a dense first round (:data:`DENSE_FIRST_ROUNDS`: it repairs what
is far off), then rounds on the 50 spectrally nearest candidates each way (:data:`ASSIGNMENT_CANDIDATES`, about 2.3 s
a round at 6,890 vertices against 4.5 s dense); from 5,000 vertices every round, the first included, among mesh
neighbours of the previous map and of the nearest neighbours (:func:`local_assignment`, about 1 s a round), the
first from :func:`nearest_permutation`. The dense round took 5-9.5 s on FAUST and 9-37 s on 6,000-vertex creatures;
without it FAUST gives 0.0079 m against 0.0077 (``docs/matching.md``). The dense round's costs are an
``n2 x n1`` float64 array, so the refinement runs only up to :data:`MAX_ASSIGNMENT_CELLS` (larger inputs are
matched on proxies by default, :mod:`core.proxy`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from .errors import VolFMapsError
from .mesh import TriMesh
from .pointmap import NestedLeastSquares, nearest_neighbors, spectral_embeddings
from .progress import CancelFlag, ProgressCallback, Reporter

try:  # lapx (bundled with the extension): the same optimum as SciPy's solver, in about 60% of its time
    from lap import lapjvh as _lapjvh
except ImportError:  # another package named ``lap``, or none: SciPy's solver
    _lapjvh = None
try:  # lapx's sparse Jonker-Volgenant solver (LAPMOD): square problems only
    from lap import lapmod as _lapmod
except ImportError:
    _lapmod = None

__all__ = ["MAX_ASSIGNMENT_CELLS", "ASSIGNMENT_CANDIDATES", "DENSE_FIRST_ROUNDS", "assignment_map",
           "bijective_refine", "candidate_graph", "inverse_map", "linear_assignment", "local_assignment",
           "local_candidate_graph", "mesh_rings", "nearby_assignment", "nearest_permutation", "sparse_assignment",
           "squared_distances", "to_permutation"]

#: Largest ``n_target * n_source`` the refinement assigns (costs of 8 bytes each: 1.3 GB at the limit;
#: two 12,000-vertex shapes). The default working resolution (8,000) keeps below it.
MAX_ASSIGNMENT_CELLS = 160_000_000

#: Candidate partners per vertex of the sparse assignment (:func:`candidate_graph`): each target vertex's
#: nearest source vertices in the spectral embedding and each source vertex's nearest target vertices, about
#: this many each way. On FAUST 089 -> 090, six rounds all sparse (automatic, from the product's ZoomOut map): 20 gave
#: 0.0120 m, 30 0.0100 m, 40 0.00858 m, 50 0.00854 m, 60 0.00859 m, the dense assignment 0.00851 m; 40-60 took
#: 14 s, the dense rounds 27 s (``docs/matching.md``).
ASSIGNMENT_CANDIDATES = 50

#: Rows sampled to estimate each source vertex's candidate distance (a strided sample; reading a column of the
#: row-major costs is slow).
_COLUMN_SAMPLE_ROWS = 2048

#: Largest cost handed to LAPMOD (lapx refuses 1e6 and more: spectral costs of a shape modelled in small units
#: reach that).
_LAPMOD_COST_SCALE = 1e4

#: Dense rounds before the sparse ones in :func:`bijective_refine`. Candidates near a wrong map cannot repair it:
#: on a FAUST tet pair sharing one mesh whose initial map was partly wrong, six sparse rounds ended at 0.774
#: geodesic error, a dense first round and five sparse ones at 0.061 (six dense: 0.060); the dense first round's
#: global reassignment also helped FAUST's surfaces (0.00825 m against 0.00854 m all sparse). Rounds on mesh rings
#: (``neighbourhoods``) need none: their first starts from :func:`nearest_permutation`.
DENSE_FIRST_ROUNDS = 1

#: Candidate pairs whose costs :func:`local_candidate_graph` computes at a time (memory: 200 bytes per dimension).
_PAIR_CHUNK = 65_536

#: Rows of the costs :func:`candidate_graph` reads at a time (each chunk is copied once by ``np.partition``).
_ROW_CHUNK = 1024


def assignment_map(
    C_12: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    features1: np.ndarray | None = None,
    features2: np.ndarray | None = None,
    child_process: bool = False,
    report: Reporter | None = None,
    candidates: int | None = None,
    backbone: np.ndarray | None = None,
    neighbourhoods: tuple[sp.spmatrix, sp.spmatrix] | None = None,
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
    candidates : int, optional
        Solve the assignment on about this many candidate partners per vertex (:func:`sparse_assignment`)
        instead of all of them; only for ``n1 == n2`` and with a ``backbone``. None: the dense assignment.
    backbone : (n2,) int ndarray, optional
        A permutation of the source vertices (e.g. the previous assignment) whose pairs join the candidates,
        so that a one-to-one map exists among them.
    neighbourhoods : (source rings, target rings), optional
        With ``candidates`` and a ``backbone``: take the candidates from these mesh neighbourhoods
        (:func:`local_assignment`) instead of the spectrally nearest ones.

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
    sparse = candidates is not None and backbone is not None and n1 == n2
    arrays = {"queries": queries, "points": points}
    if sparse:
        arrays["backbone"] = np.asarray(backbone, dtype=np.int64)
    if sparse and neighbourhoods is not None:
        return local_assignment(queries, points, arrays["backbone"], *neighbourhoods)
    options = {"candidates": int(candidates)} if sparse else {}
    if not child_process or sparse:  # a sparse round takes about 2 s at 6,890 vertices: a child would add 1 s
        return _assignment_arrays(**arrays, **options)[0]["p2p"]
    from .child_process import call_in_child

    out, _ = call_in_child("bijective", "_assignment_arrays", arrays, options, report, "the one-to-one map")
    return out["p2p"]


def linear_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost assignment of a dense cost matrix, as :func:`scipy.optimize.linear_sum_assignment`.

    Square costs are solved by lapx's ``lapjvh`` (a Jonker-Volgenant solver) when it is installed, the others and
    all without it by SciPy. Both find an optimum; on FAUST's 6,890 x 6,890 spectral costs the same one, in 4.0 s
    against 6.9 s (``lapjvh`` precision native; ``docs/matching.md``), but ``lapjvh`` pads a rectangular cost to a
    square one: on the eight 861 x 454-1,898 blocks of FAUST's registered candidate (:func:`nearby_assignment`) it
    took 5.1 s against SciPy's 1.1 s, for the same assignments.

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
    if _lapjvh is None or min(cost.shape) == 0 or cost.shape[0] != cost.shape[1]:
        rows, cols = linear_sum_assignment(cost)
        return rows.astype(np.int64), cols.astype(np.int64)
    rows, cols = _lapjvh(cost, return_cost=False)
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
    ones_q, ones_p = np.ones((len(queries), 1)), np.ones((len(points), 1))
    # one product of [q, |q|^2, 1] and [-2 p, 1, |p|^2]: no further passes over the (n2, n1) result
    left = np.hstack([queries, np.einsum("ij,ij->i", queries, queries)[:, None], ones_q])
    right = np.hstack([-2.0 * points, ones_p, np.einsum("ij,ij->i", points, points)[:, None]])
    return left @ right.T


def _assign(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The assignment of :func:`assignment_map` between two embeddings, (n2, d) queries and (n1, d) points."""
    n1, n2 = len(points), len(queries)
    cost = squared_distances(queries, points)
    p2p = np.empty(n2, dtype=np.int64)
    if n2 == n1:  # reduced costs, same optimum: 15% faster for SciPy's solver (FAUST: 6.5 -> 5.5 s), 8% for lapjvh
        _reduce(cost)
    if n2 <= n1:
        rows, cols = linear_assignment(cost)
        p2p[rows] = cols
    else:
        sources, targets = linear_assignment(cost.T)
        p2p[:] = np.argmin(cost, axis=1)
        p2p[targets] = sources
    return p2p


def _assignment_arrays(queries: np.ndarray, points: np.ndarray, backbone: np.ndarray | None = None,
                       candidates: int | None = None) -> tuple[dict, dict]:
    """:func:`assignment_map`'s solve (also in its child process): sparse with a backbone, else dense."""
    if backbone is None or candidates is None:
        return {"p2p": _assign(queries, points)}, {}
    cost = _reduce(squared_distances(queries, points))
    return {"p2p": sparse_assignment(cost, int(candidates), backbone)}, {}


def _reduce(cost: np.ndarray) -> np.ndarray:
    """``cost`` minus its row minima, then minus its column minima, in place (exactly >= 0; the same optimum)."""
    cost -= cost.min(axis=1, keepdims=True)
    cost -= cost.min(axis=0, keepdims=True)
    return cost


def to_permutation(p2p: np.ndarray, n1: int) -> np.ndarray:
    """A permutation close to a point map: each source vertex keeps its first preimage, the rest are paired in order.

    Parameters
    ----------
    p2p : (n2,) int ndarray
        Indices into ``n1`` source vertices, ``n2 == n1``.
    n1 : int

    Returns
    -------
    (n2,) int64 ndarray
        A permutation of ``range(n1)``, equal to ``p2p`` at each source vertex's first preimage.
    """
    p2p = np.asarray(p2p, dtype=np.int64)
    if len(p2p) != n1:
        raise VolFMapsError(f"to_permutation needs as many target as source vertices, got {len(p2p)} and {n1}")
    perm = np.full(n1, -1, dtype=np.int64)
    first = np.unique(p2p, return_index=True)[1]
    perm[first] = p2p[first]
    used = np.zeros(n1, dtype=bool)
    used[p2p[first]] = True
    perm[perm < 0] = np.flatnonzero(~used)
    return perm


def nearest_permutation(queries: np.ndarray, points: np.ndarray, p2p: np.ndarray) -> np.ndarray:
    """A permutation close to a point map in the embedding: the start of the first ring round.

    Each source vertex keeps the preimage nearest to it in the embedding; the target vertices left without a
    partner are paired with the source vertices left without a preimage by a linear assignment of their squared
    embedding distances. Unlike :func:`to_permutation`, whose leftovers are paired in index order (partners
    anywhere on the shape), every pair is near where the embedding puts it, so mesh rings around it hold good
    candidates: on FAUST a first ring round from :func:`to_permutation` changed 68% and then 53% of the map and
    the rounds gave up; from this one they reached 0.0079 m (``docs/matching.md``).

    Parameters
    ----------
    queries : (n, d) float ndarray
        The target vertices' embedding.
    points : (n, d) float ndarray
        The source vertices' embedding.
    p2p : (n,) int ndarray
        A point map, target to source (e.g. the nearest neighbours).

    Returns
    -------
    (n,) int64 ndarray
        A permutation of ``range(n)``, equal to ``p2p`` at each source vertex's nearest preimage.
    """
    p2p = np.asarray(p2p, dtype=np.int64)
    n = len(points)
    if len(queries) != n or p2p.shape != (n,) or (n and (p2p.min() < 0 or p2p.max() >= n)):
        raise VolFMapsError(f"nearest_permutation needs as many target as source vertices and a map into the "
                            f"{n} source vertices, got {len(queries)} targets and a map of shape {p2p.shape}")
    distance = np.square(queries - points[p2p]).sum(axis=1)
    order = np.lexsort((distance, p2p))  # by source vertex, nearest preimage first
    nearest = order[np.r_[True, p2p[order][1:] != p2p[order][:-1]]] if n else order
    perm = np.full(n, -1, dtype=np.int64)
    perm[nearest] = p2p[nearest]
    used = np.zeros(n, dtype=bool)
    used[p2p[nearest]] = True
    left, free = np.flatnonzero(perm < 0), np.flatnonzero(~used)
    if len(left):
        rows, cols = linear_assignment(squared_distances(queries[left], points[free]))
        perm[left[rows]] = free[cols]
    return perm


def candidate_graph(cost: np.ndarray, candidates: int, backbone: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                      np.ndarray]:
    """The sparse costs :func:`sparse_assignment` solves, as CSR arrays.

    A pair ``(i, j)`` is a candidate when ``cost[i, j]`` is within target vertex ``i``'s ``candidates`` smallest,
    or within (about, estimated on every ``n // 2048``-th row) source vertex ``j``'s, or when ``backbone[i] == j``.

    Parameters
    ----------
    cost : (n, n) float ndarray
        Non-negative costs, target vertices by source vertices.
    candidates : int
    backbone : (n,) int ndarray
        A permutation of ``range(n)``.

    Returns
    -------
    data : (m,) float64 ndarray
    indptr : (n + 1,) int32 ndarray
    indices : (m,) int32 ndarray
        Each row's candidates, ascending.
    """
    n = len(cost)
    kth = int(np.clip(candidates, 1, n)) - 1
    sample = np.ascontiguousarray(cost[:: max(1, n // _COLUMN_SAMPLE_ROWS)].T)
    kth_sample = int(np.clip(round((kth + 1) * sample.shape[1] / n), 1, sample.shape[1])) - 1
    column_limit = np.partition(sample, kth_sample, axis=1)[:, kth_sample]
    del sample
    rows, indices = [], []
    for start in range(0, n, _ROW_CHUNK):  # np.partition copies its input: a chunk at a time bounds the memory
        part = cost[start:start + _ROW_CHUNK]
        keep = part <= np.partition(part, kth, axis=1)[:, kth, None]
        keep |= part <= column_limit[None, :]
        keep[np.arange(len(part)), backbone[start:start + _ROW_CHUNK]] = True
        r, c = np.nonzero(keep)
        rows.append(r + start)
        indices.append(c)
    rows, indices = np.concatenate(rows), np.concatenate(indices)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return cost[rows, indices].astype(np.float64), indptr.astype(np.int32), indices.astype(np.int32)


def sparse_assignment(cost: np.ndarray, candidates: int, backbone: np.ndarray) -> np.ndarray:
    """A linear assignment restricted to each vertex's nearest candidates (:func:`candidate_graph`).

    Why: the dense assignment of FAUST's 6,890 x 6,890 costs takes 4-5 s a round; lapx's LAPMOD on about 50
    candidates each way takes about 0.5 s, and the whole round (costs, candidates, solve) about 2.3 s. The
    backbone (the previous one-to-one map) keeps a one-to-one map among the candidates, so the solve always
    succeeds; the result is the optimum among the candidates (on FAUST's second round with 30 candidates its
    cost was 0.6% above the dense optimum's). Easy pairs gain nothing: where the dense solver needs under 1 s a
    round (procedural deformations of TOSCA dog, horse, cat) the sparse round's fixed costs make it 1-2x slower.
    Without lapx, or should its result not be a one-to-one map on the candidates, the dense assignment.

    Parameters
    ----------
    cost : (n, n) float ndarray
        Finite, non-negative costs, target vertices by source vertices.
    candidates : int
    backbone : (n,) int ndarray
        A permutation of ``range(n)``.

    Returns
    -------
    (n,) int64 ndarray
        Each target vertex's source vertex, a permutation.
    """
    n = len(cost)
    backbone = np.asarray(backbone, dtype=np.int64)
    if cost.shape != (n, n) or backbone.shape != (n,) or not np.array_equal(np.sort(backbone), np.arange(n)):
        raise VolFMapsError("sparse_assignment needs square costs and a permutation of the source vertices as "
                            "its backbone")
    if not np.isfinite(cost).all():
        raise VolFMapsError("the one-to-one assignment got non-finite costs (a NaN or infinite spectral "
                            "embedding: check the meshes for degenerate parts, or set bijective_iterations=0)")
    if _lapmod is not None and n > 1:
        x = _solve_sparse(n, *candidate_graph(cost, candidates, backbone))
        if x is not None:
            return x
    rows, cols = linear_assignment(cost)
    p2p = np.empty(n, dtype=np.int64)
    p2p[rows] = cols
    return p2p


def _solve_sparse(n: int, data: np.ndarray, indptr: np.ndarray, indices: np.ndarray) -> np.ndarray | None:
    """LAPMOD on CSR candidate costs (non-negative, each row sorted): the permutation, or None where it failed."""
    top = float(data.max())
    if top > 0.0:  # LAPMOD refuses costs of 1e6 and more; the optimum does not depend on the scale
        data = data * (_LAPMOD_COST_SCALE / top)
    try:  # lapx's wrapper checks its input
        x = np.asarray(_lapmod(n, data, indptr.astype(np.int32), indices.astype(np.int32),
                               return_cost=False)[0], dtype=np.int64)
    except ValueError:
        return None
    if x.shape == (n,) and np.array_equal(np.sort(x), np.arange(n)):
        return x
    return None


def mesh_rings(surface: TriMesh, rings: int) -> sp.csr_matrix:
    """Which vertices of ``surface`` lie within ``rings`` edges of each other: a boolean ``(n, n)`` CSR matrix,
    diagonal included.

    Parameters
    ----------
    surface : TriMesh
    rings : int
        At least 1.

    Returns
    -------
    (n_vertices, n_vertices) bool csr_matrix
    """
    if int(rings) < 1:
        raise VolFMapsError(f"mesh_rings needs at least 1 ring, got {rings!r}")
    n, edges = surface.n_vertices, surface.edges()
    step = (sp.csr_matrix((np.ones(2 * len(edges), dtype=bool), (edges.ravel(), edges[:, ::-1].ravel())),
                          shape=(n, n)) + sp.identity(n, dtype=bool, format="csr")).tocsr()
    reach = step
    for _ in range(int(rings) - 1):
        reach = (reach @ step).astype(bool)
    return reach.tocsr()


def _selection(p2p: np.ndarray, n: int) -> sp.csr_matrix:
    """``(len(p2p), n)`` boolean matrix with row ``i`` selecting column ``p2p[i]``."""
    return sp.csr_matrix((np.ones(len(p2p), dtype=bool), (np.arange(len(p2p)), p2p)), shape=(len(p2p), n))


def local_candidate_graph(queries: np.ndarray, points: np.ndarray, backbone: np.ndarray, rings1: sp.spmatrix,
                          rings2: sp.spmatrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The candidates of :func:`local_assignment` and their costs, as CSR arrays.

    Target vertex ``i``'s candidate sources: those near its ``backbone`` partner and near its nearest neighbour
    in the embedding (rows of ``rings1``), and the ``backbone`` partners of the targets near it (rows of
    ``rings2``). Costs are squared embedding distances, minus each row's and then each column's smallest.

    Parameters
    ----------
    queries : (n, d) float ndarray
        The target vertices' embedding.
    points : (n, d) float ndarray
        The source vertices' embedding.
    backbone : (n,) int ndarray
        A permutation of ``range(n)``.
    rings1, rings2 : (n, n) sparse matrices
        Neighbourhoods on the source and the target (:func:`mesh_rings`), diagonals included.

    Returns
    -------
    data : (m,) float64 ndarray
    indptr : (n + 1,) int64 ndarray
    indices : (m,) int64 ndarray
        Each row's candidates, ascending.
    """
    n = len(points)
    nearest = nearest_neighbors(queries, points)
    graph = (_selection(backbone, n) @ rings1 + _selection(nearest, n) @ rings1
             + rings2 @ _selection(backbone, n)).tocsr()
    graph.sort_indices()
    indptr, indices = graph.indptr.astype(np.int64), graph.indices.astype(np.int64)
    rows = np.repeat(np.arange(n), np.diff(indptr))
    data = np.empty(len(rows))
    for start in range(0, len(rows), _PAIR_CHUNK):
        r, c = rows[start:start + _PAIR_CHUNK], indices[start:start + _PAIR_CHUNK]
        data[start:start + _PAIR_CHUNK] = np.square(queries[r] - points[c]).sum(axis=1)
    data -= np.minimum.reduceat(data, indptr[:-1])[rows]  # every row holds its backbone pair: none is empty
    column_min = np.full(n, np.inf)
    np.minimum.at(column_min, indices, data)
    data -= column_min[indices]
    return data, indptr, indices


def local_assignment(queries: np.ndarray, points: np.ndarray, backbone: np.ndarray, rings1: sp.spmatrix,
                     rings2: sp.spmatrix) -> np.ndarray:
    """A linear assignment among mesh neighbours of the previous map and of the nearest neighbours.

    Why: :func:`sparse_assignment` needs the dense ``n x n`` costs to find each vertex's spectrally nearest
    candidates (about 2.3 s a round at 6,890 vertices). Once the map is roughly in place (after ZoomOut, from
    :func:`nearest_permutation`, or after a round), the right partner lies near the previous one, or near where
    the embedding now points: two mesh rings of both (:func:`local_candidate_graph`, about 27 candidates a vertex
    on FAUST) take about 1 s a round. Five such rounds after a dense one reached the same FAUST map (0.00773 m)
    as the spectral candidates; six from :func:`nearest_permutation`, with no dense round, 0.00794 m
    (``docs/matching.md``). Without lapx, or should LAPMOD fail, the dense assignment.

    Parameters
    ----------
    queries : (n, d) float ndarray
        The target vertices' embedding.
    points : (n, d) float ndarray
        The source vertices' embedding.
    backbone : (n,) int ndarray
        A permutation of ``range(n)`` (the previous assignment); its pairs are candidates.
    rings1, rings2 : (n, n) sparse matrices
        Neighbourhoods on the source and the target (:func:`mesh_rings`).

    Returns
    -------
    (n,) int64 ndarray
        Each target vertex's source vertex, a permutation.
    """
    n = len(points)
    backbone = np.asarray(backbone, dtype=np.int64)
    if queries.shape[0] != n or backbone.shape != (n,) or not np.array_equal(np.sort(backbone), np.arange(n)) \
            or rings1.shape != (n, n) or rings2.shape != (n, n):
        raise VolFMapsError("local_assignment needs as many target as source vertices, a permutation of the "
                            "source vertices as its backbone and (n, n) neighbourhoods")
    if not (np.isfinite(queries).all() and np.isfinite(points).all()):
        raise VolFMapsError("the one-to-one assignment got non-finite costs (a NaN or infinite spectral "
                            "embedding: check the meshes for degenerate parts, or set bijective_iterations=0)")
    if _lapmod is not None and n > 1:
        x = _solve_sparse(n, *local_candidate_graph(queries, points, backbone, rings1, rings2))
        if x is not None:
            return x
    return _assign(queries, points)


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
    candidates: int | None = None,
    neighbourhoods: tuple[sp.spmatrix, sp.spmatrix] | None = None,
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
        Assignments (each about 4.5 s at 6,890 vertices dense, 2.3 s on spectral candidates, 0.8 s on mesh
        rings). At least 1.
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
    candidates : int, optional
        With as many target as source vertices, solve each assignment after the first :data:`DENSE_FIRST_ROUNDS`
        among about this many candidate partners per vertex (:func:`sparse_assignment`; e.g.
        :data:`ASSIGNMENT_CANDIDATES`), the previous assignment among them. None: dense assignments.
    neighbourhoods : (source rings, target rings), optional
        With ``candidates``: every round takes its candidates from these mesh neighbourhoods (:func:`mesh_rings`,
        :func:`local_assignment`) instead of the spectrally nearest ones, with no dense round; the first round's
        backbone is :func:`nearest_permutation` of the nearest-neighbour map.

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
    rings = neighbourhoods is not None
    C = np.array(C_12, dtype=np.float64)
    fit = NestedLeastSquares(sqrt_w * phi2[:, :k2])
    changed: list[float] = []
    for it in range(int(iterations)):
        report(it / int(iterations), f"one-to-one map {it + 1}/{iterations}")
        backbone = None
        if candidates is not None and len(phi1) == len(phi2) and (it >= DENSE_FIRST_ROUNDS or rings):
            if it > 0:
                backbone = previous
            elif rings:
                backbone = nearest_permutation(queries, points, previous)
            else:  # DENSE_FIRST_ROUNDS = 0
                backbone = to_permutation(previous, len(phi1))
        p2p = assignment_map(C, phi1, phi2, features1, features2, child_process, report, candidates, backbone,
                             neighbourhoods)
        changed.append(float(np.mean(p2p != previous)))
        if unstable is not None and changed[-1] > unstable[0 if it == 0 else 1]:
            return np.array(C_12, dtype=np.float64), None, changed
        previous = p2p
        C = fit(k2, sqrt_w * phi1[p2p, :k1])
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
