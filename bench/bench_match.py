"""Stage times and peak memory of ``core.match``; full vs fast ZoomOut side by side.

Cases (each in a fresh process):
- FAUST tr_reg_089 -> tr_reg_090 (surfaces, tetrahedralised; ground truth = identity) with
  5 farthest-point landmarks: the volume pipeline (2.6k tet vertices, fewer than fast ZoomOut's
  5000 samples, so only full ZoomOut) and the surface pipeline (6890 vertices) with full and fast
  ZoomOut;
- a generated twisted + bent bar of about 55k tet vertices (identity ground truth), full ZoomOut
  against fast ZoomOut: time ratio and mean geodesic error.

Prints Markdown tables and writes bench/results/match.json.

    python bench/bench_match.py [--skip-faust] [--bar 80 25 25] [--samples 2000]
"""

from __future__ import annotations

import argparse

from _common import ROOT, isolated, print_table, write_results

FAUST = ROOT.parent / "shared" / "data" / "surface" / "faust"


def faust_case(space: str, zoom: str) -> dict:
    import numpy as np

    import core
    from core import metrics
    from core.pointmap import farthest_point_sampling

    src = core.read_mesh(FAUST / "tr_reg_089.off")
    tgt = core.read_mesh(FAUST / "tr_reg_090.off")
    lm = farthest_point_sampling(tgt.vertices, 5)
    opts = core.MatchOptions.paper(space=space, correspondence="landmarks", landmarks=np.column_stack([lm, lm]),
                             zoomout=zoom)
    r = core.match(src, tgt, opts)
    gt = np.arange(tgt.n_vertices)
    return {
        "case": f"FAUST 089->090 {space}, {zoom} ZoomOut",
        "space": space,
        "zoomout": zoom,
        "vertices": r.diagnostics["sizes"]["target_" + ("tet_vertices" if space == "volume" else "surface_vertices")],
        "mean_euclidean_m": float(metrics.euclidean_error(r.surface_map, gt, src.vertices).mean()),
        "mean_geodesic": float(metrics.geodesic_error(r.surface_map, gt, src).mean()),
        **{f"t_{k}": v for k, v in r.diagnostics["timings"].items()},
        "total_s": r.diagnostics["total_seconds"],
    }


def bar_case(resolution: tuple, zoom: str, samples: int) -> dict:
    import numpy as np

    import core
    from core import metrics
    from core.shapes import twisted_bar

    rest, bent = twisted_bar(tuple(resolution), length=4.0, twist=np.pi / 2, bend=np.pi / 3)
    opts = core.MatchOptions.paper(correspondence="identity", n_eigen=125, zoomout=zoom, fast_samples=samples,
                             transfer_volume=False)
    r = core.match(rest, bent, opts)
    sample = np.arange(0, bent.n_vertices, 97)  # geodesic error on every 97th vertex (Dijkstra cost)
    err = metrics.geodesic_error(r.volume_map, np.arange(bent.n_vertices), rest, sample=sample)
    return {
        "case": f"bar {rest.n_vertices} V, {zoom} ZoomOut",
        "vertices": rest.n_vertices,
        "mean_geodesic": float(err.mean()),
        **{f"t_{k}": v for k, v in r.diagnostics["timings"].items()},
        "total_s": r.diagnostics["total_seconds"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--skip-faust", action="store_true")
    parser.add_argument("--bar", type=int, nargs=3, default=[80, 25, 25])
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--timeout", type=float, default=3600)
    args = parser.parse_args()
    rows = []
    if not args.skip_faust and FAUST.is_dir():
        for space, zoom in (("volume", "full"), ("surface", "full"), ("surface", "fast")):
            rows.append(isolated(faust_case, space, zoom, timeout=args.timeout))
            print(rows[-1], flush=True)
    bar = {}
    for zoom in ("fast", "full"):
        bar[zoom] = isolated(bar_case, args.bar, zoom, args.samples, timeout=args.timeout)
        rows.append(bar[zoom])
        print(rows[-1], flush=True)
    cols = ["case", "vertices", "mean_euclidean_m", "mean_geodesic", "t_tetrahedralize", "t_eigenbasis",
            "t_initial_map", "t_zoomout", "t_pointmaps", "t_transfer_volume", "total_s", "peak_rss_mb", "error"]
    print_table(rows, cols)
    faust = {r["zoomout"]: r for r in rows if r.get("space") == "surface"}
    for full, fast in ((faust.get("full"), faust.get("fast")), (bar["full"], bar["fast"])):
        if full and fast and "t_zoomout" in full and "t_zoomout" in fast:
            ratio = full["t_zoomout"] / max(fast["t_zoomout"], 1e-9)
            rel = fast["mean_geodesic"] / max(full["mean_geodesic"], 1e-12)
            print(f"\n{full['case'].split(',')[0]}: fast ZoomOut {ratio:.1f}x faster than full at {full['vertices']} "
                  f"vertices; mean geodesic error {rel:.2f}x the full one")
    print(f"wrote {write_results('match', rows)}")


if __name__ == "__main__":
    main()
