"""Assembly and eigen-solve benchmark on generated cube tet meshes (~10k, 50k, 200k vertices).

For each size: our stiffness assembly vs libigl's cotmatrix (when installed), and for k = 100, 200
our eigen-solver (shift-invert Lanczos on a symmetric-mode SuperLU factorisation, 1 BLAS thread)
vs the plain ``scipy.sparse.linalg.eigsh(S, k, M=A, sigma=...)`` baseline with scipy's default
SuperLU, each in a fresh process so peak memory is per case. Prints Markdown tables and writes
bench/results/spectrum.json.

    python bench/bench_spectrum.py [--resolutions 21 36 58] [--k 100 200] [--timeout 1800]
"""

from __future__ import annotations

import argparse
import time

from _common import isolated, print_table, write_results


def assembly_case(resolution: int) -> dict:
    import numpy as np

    from core.operators import tet_cotangent_stiffness, tet_mass
    from core.shapes import box_tet_mesh

    mesh = box_tet_mesh(resolution)
    out = {"n": mesh.n_vertices, "tets": mesh.n_tets}
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        tet_cotangent_stiffness(mesh.vertices, mesh.tets)
        tet_mass(mesh.vertices, mesh.tets)
        best = min(best, time.perf_counter() - t)
    out["ours_s"] = best
    try:
        import igl

        best = np.inf
        for _ in range(3):
            t = time.perf_counter()
            igl.cotmatrix(mesh.vertices, mesh.tets)
            best = min(best, time.perf_counter() - t)
        out["libigl_cotmatrix_s"] = best
    except ImportError:
        out["libigl_cotmatrix_s"] = float("nan")
    return out


def eigen_case(resolution: int, k: int, method: str) -> dict:
    import numpy as np
    import scipy.sparse.linalg as spla
    from threadpoolctl import threadpool_limits

    from core.eigen import _default_sigma, eigensolve
    from core.operators import tet_cotangent_stiffness, tet_mass
    from core.shapes import box_tet_mesh

    mesh = box_tet_mesh(resolution)
    S = tet_cotangent_stiffness(mesh.vertices, mesh.tets)
    A = tet_mass(mesh.vertices, mesh.tets)
    t = time.perf_counter()
    if method == "eigsh-baseline":
        with threadpool_limits(1):
            evals = np.sort(spla.eigsh(S, k, M=A, sigma=_default_sigma(S, A), which="LM")[0])
    else:
        evals = eigensolve(S, A, k, method="lanczos").evals
    return {"n": mesh.n_vertices, "k": k, "method": method, "seconds": time.perf_counter() - t,
            "lambda_k": float(evals[-1])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--resolutions", type=int, nargs="+", default=[21, 36, 58])
    parser.add_argument("--k", type=int, nargs="+", default=[100, 200])
    parser.add_argument("--timeout", type=float, default=1800.0)
    args = parser.parse_args()
    rows_asm, rows_eig = [], []
    for r in args.resolutions:
        row = isolated(assembly_case, r, timeout=args.timeout)
        row["ratio_libigl_over_ours"] = row.get("libigl_cotmatrix_s", 0) / max(row.get("ours_s", 1), 1e-9)
        rows_asm.append(row)
        print(f"assembly r={r}: {row}", flush=True)
        for k in args.k:
            pair = {}
            for method in ("volfmaps", "eigsh-baseline"):
                res = isolated(eigen_case, r, k, method, timeout=args.timeout)
                pair[method] = res
                print(f"eigen r={r} k={k} {method}: {res}", flush=True)
            ours, base = pair["volfmaps"], pair["eigsh-baseline"]
            rows_eig.append({
                "n": ours.get("n", base.get("n")), "k": k,
                "volfmaps_s": ours.get("seconds", float("nan")),
                "volfmaps_peak_mb": ours.get("peak_rss_mb", float("nan")),
                "eigsh_s": base.get("seconds", float("nan")),
                "eigsh_peak_mb": base.get("peak_rss_mb", float("nan")),
                "speedup": base.get("seconds", float("nan")) / ours.get("seconds", float("nan")),
                "same_lambda_k": abs(ours.get("lambda_k", 0) - base.get("lambda_k", 1))
                < 1e-8 * abs(ours.get("lambda_k", 1)),
                "errors": "; ".join(e for e in (ours.get("error"), base.get("error")) if e),
            })
    print("\nAssembly (stiffness + lumped mass; libigl: stiffness only), best of 3, seconds")
    print_table(rows_asm, ["n", "tets", "ours_s", "libigl_cotmatrix_s", "ratio_libigl_over_ours",
                           "peak_rss_mb"])
    print("\nEigen-solve, seconds and peak RSS per process (MB)")
    print_table(rows_eig, ["n", "k", "volfmaps_s", "eigsh_s", "speedup", "volfmaps_peak_mb",
                           "eigsh_peak_mb", "same_lambda_k", "errors"])
    path = write_results("spectrum", {"assembly": rows_asm, "eigen": rows_eig})
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
