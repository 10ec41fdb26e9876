"""Side by side with the best-known Python peer: pyFM 1.3.1's standard automatic pipeline against ours.

FAUST 089 -> 090, no landmarks, each method in its own process. pyFM: WKS descriptors (100 from 200
eigenpairs, every 5th in the energy), a 20 x 20 map fitted with its default energy weights, ZoomOut to 120
in steps of 5 (its README's pipeline). Ours: the default ``core.match``, which also tetrahedralises both
shapes and places the source's volume in the target. Error: mean Euclidean distance (metres) between the
matched and the true source vertex. pyFM is a bench-only dependency: ``pip install pyfmaps==1.3.1``.

    python bench/bench_pyfm.py
"""

from __future__ import annotations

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


def ours_case() -> dict:
    import numpy as np

    import core

    source, target = (core.read_mesh(FAUST / n) for n in ("tr_reg_089.off", "tr_reg_090.off"))
    start = time.perf_counter()
    r = core.match(source, target)
    seconds = time.perf_counter() - start
    error = float(np.linalg.norm(source.vertices[r.surface_map] - source.vertices, axis=1).mean())
    return {"method": "VolFMaps core.match() defaults (+ placed volume)", "seconds": seconds,
            "mean_error_m": error, "coverage": float(len(np.unique(r.surface_map)) / source.n_vertices),
            "inverted_tets": r.diagnostics.get("flipped_tets"), "timings": r.diagnostics["timings"]}


def main() -> None:
    rows = [isolated(pyfm_case), isolated(ours_case)]
    print_table(rows, ["method", "mean_error_m", "coverage", "seconds", "inverted_tets", "peak_rss_mb", "error"])
    if all("mean_error_m" in r for r in rows):
        print(f"error ratio ours / pyFM: {rows[1]['mean_error_m'] / rows[0]['mean_error_m']:.2f}; "
              f"time ratio: {rows[1]['seconds'] / rows[0]['seconds']:.2f}")
    timings = rows[1].get("timings", {})
    if timings:  # all_candidates encloses the kept candidate's eigenbasis, initial_map, zoomout and pointmaps
        stages = [{"stage": k, "seconds": v} for k, v in timings.items() if isinstance(v, int | float)
                  and not isinstance(v, bool)]
        print("\nwhere our time goes (diagnostics['timings']; tetrahedralize runs alongside in child processes):")
        print_table(stages, ["stage", "seconds"])
    print(f"wrote {write_results('pyfm', rows)}")


if __name__ == "__main__":
    main()
