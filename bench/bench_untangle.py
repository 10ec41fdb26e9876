"""Untangling benchmark: time and iterations of ``core.untangle`` against tet count (10k-200k tets).

Each case is a box tet mesh whose interior vertices are displaced at random by about one tet size (hundreds
to tens of thousands of inverted tets), with the boundary fixed; it runs in its own process. Prints a table
and writes bench/results/untangle.json.

    python bench/bench_untangle.py [--resolutions 12 18 26 33]
"""

from __future__ import annotations

import argparse
import time

from _common import isolated, print_table, write_results


def case(resolution: int, scale: float) -> dict:
    import numpy as np

    from core import untangle
    from core.shapes import box_tet_mesh

    mesh = box_tet_mesh(resolution).oriented()
    fixed = mesh.boundary.vertex_ids
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    vertices = mesh.vertices.copy()
    h = np.cbrt(mesh.volume / mesh.n_tets)
    vertices[free] += np.random.default_rng(0).normal(scale=scale * h, size=(len(free), 3))
    stats: dict = {}
    start = time.perf_counter()
    out = untangle(vertices, mesh.tets, fixed, reference_vertices=mesh.vertices, stats=stats)
    seconds = time.perf_counter() - start
    return {"tets": mesh.n_tets, "vertices": mesh.n_vertices, "seconds": seconds,
            "ms_per_evaluation": 1e3 * seconds / max(stats["evaluations"], 1),
            "fixed_unchanged": bool(np.array_equal(out[fixed], vertices[fixed])), **stats}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--resolutions", type=int, nargs="+", default=[12, 18, 26, 33],
                        help="cells per box side (6 * r^3 tets: 10k, 35k, 105k, 216k)")
    parser.add_argument("--scale", type=float, default=1.0, help="displacement in tet sizes (default 1)")
    args = parser.parse_args()
    rows = [isolated(case, r, args.scale) for r in args.resolutions]
    print_table(rows, ["tets", "inverted_before", "inverted_after", "outer_steps", "evaluations", "seconds",
                       "ms_per_evaluation", "volume_ratio_min", "fixed_unchanged", "peak_rss_mb"])
    print(f"wrote {write_results('untangle', rows, {'scale': args.scale})}")


if __name__ == "__main__":
    main()
