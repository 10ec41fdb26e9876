"""``core.match`` at artist resolutions: FAUST 089 -> 090 subdivided 0-4 times (6.9k to 1.76M vertices).

Midpoint subdivision keeps the shape and both meshes' shared numbering, so the truth stays the identity
at every resolution. Each case runs in its own process: the default ``core.match`` with the reference's 5
landmarks (Euclidean farthest points from vertex 0, ground-truth partners) and the volume transfer on.
"after" is the default (working-resolution proxies, :mod:`core.proxy`); "before" matches at full
resolution (``working_vertices=None``), run only where it finishes in reasonable time. Stage times, peak
memory (RSS of the process) and mean error (metres). Peak memory per stage: the RSS of the process and its
children (fTetWild, eigen-solves and assignments run in child processes), sampled every 0.1 s from /proc and charged
to the stage the progress messages name (children running in the background count where they run).

    python bench/bench_scale.py [--times 0 1 2 4] [--before 0 1]
"""

from __future__ import annotations

import argparse

from _common import ROOT, isolated, print_table, write_results

FAUST = ROOT.parent / "shared" / "data" / "surface" / "faust"


#: Progress-message keywords -> the stage they belong to (first match wins).
STAGES = [("decimat", "decimate"), ("lifting", "lift"), ("one-to-one", "one_to_one"), ("eigen", "eigenbasis"),
          ("Lanczos", "eigenbasis"), ("factoris", "eigenbasis"), ("ZoomOut", "zoomout"), ("point map", "pointmaps"),
          ("initial functional map", "initial_map"), ("waiting for the tet", "tetrahedralize"),
          ("untangl", "placement"), ("plac", "placement"), ("volume", "placement")]


def _tree_pages(pid: int) -> int:
    """Resident pages of ``pid`` and its descendants, from /proc (cheap: no scan of every process)."""
    import glob

    try:
        with open(f"/proc/{pid}/statm") as f:
            pages = int(f.read().split()[1])
        children = []
        for path in glob.glob(f"/proc/{pid}/task/*/children"):
            with open(path) as f:
                children += [int(c) for c in f.read().split()]
    except (OSError, ValueError):  # the process ended while being read
        return 0
    return pages + sum(_tree_pages(c) for c in children)


class StageMemory:
    """Peak RSS (MB) of this process and its children per stage, from progress messages."""

    def __init__(self) -> None:
        import threading

        self.stage, self.peaks, self.done = "prepare", {}, threading.Event()
        self.thread = threading.Thread(target=self._sample, daemon=True)
        self.thread.start()

    def progress(self, fraction: float, message: str) -> None:
        self.stage = next((name for key, name in STAGES if key in message), self.stage)

    def _sample(self) -> None:
        import os

        page = os.sysconf("SC_PAGE_SIZE")
        while not self.done.wait(0.1):
            rss = _tree_pages(os.getpid()) * page
            self.peaks[self.stage] = max(self.peaks.get(self.stage, 0.0), rss / 2**20)

    def stop(self) -> dict:
        self.done.set()
        self.thread.join()
        return {k: round(v) for k, v in self.peaks.items()}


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
    memory = StageMemory()
    start = time.perf_counter()
    r = core.match(src, tgt, options, progress=memory.progress)
    seconds = time.perf_counter() - start
    peaks = memory.stop()
    error = float(np.linalg.norm(src.vertices[r.surface_map] - src.vertices, axis=1).mean())
    return {"vertices": src.n_vertices, "mode": "before (full resolution)" if full_resolution else "after (proxies)",
            "seconds": round(seconds, 2), "mean_error_m": error,
            "inverted_tets": r.diagnostics.get("flipped_tets"),
            "timings": r.diagnostics["timings"], "peak_mb_by_stage": peaks,
            "one_to_one": r.diagnostics.get("one_to_one")}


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
    stages = list(dict.fromkeys(k for r in rows for k in r.get("peak_mb_by_stage", {})))
    print("\npeak memory (MB, process and children) per stage")
    print_table([{"vertices": r.get("vertices"), "mode": r.get("mode"), **r.get("peak_mb_by_stage", {})}
                 for r in rows], ["vertices", "mode", *stages])
    base = next((r for r in rows if r.get("subdivisions") == 0 and r.get("mode", "").startswith("after")), None)
    for r in rows:
        if base and r is not base and "seconds" in r and r["mode"].startswith("after"):
            print(f"{r['vertices']} vertices: time x{r['seconds'] / base['seconds']:.2f}, error "
                  f"{r['mean_error_m']:.4f} m (bar {1.1 * base['mean_error_m'] + 0.002:.4f})")
    print(f"wrote {write_results('scale', rows)}")


if __name__ == "__main__":
    main()
