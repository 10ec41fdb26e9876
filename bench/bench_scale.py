"""``core.match`` at artist resolutions: FAUST 089 -> 090 subdivided 0-4 times (6.9k to 1.76M vertices).

Midpoint subdivision keeps the shape and both meshes' shared numbering, so the truth stays the identity
at every resolution. Each case runs in its own process: the default ``core.match`` with the reference's 5
landmarks (Euclidean farthest points from vertex 0, ground-truth partners) and the volume transfer on.
"after" is the default (working-resolution proxies, :mod:`core.proxy`); "before" matches at full
resolution (``working_vertices=None``), run only where it finishes in reasonable time. Stage times, peak
memory (RSS of the process) and mean error (metres).

    python bench/bench_scale.py [--times 0 1 2 4] [--before 0 1]
"""

from __future__ import annotations

import argparse

from _common import ROOT, isolated, print_table, write_results

FAUST = ROOT.parent / "shared" / "data" / "surface" / "faust"


def case(times: int, full_resolution: bool) -> dict:
    import time

    import numpy as np

    import core
    from core.pointmap import farthest_point_sampling
    from core.shapes import subdivide

    src, tgt = (subdivide(core.read_mesh(FAUST / n), times) for n in ("tr_reg_089.off", "tr_reg_090.off"))
    lm = farthest_point_sampling(src.vertices, 5)
    options = core.MatchOptions(correspondence="landmarks", landmarks=np.column_stack([lm, lm]),
                                working_vertices=None if full_resolution else 8000)
    start = time.perf_counter()
    r = core.match(src, tgt, options)
    seconds = time.perf_counter() - start
    error = float(np.linalg.norm(src.vertices[r.surface_map] - src.vertices, axis=1).mean())
    return {"vertices": src.n_vertices, "mode": "before (full resolution)" if full_resolution else "after (proxies)",
            "seconds": round(seconds, 2), "mean_error_m": error,
            "inverted_tets": r.diagnostics.get("flipped_tets"),
            "timings": r.diagnostics["timings"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--times", type=int, nargs="+", default=[0, 1, 2, 4], help="subdivision steps")
    parser.add_argument("--before", type=int, nargs="+", default=[0, 1],
                        help="subdivision steps also run at full resolution")
    args = parser.parse_args()
    rows = []
    for times in args.times:
        if times in args.before:
            rows.append({"subdivisions": times, **isolated(case, times, True, timeout=3600)})
        rows.append({"subdivisions": times, **isolated(case, times, False, timeout=3600)})
        print(rows[-1], flush=True)
    for r in rows:
        for stage, s in r.pop("timings", {}).items():
            if isinstance(s, float):
                r[f"{stage}_s"] = s
    columns = ["subdivisions", "vertices", "mode", "seconds", "mean_error_m", "inverted_tets", "peak_rss_mb",
               "decimate_s", "tetrahedralize_s", "zoomout_s", "transfer_volume_s", "lift_s", "error"]
    print_table(rows, columns)
    base = next((r for r in rows if r.get("subdivisions") == 0 and r.get("mode", "").startswith("after")), None)
    for r in rows:
        if base and r is not base and "seconds" in r and r["mode"].startswith("after"):
            print(f"{r['vertices']} vertices: time x{r['seconds'] / base['seconds']:.2f}, error "
                  f"{r['mean_error_m']:.4f} m (bar {1.1 * base['mean_error_m'] + 0.002:.4f})")
    print(f"wrote {write_results('scale', rows)}")


if __name__ == "__main__":
    main()
