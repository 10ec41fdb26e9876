"""Tetrahedralisation benchmark: fTetWild presets vs pytetwild's defaults on FAUST tr_reg_089.

Prints time, sizes and quality (inverted tets, min dihedral angle, share of negative cotangent
weights, distance of the input surface from the tet boundary) and writes
bench/results/tetrahedralize.json.

    python bench/bench_tetrahedralize.py [--surface PATH] [--presets draft balanced fine defaults]
"""

from __future__ import annotations

import argparse
import time

from _common import ROOT, isolated, print_table, write_results

DEFAULT_SURFACE = ROOT.parent / "shared" / "data" / "surface" / "faust" / "tr_reg_089.off"
PYTETWILD_DEFAULTS = dict(edge_length_fac=0.05, epsilon=1e-3, stop_energy=10.0, num_opt_iter=80)


def case(path: str, preset: str) -> dict:
    import numpy as np

    from core import read_mesh, tet_quality, tetrahedralize

    surface = read_mesh(path)
    t = time.perf_counter()
    if preset == "defaults":
        tets, emb = tetrahedralize(surface, "balanced", **PYTETWILD_DEFAULTS)
    else:
        tets, emb = tetrahedralize(surface, preset)
    seconds = time.perf_counter() - t
    diag = float(np.linalg.norm(np.ptp(surface.vertices, axis=0)))
    return {"preset": preset, "seconds": seconds, "tet_vertices": tets.n_vertices, "tets": tets.n_tets,
            **tet_quality(tets), "max_distance_rel": float(emb.distance.max()) / diag,
            "mean_distance_rel": float(emb.distance.mean()) / diag}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--surface", default=str(DEFAULT_SURFACE))
    parser.add_argument("--presets", nargs="+", default=["draft", "balanced", "fine", "defaults"])
    args = parser.parse_args()
    rows = []
    for p in args.presets:
        row = isolated(case, args.surface, p)
        rows.append(row)
        print(row, flush=True)
    print(f"\nfTetWild on {args.surface}")
    print_table(rows, ["preset", "seconds", "tet_vertices", "tets", "inverted", "min_dihedral_deg",
                       "negative_weight_share", "max_distance_rel", "mean_distance_rel", "peak_rss_mb"])
    print(f"\nwrote {write_results('tetrahedralize', rows, {'surface': args.surface})}")


if __name__ == "__main__":
    main()
