"""Is the volume spectrum converged at the tet resolution matching uses? FAUST tr_reg_089.

Tetrahedralises one FAUST surface at several fTetWild edge lengths and compares eigenvalues 1, 5,
10, 20, 60 and 120 (lumped mass) with those of the finest mesh. Prints a Markdown table and writes
``bench/results/tet_convergence.json``. About 2.5 minutes on 2 cores (the finest mesh takes 1.5).

    python bench/bench_tet_convergence.py
"""

from __future__ import annotations

import time

from _common import ROOT, print_table, write_results

SURFACE = ROOT.parent / "shared" / "data" / "surface" / "faust" / "tr_reg_089.off"
EDGE_LENGTH_FACS = (0.03, 0.02, 0.012, 0.008)  # 0.03 is the balanced preset's
INDICES = (1, 5, 10, 20, 60, 120)


def main() -> None:
    import core
    from core.basis import eigen_basis

    if not SURFACE.is_file():
        raise SystemExit(f"needs {SURFACE} (see ../shared/data/README.md)")
    surface = core.read_mesh(SURFACE)
    rows, evals = [], []
    for fac in EDGE_LENGTH_FACS:
        start = time.perf_counter()
        tets, _ = core.tetrahedralize(surface, "balanced", edge_length_fac=fac)
        evals.append(eigen_basis(tets, max(INDICES) + 1).evals[list(INDICES)])
        rows.append({"edge_length_fac": fac, "tet_vertices": tets.n_vertices,
                     "boundary_vertices": len(tets.boundary.vertex_ids),
                     "seconds": round(time.perf_counter() - start, 1)})
        print(rows[-1], flush=True)
    for row, ev in zip(rows, evals):
        row.update({f"lambda_{i} off %": round(100 * (e / f - 1), 1) for i, e, f in zip(INDICES, ev, evals[-1])})
        row["eigenvalues"] = [round(float(e), 3) for e in ev]
    print_table(rows, ["edge_length_fac", "tet_vertices", "boundary_vertices", "seconds"]
                + [f"lambda_{i} off %" for i in INDICES])
    meta = {"surface": SURFACE.name, "input_vertices": surface.n_vertices}
    print(f"wrote {write_results('tet_convergence', rows, meta)}")


if __name__ == "__main__":
    main()
