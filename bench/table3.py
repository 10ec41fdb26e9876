"""Supplementary Table 3 analogue: the automatic pipeline on same-connectivity volumetric pairs.

For each pair (ground truth = identity, NOT used by the pipeline) and each variant (FMaps: the
descriptor map without refinement; ZoomOut; fast ZoomOut; Orthoprods + ZoomOut), reports the mean
volumetric geodesic error (Dijkstra through the tets, normalised by cbrt(volume)), coverage,
continuity, Dirichlet energy (relative to the identity) and the percentage of flipped tets of the
transferred volume (Alg. 1). Prints a Markdown table and writes bench/results/table3.json.

    python bench/table3.py [--pairs cactus notch prism armadillo] [--landmarks 0]
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import ROOT, isolated, print_table, write_results

DATA = ROOT.parent / "shared" / "data" / "volumetric"
PAIRS = {
    "cactus": ("cactus/cactusA.mesh", "cactus/cactusB.mesh"),
    "prism_ball": ("expansion_cones/prism_ball.domain.mesh", "expansion_cones/prism_ball.codomain.mesh"),
    "notch_tet": ("expansion_cones/notch_tet.domain.mesh", "expansion_cones/notch_tet.codomain.mesh"),
    "armadillo03": ("su2019/armadillo03-rest.mesh", "su2019/armadillo03-result.mesh"),
}
VARIANTS = {
    "FMaps": dict(zoomout="none"),
    "ZoomOut": dict(zoomout="full"),
    "ZoomOut Fast": dict(zoomout="fast"),
    "Orthoprods": dict(zoomout="full", basis="orthoprods"),
}


def case(pair: str, variant: str, n_landmarks: int) -> dict:
    import core
    from core import metrics
    from core.pointmap import farthest_point_sampling

    a, b = (core.read_mesh(DATA / p) for p in PAIRS[pair])
    a, b = a.scaled_to_unit_volume()[0], b.scaled_to_unit_volume()[0]
    opts = dict(VARIANTS[variant])
    if n_landmarks:
        lm = farthest_point_sampling(a.boundary.surface.vertices, n_landmarks)
        opts.update(correspondence="landmarks", landmarks=np.column_stack([lm, lm]))
    r = core.match(a, b, core.MatchOptions.paper(**opts))
    gt = np.arange(b.n_vertices)
    sample = np.arange(0, b.n_vertices, max(1, b.n_vertices // 2000))
    return {
        "pair": pair, "variant": variant, "vertices": a.n_vertices,
        "geodesic_error": float(metrics.geodesic_error(r.volume_map, gt, a, sample=sample).mean()),
        "coverage_%": 100 * metrics.coverage(r.volume_map, a),
        "continuity": metrics.continuity(r.volume_map, a, b),
        "dirichlet": metrics.dirichlet_energy(r.volume_map, a, b),
        "flips_%": metrics.flipped_tets(r.transferred_volume, a),
        "seconds": r.diagnostics["total_seconds"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--landmarks", type=int, default=0, help="farthest-point landmark pairs (0: automatic)")
    args = parser.parse_args()
    rows = []
    for pair in args.pairs:
        for variant in args.variants:
            rows.append(isolated(case, pair, variant, args.landmarks))
            print(rows[-1], flush=True)
    print_table(rows, ["pair", "variant", "vertices", "geodesic_error", "coverage_%", "continuity",
                       "dirichlet", "flips_%", "seconds", "error"])
    print(f"wrote {write_results('table3' + ('_landmarks' if args.landmarks else ''), rows)}")


if __name__ == "__main__":
    main()
