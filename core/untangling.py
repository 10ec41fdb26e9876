"""Foldover-free tet meshes: move free vertices until no tet is inverted.

This follows Garanzha, Kaporin, Kudryavtseva, Protais, Ray and Sokolov, "Foldover-free maps in 50 lines
of code" (SIGGRAPH 2021). Each tet's Jacobian ``J`` (its current shape against a reference shape) enters
the energy

    ``(1 - theta) |J|_F^2 / chi(det J, eps)^(2/3) + theta (det J^2 + 1) / chi(det J, eps)``

weighted by the reference volume, with ``chi(D, eps) = (D + sqrt(eps^2 + D^2)) / 2``: a smooth stand-in
for ``det J`` that stays positive when a tet is inverted, so the energy is finite on a tangled mesh and
becomes a barrier against inversion as ``eps`` shrinks. Each outer step minimises the energy with
L-BFGS at fixed ``eps`` and then lowers ``eps`` by the paper's rule; it stops once no tet is inverted
and the energy has settled. The authors' C++ code passes the whole Locally Injective Mappings
Benchmark; this is our own vectorised NumPy version (the energy and its gradient are a handful of
array expressions over all tets, no Python loop over tets). No maintained Python library offers it.

An optional soft pull of some vertices towards given positions (``anchors``) lets a placed volume keep
its boundary near the target surface while boundary vertices are free to slide where holding them
exactly would keep a tet inverted.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize as opt
import scipy.sparse as sp

from .eigen import blas_threads
from .errors import VolFMapsError
from .mesh import tet_signed_volumes
from .progress import CancelFlag, ProgressCallback, Reporter

__all__ = ["untangle", "tet_jacobian_dets"]

#: Weight of the volume term: the authors' 3D value.
THETA = 0.5
#: Reference volumes below this fraction of the mean are replaced by a regular tet of the mean volume.
DEGENERATE_REFERENCE = 1e-10

_CORNER_GRADIENTS = np.array([[-1.0, -1.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def _chi(eps: float, det: np.ndarray) -> np.ndarray:
    root = np.sqrt(eps * eps + det * det)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # the second form is the same value without the cancellation of det + root for negative det
        return np.where(det > 0, 0.5 * (det + root), 0.5 * eps * eps / (root - det))


def _reference_gradients(
    reference: np.ndarray, tets: np.ndarray, regular: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Per-tet gradients of the 4 barycentric functions on the reference shape, and its volumes.

    With ``regular`` every tet's reference is a regular tet of the mean (unsigned) reference volume.

    Returns
    -------
    G : (T, 4, 3) float ndarray
    volumes : (T,) float ndarray
        Positive (the tets are reordered to positive reference orientation beforehand).
    """
    p = reference[tets]
    edges = p[:, 1:] - p[:, :1]  # (T, 3, 3): rows are the edge vectors
    volumes = np.linalg.det(edges) / 6.0
    mean = float(np.mean(np.abs(volumes))) if len(volumes) else 1.0
    bad = np.ones(len(volumes), dtype=bool) if regular else np.abs(volumes) <= DEGENERATE_REFERENCE * max(mean, 1e-300)
    if bad.any():  # a regular tet of the mean volume stands in for a flat reference tet
        a = np.cbrt(mean * 6.0 * np.sqrt(2.0))
        regular = a * np.array([[0.5, 0.0, -0.5 / np.sqrt(2.0)], [-0.5, 0.0, -0.5 / np.sqrt(2.0)],
                                [0.0, -0.5, 0.5 / np.sqrt(2.0)], [0.0, 0.5, 0.5 / np.sqrt(2.0)]])
        edges[bad] = regular[1:] - regular[:1]
        volumes[bad] = np.linalg.det(regular[1:] - regular[:1]) / 6.0
    inv_t = np.linalg.inv(edges).transpose(0, 2, 1)
    return np.einsum("ij,tjk->tik", _CORNER_GRADIENTS, inv_t), np.abs(volumes)


def tet_jacobian_dets(vertices: np.ndarray, tets: np.ndarray, reference_vertices: np.ndarray) -> np.ndarray:
    """det J of each tet against its reference shape: current volume / reference volume, signed.

    Parameters
    ----------
    vertices, reference_vertices : (n, 3) float ndarray
    tets : (T, 4) int ndarray

    Returns
    -------
    (T,) float ndarray
        Negative or zero where a tet is inverted relative to the reference's orientation.
    """
    cur = tet_signed_volumes(np.asarray(vertices, float), tets)
    ref = tet_signed_volumes(np.asarray(reference_vertices, float), tets)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ref != 0, cur / ref, 0.0)


