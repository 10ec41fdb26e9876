"""Surface matching through the volume (Alg. 3) against the surface pipeline, on pairs with ground truth.

Pairs: FAUST 090 -> 089 (identity), FAUST_r 080 -> 084 (.vts template correspondence, with the
left/right mirrored .sym.vts to detect symmetric flips), TOSCA cat -> lion (pyFM's approximate
lion2cat). For each: surface LBO vs volume LBO, automatic and with 5 landmarks (farthest points on
the target and their true images). Reports the mean geodesic error on the source surface / sqrt(area),
the AUC of its cumulative curve, and for FAUST_r whether the map is closer to the mirrored truth
(a symmetric flip, a failure). Writes bench/results/surface_pairs.json.

    python bench/bench_surface_pairs.py [--pairs faust faust_r lion_cat]
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import ROOT, isolated, print_table, write_results

DATA = ROOT.parent / "shared" / "data" / "surface"


def load_pair(name: str):
    """(source, target, gt_21, sym_21 or None, target vertices the truth covers)."""
    import core

    if name == "faust":
        s, t = core.read_mesh(DATA / "faust/tr_reg_090.off"), core.read_mesh(DATA / "faust/tr_reg_089.off")
        return s, t, np.arange(t.n_vertices), None, np.arange(t.n_vertices)
    if name == "faust_r":
        s, t = core.read_mesh(DATA / "faust_r/tr_reg_080.off"), core.read_mesh(DATA / "faust_r/tr_reg_084.off")
        va = np.loadtxt(DATA / "faust_r/corres/tr_reg_080.vts", dtype=int) - 1
        vb = np.loadtxt(DATA / "faust_r/corres/tr_reg_084.vts", dtype=int) - 1
        sym = np.loadtxt(DATA / "faust_r/corres/tr_reg_080.sym.vts", dtype=int) - 1
        gt = np.full(t.n_vertices, -1)
        gt[vb] = va
        sym_gt = np.full(t.n_vertices, -1)
        sym_gt[vb] = sym
        return s, t, gt, sym_gt, np.unique(vb)
    if name == "lion_cat":
        cat, lion = core.read_mesh(DATA / "lion_cat/cat-00.off"), core.read_mesh(DATA / "lion_cat/lion-00.off")
        lion2cat = np.loadtxt(DATA / "lion_cat/lion2cat", dtype=int)
        return cat, lion, lion2cat, None, np.arange(lion.n_vertices)
    raise ValueError(name)


def case(name: str, space: str, landmarks: bool) -> dict:
    import core
    from core import metrics
    from core.pointmap import farthest_point_sampling

    s, t, gt, sym, covered = load_pair(name)
    opts = {"space": space}
    if landmarks:
        lm_t = covered[farthest_point_sampling(t.vertices[covered], 5)]
        opts.update(correspondence="landmarks", landmarks=np.column_stack([gt[lm_t], lm_t]))
    r = core.match(s, t, core.MatchOptions(**opts))
    sample = covered[:: max(1, len(covered) // 1500)]
    err = metrics.geodesic_error(r.surface_map[sample], gt[sample], s)
    out = {"pair": name, "space": space, "landmarks": 5 if landmarks else 0,
           "mean_geodesic": float(err.mean()), "auc": metrics.auc(err),
           "seconds": r.diagnostics["total_seconds"]}
    if sym is not None:
        err_sym = metrics.geodesic_error(r.surface_map[sample], sym[sample], s)
        out["mirror_error"] = float(err_sym.mean())
        out["symmetric_flip"] = bool(err_sym.mean() < err.mean())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", nargs="+", default=["faust", "faust_r", "lion_cat"])
    args = parser.parse_args()
    rows = []
    for pair in args.pairs:
        for landmarks in (False, True):
            for space in ("surface", "volume"):
                rows.append(isolated(case, pair, space, landmarks))
                print(rows[-1], flush=True)
    print_table(rows, ["pair", "space", "landmarks", "mean_geodesic", "auc", "mirror_error", "symmetric_flip",
                       "seconds", "error"])
    print(f"wrote {write_results('surface_pairs', rows)}")


if __name__ == "__main__":
    main()
