"""Surface matching through the volume (Alg. 3) against the surface pipeline, on pairs with ground truth.

Pairs (``core.experiments.surface_pairs``): FAUST 089 -> 090 (identity), FAUST_r 080 -> 084 (.vts
template correspondence, with the left/right mirrored .sym.vts to detect symmetric flips), TOSCA
cat -> lion (pyFM's approximate lion2cat). For each: surface LBO vs volume LBO, automatic and with
5 landmarks (farthest points on the target and their true images). Reports the mean geodesic error
on the source surface / sqrt(area), the AUC of its cumulative curve, the mean Euclidean error, and
for FAUST_r whether the map is closer to the mirrored truth (a symmetric flip, a failure). Writes
bench/results/surface_pairs.json.

    python bench/bench_surface_pairs.py [--pairs FAUST FAUST_r cat] [--k-init 20 40] [--orientation 0 0.01]
        [--reverse]
"""

from __future__ import annotations

import argparse

from _common import ROOT, isolated, print_table, truth_landmarks, truth_sample, write_results

DATA = ROOT.parent / "shared" / "data"


def case(prefix: str, space: str, landmarks: bool, k_init: int, reverse: bool, orientation: float = 0.0) -> dict:
    import core
    from core import metrics
    from core.experiments import surface_pairs
    folder = {"FAUST ": "faust", "FAUST_r": "faust_r", "cat": "lion_cat"}.get(prefix)
    only = (folder,) if folder else ("faust", "faust_r", "lion_cat")
    pair = next(p for p in surface_pairs(DATA, quick=False, only=only) if p["name"].startswith(prefix))
    s, t, gt = pair["source"], pair["target"], pair["gt"]
    name = pair["name"]
    if reverse:  # only for identity ground truth (same connectivity)
        s, t, name = t, s, f"{name} reversed"
    opts = {"space": space, "k_init": k_init, "orientation_weight": orientation}
    if landmarks:
        opts.update(correspondence="landmarks", landmarks=truth_landmarks(pair, target=t))
    r = core.match(s, t, core.MatchOptions.paper(**opts))
    sample = truth_sample(pair)
    err = metrics.geodesic_error(r.surface_map[sample], gt[sample], s)
    out = {"pair": name, "space": space, "k_init": k_init, "orientation": orientation,
           "landmarks": 5 if landmarks else 0,
           "mean_geodesic": float(err.mean()), "auc": metrics.auc(err),
           "mean_euclidean": float(metrics.euclidean_error(r.surface_map[sample], gt[sample], s.vertices).mean()),
           "seconds": r.diagnostics["total_seconds"]}
    if pair["sym"] is not None:
        err_sym = metrics.geodesic_error(r.surface_map[sample], pair["sym"][sample], s)
        out["mirror_error"] = float(err_sym.mean())
        out["symmetric_flip"] = bool(err_sym.mean() < err.mean())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", nargs="+", default=["FAUST ", "FAUST_r", "cat"],
                        help="name prefixes of core.experiments.surface_pairs")
    parser.add_argument("--k-init", type=int, nargs="+", default=[20, 40])
    parser.add_argument("--reverse", action="store_true", help="swap source and target (FAUST only)")
    parser.add_argument("--orientation", type=float, nargs="+", default=[0.0],
                        help="orientation-term weights to run (default: 0)")
    args = parser.parse_args()
    rows = []
    for pair in args.pairs:
        for k_init in args.k_init:
            for orientation in args.orientation:
                for landmarks in (False, True):
                    for space in ("surface", "volume"):
                        rows.append(isolated(case, pair, space, landmarks, k_init, args.reverse, orientation))
                        print(rows[-1], flush=True)
    print_table(rows, ["pair", "space", "k_init", "orientation", "landmarks", "mean_geodesic", "auc", "mean_euclidean",
                       "mirror_error", "symmetric_flip", "seconds", "error"])
    print(f"wrote {write_results('surface_pairs', rows)}")


if __name__ == "__main__":
    main()
