"""The one-to-one refinement (``MatchOptions.bijective_iterations``) on pairs with ground truth.

For each pair: the product defaults with the refinement off (0) and on (6 rounds, forced even where the
default would skip it), each in its own process. Reports the mean error (FAUST: Euclidean in metres; the
others geodesic / sqrt(area)), coverage (mass share of the source hit), the share of the map each round
changed, and the seconds of the rounds. Writes bench/results/one_to_one.json.

    python bench/bench_one_to_one.py [--pairs FAUST FAUST_r TOSCA] [--landmarks]
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import ROOT, isolated, print_table, write_results

DATA = ROOT.parent / "shared" / "data"
FOLDERS = {"FAUST ": "faust", "FAUST_r": "faust_r", "TOSCA": "tosca_iso", "cat": "lion_cat"}


def case(prefix: str, rounds: int, landmarks: bool) -> dict:
    import core
    from core import metrics
    from core.experiments import surface_pairs
    from core.pointmap import farthest_point_sampling

    rows = []
    for pair in surface_pairs(DATA, quick=False, only=(FOLDERS[prefix],)):
        if not pair["name"].startswith(prefix):
            continue
        s, t, gt, covered = pair["source"], pair["target"], pair["gt"], pair["covered"]
        opts = {"transfer_volume": False, "bijective_iterations": rounds}
        if landmarks:
            lm_t = covered[farthest_point_sampling(t.vertices[covered], 5)]
            opts.update(correspondence="landmarks", landmarks=np.column_stack([gt[lm_t], lm_t]))
        r = core.match(s, t, core.MatchOptions(**opts))
        if prefix == "FAUST ":
            error = float(metrics.euclidean_error(r.surface_map[covered], gt[covered], s.vertices).mean())
        else:
            sample = covered[:: max(1, len(covered) // 1500)]
            error = float(metrics.geodesic_error(r.surface_map[sample], gt[sample], s).mean())
        one = r.diagnostics["one_to_one"]
        rows.append({"pair": pair["name"], "landmarks": 5 if landmarks else 0, "rounds": rounds,
                     "error": round(error, 5), "coverage": round(metrics.coverage(r.surface_map, s), 4),
                     "changed": one.get("changed", []), "skipped": one.get("skipped", ""),
                     "round_seconds": one.get("seconds", 0.0), "seconds": r.diagnostics["total_seconds"]})
    return {"rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", nargs="+", default=["FAUST ", "FAUST_r", "TOSCA"], help="pair name prefixes")
    parser.add_argument("--landmarks", action="store_true", help="5 farthest-point landmarks with true partners")
    args = parser.parse_args()
    rows = []
    for prefix in args.pairs:
        prefix = "FAUST " if prefix == "FAUST" else prefix
        for rounds in (0, 6):
            out = isolated(case, prefix, rounds, args.landmarks)
            rows += out.get("rows", [{"pair": prefix, "rounds": rounds, "skipped": out.get("error", "")}])
    print_table(rows, ["pair", "landmarks", "rounds", "error", "coverage", "round_seconds", "seconds", "skipped"])
    write_results("one_to_one", rows)


if __name__ == "__main__":
    main()
