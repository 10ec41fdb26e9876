"""Side by side with the best-known Python peer: pyFM 1.3.1's standard automatic pipeline against ours.

FAUST 089 -> 090, no landmarks, each method in its own process. pyFM: WKS descriptors (100 from 200
eigenpairs, every 5th in the energy), a 20 x 20 map fitted with its default energy weights, ZoomOut to 120
in steps of 5 (its README's pipeline). Ours: the default ``core.match``, which also tetrahedralises both
shapes and places the source's volume in the target. Error: mean Euclidean distance (metres) between the
matched and the true source vertex. pyFM is a bench-only dependency: ``pip install pyfmaps==1.3.1``.

``--settings`` adds rows for two settings that are not the default, to show what the time buys:
``preset="draft"`` (coarser tets for the placed volume, the same surface map) and a one-start preview (one
10 x 10 initial map, 120 eigenpairs, no one-to-one rounds, draft tets), which fails hard non-isometric pairs
(``docs/matching.md``, session 26).

    python bench/bench_pyfm.py [--settings]
"""

from __future__ import annotations

import argparse
import time

from _common import ROOT, isolated, print_table, write_results

FAUST = ROOT.parent / "shared" / "data" / "surface" / "faust"


def pyfm_case() -> dict:
    import numpy as np
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    start = time.perf_counter()
    mesh1 = TriMesh(str(FAUST / "tr_reg_089.off"), area_normalize=True, center=False)
    mesh2 = TriMesh(str(FAUST / "tr_reg_090.off"), area_normalize=True, center=False)
    model = FunctionalMapping(mesh1, mesh2)
    model.preprocess(n_descr=100, descr_type="WKS", subsample_step=5, k_process=200, verbose=False)
    model.fit(K=(20, 20), verbose=False)
    model.zoomout_refine(nit=20, step=5, verbose=False)
    p2p = model.get_p2p()
    seconds = time.perf_counter() - start
    import core

    source = core.read_mesh(FAUST / "tr_reg_089.off")
    error = float(np.linalg.norm(source.vertices[p2p] - source.vertices, axis=1).mean())
    return {"method": "pyFM 1.3.1 (WKS, 20x20, ZoomOut 120)", "seconds": seconds, "mean_error_m": error,
            "coverage": float(len(np.unique(p2p)) / source.n_vertices)}


#: Settings that are not the default, by the method name their rows get (``--settings``).
SETTINGS = {
    "VolFMaps preset='draft' (coarser placed volume)": dict(preset="draft"),
    "VolFMaps one-start preview (not the default)": dict(multi_start=False, k_init=10, n_eigen=120,
                                                          bijective_iterations=0, preset="draft"),
}


def ours_case(method: str = "VolFMaps core.match() defaults (+ placed volume)") -> dict:
    import numpy as np

    import core

    source, target = (core.read_mesh(FAUST / n) for n in ("tr_reg_089.off", "tr_reg_090.off"))
    options = core.MatchOptions(**SETTINGS.get(method, {}))
    start = time.perf_counter()
    r = core.match(source, target, options)
    seconds = time.perf_counter() - start
    error = float(np.linalg.norm(source.vertices[r.surface_map] - source.vertices, axis=1).mean())
    return {"method": method, "seconds": seconds,
            "mean_error_m": error, "coverage": float(len(np.unique(r.surface_map)) / source.n_vertices),
            "inverted_tets": r.diagnostics.get("flipped_tets"), "timings": r.diagnostics["timings"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", action="store_true", help="also time two settings that are not the default")
    args = parser.parse_args()
    rows = [isolated(pyfm_case), isolated(ours_case)]
    if args.settings:
        rows += [isolated(ours_case, method) for method in SETTINGS]
    print_table(rows, ["method", "mean_error_m", "coverage", "seconds", "inverted_tets", "peak_rss_mb", "error"])
    for row in rows[1:]:
        if "mean_error_m" in row and "mean_error_m" in rows[0]:
            print(f"{row['method']}: error ratio ours / pyFM {row['mean_error_m'] / rows[0]['mean_error_m']:.2f}, "
                  f"time ratio {row['seconds'] / rows[0]['seconds']:.2f}")
    timings = rows[1].get("timings", {})
    if timings:  # all_candidates encloses the kept candidate's eigenbasis, initial_map, zoomout and pointmaps
        stages = [{"stage": k, "seconds": v} for k, v in timings.items() if isinstance(v, int | float)
                  and not isinstance(v, bool)]
        print("\nwhere our time goes (diagnostics['timings']; tetrahedralize runs alongside in child processes):")
        print_table(stages, ["stage", "seconds"])
    print(f"wrote {write_results('pyfm', rows)}")


if __name__ == "__main__":
    main()
