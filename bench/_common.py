"""Helpers for the benchmark scripts: run a case in a fresh process, time it, read its peak RSS."""

from __future__ import annotations

import json
import multiprocessing as mp
import platform
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from core.experiments import truth_landmarks, truth_sample  # noqa: E402,F401  (the benches import them from here)


def _child(fn, args, queue):
    try:
        out = fn(*args)
        out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        queue.put(out)
    except Exception as exc:  # report, do not crash the whole benchmark
        queue.put({"error": f"{type(exc).__name__}: {exc}"})


def isolated(fn, *args, timeout: float = 1800.0) -> dict:
    """Run ``fn(*args) -> dict`` in a new process; add its peak RSS (MB); time out cleanly."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(fn, args, queue))
    start = time.perf_counter()
    proc.start()
    proc.join(timeout)
    if proc.is_alive():
        proc.kill()
        proc.join()
        return {"error": f"timeout after {timeout:.0f} s"}
    out = queue.get() if not queue.empty() else {"error": f"exit code {proc.exitcode}"}
    out["wall_s"] = round(time.perf_counter() - start, 2)
    return out


def write_results(name: str, rows: list[dict] | dict, meta: dict | None = None) -> Path:
    """Write result rows (or a dict of tables) and machine information to bench/results/NAME.json."""
    import importlib.util

    import numpy

    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    info = {
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": __import__("scipy").__version__ if importlib.util.find_spec("scipy") else None,
        "machine": platform.machine(),
        "cpus": mp.cpu_count(),
        **(meta or {}),
    }
    path.write_text(json.dumps({"meta": info, "rows": rows}, indent=2))
    return path


def print_table(rows: list[dict], columns: list[str]) -> None:
    """Print rows as a Markdown table."""
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c, "")
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        print("| " + " | ".join(cells) + " |")
