"""``python -m core.batch`` on FAUST-family pairs with 1 and 2 local Dask workers, in one run.

The pairs are every ordered pair of the shared FAUST and FAUST_r bodies (089 <-> 090, 080 <-> 084: four
pairs), default options, automatic correspondence, the volume transfer on. Each batch runs as its own
``python -m core.batch`` process into a fresh folder; the table gives its wall time, the sum of the pairs'
own seconds, and the speed-up of 2 workers over 1.

    python bench/bench_batch.py [--workers 1 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, print_table, write_results

DATA = ROOT.parent / "shared" / "data" / "surface"
PAIRS = [("faust_089_090", "faust/tr_reg_089.off", "faust/tr_reg_090.off"),
         ("faust_090_089", "faust/tr_reg_090.off", "faust/tr_reg_089.off"),
         ("faust_r_080_084", "faust_r/tr_reg_080.off", "faust_r/tr_reg_084.off"),
         ("faust_r_084_080", "faust_r/tr_reg_084.off", "faust_r/tr_reg_080.off")]


def run(workers: int, folder: Path) -> dict:
    csv = folder / "pairs.csv"
    csv.write_text("name,source,target\n" + "".join(f"{n},{DATA / s},{DATA / t}\n" for n, s, t in PAIRS))
    out = folder / f"out_{workers}"
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "core.batch", str(csv), "--out", str(out), "--workers",
                           str(workers), "--no-progress"], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    pairs = summary.get("pairs", [])
    return {"workers": workers, "engine": summary.get("engine"), "pairs": len(pairs),
            "ok": sum(p["status"] == "ok" for p in pairs), "wall_s": round(wall, 1),
            "pair_seconds_sum": round(sum(p.get("seconds") or 0.0 for p in pairs), 1),
            "exit_code": done.returncode, "stderr_tail": done.stderr.strip().splitlines()[-1:] or ""}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    missing = [p for _, s, t in PAIRS for p in (s, t) if not (DATA / p).exists()]
    if missing:
        sys.exit(f"the shared FAUST data is missing ({', '.join(missing)}): see ../shared/data/README")
    rows = []
    with tempfile.TemporaryDirectory(prefix="volfmaps_bench_batch_") as tmp:
        for workers in args.workers:
            rows.append(run(workers, Path(tmp)))
            print(rows[-1], flush=True)
    one = next((r for r in rows if r["workers"] == 1), None)
    for r in rows:
        r["speedup_over_1"] = round(one["wall_s"] / r["wall_s"], 2) if one and r["wall_s"] else None
    print_table(rows, ["workers", "engine", "pairs", "ok", "wall_s", "pair_seconds_sum", "speedup_over_1"])
    print("wrote", write_results("batch", rows, {"pairs": [n for n, _, _ in PAIRS]}))


if __name__ == "__main__":
    main()