def _as_fixed_mask(fixed, n: int) -> np.ndarray:
    arr = np.asarray(fixed if fixed is not None else np.zeros(0, dtype=np.int64))
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise VolFMapsError(f"fixed as a mask must have one entry per vertex ({n}), got shape {arr.shape}")
        return arr.copy()
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise VolFMapsError("fixed must be vertex ids (integers) or a boolean mask")
    arr = arr.astype(np.int64).ravel()
    if arr.size and (arr.min() < 0 or arr.max() >= n):
        raise VolFMapsError(f"fixed vertex ids must be in 0..{n - 1}")
    mask = np.zeros(n, dtype=bool)
    mask[arr] = True
    return mask


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (T, 3) arrays (``np.cross`` without its per-call overhead)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def untangle(
    vertices: np.ndarray,
    tets: np.ndarray,
    fixed,
    reference_vertices: np.ndarray | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
    *,
    anchors: np.ndarray | None = None,
    anchor_positions: np.ndarray | None = None,
    anchor_weight: float = 1.0,
    max_outer: int = 500,
    max_inner: int = 400,
    max_evaluations: int = 20000,
    relax_valid: bool = False,
    stop_when_valid: bool = False,
    start_eps: float | None = None,
    stats: dict | None = None,
) -> np.ndarray:
    """Move the free vertices of a tet mesh until no tet is inverted, keeping ``fixed`` ones in place.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
        Current positions, possibly with inverted tets.
    tets : (T, 4) int ndarray
    fixed : (k,) int ndarray or (n,) bool ndarray
        Vertices that do not move (returned bit for bit).
    reference_vertices : (n, 3) float ndarray, optional
        The shape each tet should resemble and whose orientation counts as positive (e.g. the source
        tet mesh); default: ``vertices`` itself, where the orientation of most of the volume counts.
        It is scaled to the current total volume, so only its shape matters.
    progress, cancel
        See :mod:`core.progress`.
    anchors : (a,) int ndarray, optional
        Free vertices pulled softly towards ``anchor_positions`` (e.g. boundary vertices towards the
        target surface, when holding them exactly would keep a tet inverted).
    anchor_positions : (a, 3) float ndarray, optional
    anchor_weight : float
        Strength of that pull: 1 makes a displacement of one mean tet edge cost about as much as
        distorting one tet to twice its size.
    max_outer, max_inner : int
        Outer (``eps``) steps and L-BFGS iterations per step.
    max_evaluations : int
        Energy evaluations allowed in all (20,000; each costs about 1.4 ms per 1,000 tets); past them the
        best positions so far are returned and ``stats["inverted_after"]`` says what is left.
    relax_valid : bool
        Also minimise the energy when no tet is inverted (an elastic relaxation towards the reference
        shapes); by default a valid mesh is returned unchanged.
    stop_when_valid : bool
        Stop after the first outer step that leaves no tet inverted, instead of waiting for the energy to
        settle (faster; the tets are valid but less evenly shaped).
    start_eps : float, optional
        The regularisation of the first step. None: 1 when some tet is inverted, else 1e-10, the barrier
        itself, so that relaxing a valid mesh folds no tet; 1 on a valid mesh lets it move much further in
        the same budget (a rest shape pulled onto a far pose) at the risk of folds left at the end.
    stats : dict, optional
        Filled with ``inverted_before``, ``inverted_after``, ``det_min_before/after``, ``outer_steps``,
        ``evaluations`` and the ``volume_ratio_min/max`` after (against the scaled reference).

    Returns
    -------
    (n, 3) float ndarray
        New positions; ``fixed`` rows equal the input's.
    """
    report = Reporter(progress, cancel)
    X0 = np.array(vertices, dtype=np.float64)
    tets = np.asarray(tets)
    if X0.ndim != 2 or X0.shape[1] != 3:
        raise VolFMapsError(f"vertices must be (n, 3), got shape {X0.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or not np.issubdtype(tets.dtype, np.integer):
        raise VolFMapsError(f"tets must be (T, 4) integer vertex ids, got shape {tets.shape}")
    n = len(X0)
    tets = tets.astype(np.int64)
    if tets.size and (tets.min() < 0 or tets.max() >= n):
        raise VolFMapsError(f"tet vertex ids must be in 0..{n - 1}")
    if not np.isfinite(X0).all():
        raise VolFMapsError("vertices contain NaN or infinite coordinates: fix the input positions first")
    ref = X0 if reference_vertices is None else np.asarray(reference_vertices, dtype=np.float64)
    if ref.shape != X0.shape or not np.isfinite(ref).all():
        raise VolFMapsError(f"reference_vertices must be finite and of shape {X0.shape}")
    if start_eps is not None and not (isinstance(start_eps, (int, float)) and 0 < start_eps < np.inf):
        raise VolFMapsError(f"start_eps must be a positive number (or None: chosen from the start), got {start_eps!r}")
    fixed_mask = _as_fixed_mask(fixed, n)
    if anchors is not None:
        anchors = np.asarray(anchors, dtype=np.int64).ravel()
        anchor_positions = np.asarray(anchor_positions, dtype=np.float64).reshape(-1, 3)
        if len(anchors) != len(anchor_positions) or (anchors.size and (anchors.min() < 0 or anchors.max() >= n)):
            raise VolFMapsError("anchors must be vertex ids in range with one (3,) position each")
        if not np.isfinite(anchor_positions).all():
            raise VolFMapsError("anchor_positions contain NaN or infinite values")
        keep = ~fixed_mask[anchors]
        anchors, anchor_positions = anchors[keep], anchor_positions[keep]

    # positive reference orientation per tet: swapping two corners flips reference and current alike. Without
    # a reference, the input's majority orientation counts as positive and every tet's reference shape is a
    # regular tet of the mean volume (the input's own shape would make an inverted tet its own reference)
    tets = tets.copy()
    ref_vol = tet_signed_volumes(ref, tets)
    flip = np.full(len(tets), ref_vol.sum() < 0) if reference_vertices is None else ref_vol < 0
    tets[flip, 0], tets[flip, 1] = tets[flip, 1], tets[flip, 0].copy()
    regular = reference_vertices is None

    # units: the current volume, and the mean reference tet of volume 1
    cur_vol = tet_signed_volumes(X0, tets)
    total = float(cur_vol.sum())
    if not total > 0.1 * float(np.abs(cur_vol).sum()):
        total = float(np.abs(cur_vol).sum())
    ref_total = float(np.abs(ref_vol).sum())
    if not (total > 0 and ref_total > 0):
        raise VolFMapsError("the tet mesh has no volume (every tet is flat): nothing to untangle")
    centre = X0.mean(axis=0)
    unit = np.cbrt(total / max(len(tets), 1))
    ref_scale = np.cbrt(total / ref_total) / unit
    G, w = _reference_gradients((ref - ref.mean(axis=0)) * ref_scale, tets, regular)
    X = (X0 - centre) / unit
    free = ~fixed_mask
    free_ids = np.flatnonzero(free)
    if anchors is not None and len(anchors):
        a_pos = (anchor_positions - centre) / unit
        slot = np.full(n, -1, dtype=np.int64)
        slot[free_ids] = np.arange(len(free_ids))
        a_slot = slot[anchors]
        a_weight = float(anchor_weight) * np.full(len(anchors), 1.0)
    else:
        a_pos = a_slot = a_weight = None
    evaluations = [0]
    # J = sum_c x_c (x) G_c as sparse products: rows e*T + t of ``D`` give column e of tet t's Jacobian
    T_count = len(tets)
    rows = (np.arange(3)[:, None, None] * T_count + np.arange(T_count)[None, :, None]).repeat(4, axis=2)
    D = sp.csr_matrix((G.transpose(2, 0, 1).ravel(), (rows.ravel(), np.tile(tets, (3, 1, 1)).ravel())),
                      shape=(3 * T_count, n))
    D_free = D[:, free_ids].tocsr()
    D_free_T = D_free.T.tocsr()
    J_fixed = D[:, np.flatnonzero(fixed_mask)] @ X[fixed_mask] if fixed_mask.any() else 0.0

    def jacobians_of_free(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Y = D_free @ x.reshape(-1, 3) + J_fixed
        c0, c1, c2 = Y[:T_count], Y[T_count:2 * T_count], Y[2 * T_count:]  # (T, 3): column e, rows d
        # cofactor matrix K (K[t, d, e] = d det / d J[t, d, e]) column by column: K_col0 = c1 x c2, ...
        k0, k1, k2 = _cross(c1, c2), _cross(c2, c0), _cross(c0, c1)
        det = np.einsum("ij,ij->i", c0, k0)
        return (c0, c1, c2), (k0, k1, k2), det

    def energy(x: np.ndarray, eps: float) -> tuple[float, np.ndarray]:
        evaluations[0] += 1
        if evaluations[0] % 16 == 0:
            report.check()
        cols, cof, det = jacobians_of_free(x)
        c1 = _chi(eps, det)
        c2 = np.cbrt(c1) ** 2
        c3 = 0.5 + det / (2.0 * np.sqrt(eps * eps + det * det))
        f = sum(np.einsum("ij,ij->i", c, c) for c in cols) / c2
        g = (1.0 + det * det) / c1
        F = float(np.dot((1.0 - THETA) * f + THETA * g, w))
        a = (2.0 * (1.0 - THETA) * w / c2)[:, None]
        b = (w * ((1.0 - THETA) * (-2.0 * f * c3 / (3.0 * c1)) + THETA * (2.0 * det - g * c3) / c1))[:, None]
        dY = np.concatenate([a * c + b * k for c, k in zip(cols, cof)])
        grad = D_free_T @ dY
        if a_slot is not None:
            diff = x.reshape(-1, 3)[a_slot] - a_pos
            F += float(np.dot(a_weight, np.einsum("ij,ij->i", diff, diff)))
            np.add.at(grad, a_slot, 2.0 * a_weight[:, None] * diff)
        return F, grad.ravel()

    _, _, det = jacobians_of_free(X[free].ravel())
    info = {"inverted_before": int((det <= 0).sum()), "det_min_before": float(det.min()) if len(det) else 0.0}
    x = X[free].ravel()
    # a valid start is relaxed with the barrier itself (eps ~ 0), so no step can fold a tet it did not have;
    # eps = 1 would let the first minimisation fold tets it then has to undo (a rest shape pulled towards a
    # map often ended with folds left when the budget ran out)
    eps = float(start_eps) if start_eps is not None else 1.0 if info["inverted_before"] > 0 else 1e-10
    steps = 0
    if free_ids.size and len(tets) and (info["inverted_before"] > 0 or relax_valid):
        # scipy >= 1.15's L-BFGS-B makes many small BLAS calls; with more than one OpenBLAS thread on a busy
        # machine they cost 25x (scipy#22438, #23191: a 4,366-vertex placement 84-113 s, 3.5 s on one thread)
        with blas_threads(1):
            x, steps = _barrier_steps(energy, lambda x: jacobians_of_free(x)[2], x, eps, evaluations,
                                      max_outer=max_outer, max_inner=max_inner, max_evaluations=max_evaluations,
                                      stop_when_valid=stop_when_valid, report=report)
    out = X0.copy()
    if steps:
        out[free] = x.reshape(-1, 3) * unit + centre
    # tets are ordered so that the reference is positive: a ratio <= 0 is an inverted tet
    scaled_ref = np.abs(tet_signed_volumes(ref, tets)) * (ref_scale * unit) ** 3
    if regular:
        scaled_ref = np.full(len(tets), float(scaled_ref.mean()) if len(tets) else 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(scaled_ref > 0, tet_signed_volumes(out, tets) / scaled_ref, 0.0)
    info.update(inverted_after=int((ratio <= 0).sum()), det_min_after=float(ratio.min()) if len(ratio) else 0.0,
                volume_ratio_min=float(ratio.min()) if len(ratio) else 0.0,
                volume_ratio_max=float(ratio.max()) if len(ratio) else 0.0,
                outer_steps=steps, evaluations=evaluations[0])
    if stats is not None:
        stats.update(info)
    report(1.0, f"untangling done: {info['inverted_after']} inverted tets")
    return out


def _barrier_steps(energy, determinants, x: np.ndarray, eps: float, evaluations: list[int], *, max_outer: int,
                   max_inner: int, max_evaluations: int, stop_when_valid: bool, report: Reporter
                   ) -> tuple[np.ndarray, int]:
    """The outer loop of the untangling: L-BFGS-B on ``energy(x, eps)`` (value, gradient), ``eps`` lowered after
    each step as in Garanzha et al. 2021 from the smallest of ``determinants(x)`` (T,).

    Returns the free coordinates (3 m,) reached and the number of outer steps taken; ``evaluations[0]`` counts
    the energy evaluations (``energy`` increments it).
    """
    steps = 0
    for steps in range(1, max_outer + 1):
        E_prev = energy(x, eps)[0]
        inner = max(1, min(max_inner, max_evaluations - evaluations[0]))
        res = opt.minimize(energy, x, args=(eps,), jac=True, method="L-BFGS-B",
                           options={"maxiter": inner, "maxfun": inner + 20, "maxcor": 10, "gtol": 1e-7,
                                    "ftol": 1e-12})
        x = res.x
        E = energy(x, eps)[0]
        det = determinants(x)
        det_min = float(det.min())
        n_inv = int((det <= 0).sum())
        report(min(steps / max_outer, 0.99), f"untangling: {n_inv} inverted tets, step {steps}")
        sigma = max(1.0 - E / E_prev, 0.1)
        mu = (1.0 - sigma) * float(_chi(eps, np.array([det_min]))[0])
        eps = 2.0 * np.sqrt(mu * (mu - det_min)) if det_min < mu else 1e-10
        if det_min > 0 and (stop_when_valid or abs(E_prev - E) / E < 1e-5):
            break
        if evaluations[0] >= max_evaluations:
            break
    return x, steps
