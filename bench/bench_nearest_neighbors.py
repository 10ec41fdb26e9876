"""Nearest-neighbour search in spectral embeddings: scipy's kd-tree against the blocked BLAS search.

The point-map conversions of ZoomOut search rows of ``Phi1 C^T`` for each row of ``Phi2`` in
20-200 dimensions. The embeddings here are real ones: the first ``d`` mass-orthonormal
eigenfunctions of two generated tet meshes (a bar and the same bar twisted), so the points have
the structure ZoomOut sees. For each size and dimension: the time of ``cKDTree`` (build + query,
one thread and all threads) and of ``core.pointmap.nearest_neighbors`` (BLAS above
``KDTREE_MAX_DIM`` dimensions), and whether the two agree. Writes ``bench/results/nearest_neighbors.json``.

    python bench/bench_nearest_neighbors.py [--cells 40 10 10] [--dims 3 8 12 16 20 40 80 120 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import print_table, write_results


def timed(fn, *args) -> tuple[float, np.ndarray]:
    start = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - start, out


def kdtree_search(queries: np.ndarray, points: np.ndarray, workers: int) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(points).query(queries, workers=workers)[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cells", type=int, nargs=3, action="append",
                        help="bar resolution (repeatable; default: 40 10 10 and 80 20 20: 5k and 36k vertices)")
    parser.add_argument("--dims", type=int, nargs="+", default=[3, 8, 12, 16, 20, 40, 80, 120, 200])
    parser.add_argument("--kdtree-limit", type=float, default=60.0,
                        help="skip further kd-tree runs of a mesh once one takes longer than this (s)")
    args = parser.parse_args()
    import core
    from core.pointmap import KDTREE_MAX_DIM, nearest_neighbors
    from core.shapes import twisted_bar

    rows = []
    for cells in args.cells or [(40, 10, 10), (80, 20, 20)]:
        rest, bent = twisted_bar(tuple(cells), length=4.0, twist=np.pi / 2, bend=np.pi / 3)
        k = max(args.dims)
        b1, b2 = core.eigen_basis(rest, k), core.eigen_basis(bent, k)
        slow = False
        nearest_neighbors(b2.functions[:200, :k], b1.functions[:, :k])  # warm up BLAS's threads
        for d in args.dims:
            points, queries = b1.functions[:, :d], b2.functions[:, :d]
            t_blas, ours = timed(nearest_neighbors, queries, points)
            row = {"vertices": rest.n_vertices, "dims": d, "ours_s": round(t_blas, 3),
                   "ours_path": "kd-tree" if d <= KDTREE_MAX_DIM else "BLAS"}
            if not slow:
                t1, ref = timed(kdtree_search, queries, points, 1)
                tn, _ = timed(kdtree_search, queries, points, -1)
                row.update(kdtree_1thread_s=round(t1, 3), kdtree_all_threads_s=round(tn, 3),
                           speedup_vs_kdtree=round(tn / t_blas, 1), agree=float(np.mean(ref == ours)))
                slow = max(t1, tn) > args.kdtree_limit
            rows.append(row)
            print(row, flush=True)
    print_table(rows, ["vertices", "dims", "ours_path", "ours_s", "kdtree_1thread_s", "kdtree_all_threads_s",
                       "speedup_vs_kdtree", "agree"])
    print(f"wrote {write_results('nearest_neighbors', rows)}")


if __name__ == "__main__":
    main()
