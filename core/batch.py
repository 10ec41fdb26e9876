"""Many pairs at once, on Dask distributed: ``python -m core.batch PAIRS.csv --out DIR``.

``PAIRS.csv`` has the columns ``name,source,target`` and, optionally, ``correspondence`` (``auto``,
``identity`` or ``landmarks``) and ``landmarks`` (a text file of two integer columns: source and target
vertex ids). Relative paths are relative to the CSV file. For each pair the run writes
``DIR/<name>/result.npz`` (``surface_map``, ``source_surface_map``, ``volume_map``, ``C``,
``transferred_vertices``, ``transferred_tets``) and ``DIR/<name>/report.json``, and for the whole run
``DIR/summary.json`` (``engine``, ``workers``, ``pairs``: ``name``, ``status`` "ok" / "failed" /
"skipped", ``error``, ``seconds``).

- A failing pair is reported with its message and the others go on.
- A pair whose worker dies is run again on another worker (``retries``).
- A rerun skips the pairs whose ``report.json`` says "ok".
- ``--workers N`` starts a local cluster of N single-threaded worker processes (default 2);
  ``--scheduler ADDRESS`` uses a running Dask cluster instead (its workers must be able to import
  :mod:`core` and read the files).

Without Dask installed (e.g. inside Blender, which does not bundle it), :func:`run_batch` runs the pairs in
local processes and ``summary.json`` says ``"engine": "processes"``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import VolFMapsError
from .jsonable import jsonable

__all__ = ["Pair", "read_pairs", "run_pair", "run_batch", "main"]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Pair:
    """One row of PAIRS.csv, with absolute paths."""

    name: str
    source: str
    target: str
    correspondence: str = "auto"
    landmarks: str | None = None


def read_pairs(path: str | Path) -> list[Pair]:
    """The pairs of a PAIRS.csv file.

    Raises
    ------
    VolFMapsError
        The file is missing or has no ``name,source,target`` header, a name is not a plain file name or
        repeats, or a correspondence is not one of auto / identity / landmarks.
    """
    path = Path(path)
    if not path.is_file():
        raise VolFMapsError(f"the pairs file {path} does not exist")
    with path.open(newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise VolFMapsError(f"{path} has no pairs (expected a header name,source,target and one row per pair)")
    missing = {"name", "source", "target"} - set(rows[0])
    if missing:
        raise VolFMapsError(f"{path} lacks the column(s) {sorted(missing)}; the header must start name,source,target")
    pairs, seen = [], set()
    for line, row in enumerate(rows, start=2):
        name = (row.get("name") or "").strip()
        if not _NAME.match(name):
            raise VolFMapsError(f"{path}:{line}: the name {name!r} must be a plain file name (letters, digits, _ . -)")
        if name in seen:
            raise VolFMapsError(f"{path}:{line}: the name {name!r} is used twice")
        seen.add(name)
        corr = (row.get("correspondence") or "").strip() or "auto"
        if corr not in ("auto", "identity", "landmarks"):
            raise VolFMapsError(f"{path}:{line}: correspondence must be auto, identity or landmarks, got {corr!r}")
        lm = (row.get("landmarks") or "").strip() or None

        def absolute(p: str) -> str:
            p = p.strip()
            return str(Path(p) if Path(p).is_absolute() else (path.parent / p).resolve())

        pairs.append(Pair(name, absolute(row.get("source") or ""), absolute(row.get("target") or ""), corr,
                          None if lm is None else absolute(lm)))
    return pairs


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".part")
    write(tmp)
    os.replace(tmp, path)


def _options(pair: Pair, base: dict | None):
    from .pipeline import MatchOptions

    options = MatchOptions(**(base or {}))
    if pair.correspondence == "landmarks":
        if pair.landmarks is None:
            raise VolFMapsError(f"pair {pair.name}: correspondence=landmarks needs a landmarks file")
        if not Path(pair.landmarks).is_file():
            raise VolFMapsError(f"pair {pair.name}: the landmarks file {pair.landmarks} does not exist")
        try:
            lm = np.loadtxt(pair.landmarks, dtype=np.int64, ndmin=2)
        except ValueError as exc:
            raise VolFMapsError(f"pair {pair.name}: {pair.landmarks} must hold two integer columns ({exc})") from None
        return replace(options, correspondence="landmarks", landmarks=lm)
    return replace(options, correspondence=pair.correspondence)


def run_pair(pair: Pair, out: str, options: dict | None = None, cache_dir: str | None = None) -> dict:
    """Match one pair and write its ``result.npz`` and ``report.json`` under ``out/<name>/``.

    Never raises for a bad pair: the returned entry says ``"failed"`` and why.

    Returns
    -------
    dict
        ``name``, ``status`` ("ok" or "failed"), ``error`` (None or the message), ``seconds``.
    """
    from . import DiskCache, match, read_mesh

    start = time.perf_counter()
    folder = Path(out) / pair.name
    entry = {"name": pair.name, "status": "ok", "error": None}
    try:
        for role, path in (("source", pair.source), ("target", pair.target)):
            if not Path(path).is_file():
                raise VolFMapsError(f"the {role} file {path} does not exist")
        source, target = read_mesh(pair.source), read_mesh(pair.target)
        result = match(source, target, _options(pair, options),
                       cache=DiskCache(cache_dir) if cache_dir else None)
        folder.mkdir(parents=True, exist_ok=True)
        volume = result.transferred_volume
        arrays = {
            "surface_map": result.surface_map, "source_surface_map": result.source_surface_map,
            "volume_map": np.zeros(0, np.int64) if result.volume_map is None else result.volume_map,
            "C": result.C,
            "transferred_vertices": np.zeros((0, 3)) if volume is None else volume.vertices,
            "transferred_tets": np.zeros((0, 4), np.int64) if volume is None else volume.tets,
        }
        def write_arrays(path: Path) -> None:
            with path.open("wb") as handle:
                np.savez_compressed(handle, **arrays)

        _write_atomic(folder / "result.npz", write_arrays)
    except Exception as exc:  # a bad pair is reported; the batch goes on
        message = str(exc) if isinstance(exc, VolFMapsError) else f"{type(exc).__name__}: {exc}"
        entry.update(status="failed", error=message)
        result = None
    entry["seconds"] = round(time.perf_counter() - start, 3)
    folder.mkdir(parents=True, exist_ok=True)
    report = {**entry, "source": pair.source, "target": pair.target, "correspondence": pair.correspondence}
    if result is not None:
        keep = ("timings", "sizes", "flipped_tets", "surface_orientation_reversed", "fmap_orthogonality",
                "fmap_laplacian_commutativity", "map_cycle_distance", "target_size_factor", "proxy", "options",
                "total_seconds")
        report["diagnostics"] = jsonable({k: result.diagnostics[k] for k in keep if k in result.diagnostics})
    _write_atomic(folder / "report.json", lambda p: p.write_text(json.dumps(jsonable(report), indent=2)))
    return entry


def _done(pair: Pair, out: Path) -> bool:
    report = out / pair.name / "report.json"
    try:
        return json.loads(report.read_text()).get("status") == "ok" and (out / pair.name / "result.npz").is_file()
    except (OSError, ValueError):
        return False


def _bar(done: int, total: int, name: str) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} pairs  {name[:40]:<40}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _dask_client(workers: int, scheduler: str | None):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def run_batch(pairs: list[Pair], out: str | Path, workers: int = 2, scheduler: str | None = None,
              options: dict | None = None, cache_dir: str | None = None, retries: int = 1,
              progress: bool = True, engine: str = "auto") -> dict:
    """Run ``pairs``, skipping those already done in ``out``; write and return ``summary.json``'s content.

    Parameters
    ----------
    pairs : list of Pair
    out : path
    workers : int
        Local worker processes (ignored with ``scheduler``).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    options : dict, optional
        :class:`core.MatchOptions` fields for every pair (the correspondence comes from the CSV).
    cache_dir : str, optional
        A :class:`core.DiskCache` folder shared by the workers.
    retries : int
        Extra attempts for a pair whose worker was lost.
    progress : bool
        A progress bar on stderr.
    engine : {"auto", "dask", "processes", "serial"}
        ``"auto"``: Dask when it is installed, else local processes. ``"serial"`` runs the pairs one after the
        other in this process (what Blender's ``volfmaps batch`` does without Dask).

    Returns
    -------
    dict
        ``engine``, ``workers``, ``pairs`` (``name``, ``status``, ``error``, ``seconds``), ``seconds``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if workers < 1:
        raise VolFMapsError(f"--workers must be at least 1, got {workers}")
    start = time.perf_counter()
    entries = {p.name: {"name": p.name, "status": "skipped", "error": None, "seconds": 0.0}
               for p in pairs if _done(p, out)}
    todo = [p for p in pairs if p.name not in entries]
    if engine not in ("auto", "dask", "processes", "serial"):
        raise VolFMapsError(f"engine must be auto, dask, processes or serial, got {engine!r}")
    if engine in ("auto", "dask"):
        try:
            import dask.distributed  # noqa: F401
            engine = "dask"
        except ImportError:
            if engine == "dask" or scheduler:
                raise VolFMapsError("Dask is not installed: pip install 'dask[distributed]'") from None
            engine = "processes"
    count = 0
    if progress:
        _bar(len(entries), len(pairs), "")
    if engine == "dask":
        from dask.distributed import as_completed

        client, cluster = _dask_client(workers, scheduler)
        try:
            n_workers = len(client.scheduler_info()["workers"]) or workers
            futures = {client.submit(run_pair, p, str(out), options, cache_dir, key=f"volfmaps-{p.name}",
                                     retries=retries, pure=False): p for p in todo}
            for future in as_completed(futures):
                pair = futures[future]
                try:
                    entries[pair.name] = future.result()
                except Exception as exc:  # the worker was lost more often than retried
                    entries[pair.name] = {"name": pair.name, "status": "failed", "seconds": None,
                                          "error": f"the worker running it was lost ({type(exc).__name__}: {exc})"}
                count += 1
                if progress:
                    _bar(len(pairs) - len(todo) + count, len(pairs), pair.name)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    elif engine == "serial":
        n_workers = 1
        for pair in todo:
            entries[pair.name] = run_pair(pair, str(out), options, cache_dir)
            count += 1
            if progress:
                _bar(len(pairs) - len(todo) + count, len(pairs), pair.name)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        n_workers = workers
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(run_pair, p, str(out), options, cache_dir): p for p in todo}
            for future in as_completed(futures):
                pair = futures[future]
                try:
                    entries[pair.name] = future.result()
                except Exception as exc:  # a worker process died
                    entries[pair.name] = {"name": pair.name, "status": "failed", "seconds": None,
                                          "error": f"the worker running it died ({type(exc).__name__}: {exc})"}
                count += 1
                if progress:
                    _bar(len(pairs) - len(todo) + count, len(pairs), pair.name)
    summary = {"engine": engine, "workers": n_workers, "seconds": round(time.perf_counter() - start, 3),
               "pairs": [entries[p.name] for p in pairs]}
    _write_atomic(out / "summary.json", lambda p: p.write_text(json.dumps(jsonable(summary), indent=2)))
    return summary


def main(argv: list[str] | None = None) -> int:
    """The command line; exit status 0 when every pair is ok or skipped, 1 when one failed, 2 on bad input."""
    parser = argparse.ArgumentParser(prog="python -m core.batch", description=__doc__.splitlines()[0])
    parser.add_argument("pairs", help="CSV with columns name,source,target[,correspondence,landmarks]")
    parser.add_argument("--out", required=True, help="output folder")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    group.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://host:8786")
    parser.add_argument("--cache-dir", help="share tet meshes and bases between runs in this folder")
    parser.add_argument("--no-volume", action="store_true", help="do not place the source volume in the target")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        pairs = read_pairs(args.pairs)
        summary = run_batch(pairs, args.out, args.workers, args.scheduler,
                            {"transfer_volume": False} if args.no_volume else None, args.cache_dir,
                            progress=not args.no_progress)
    except VolFMapsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    counts = {s: sum(p["status"] == s for p in summary["pairs"]) for s in ("ok", "failed", "skipped")}
    print(f"{counts['ok']} ok, {counts['failed']} failed, {counts['skipped']} skipped on {summary['engine']} "
          f"({summary['workers']} workers) in {summary['seconds']:.1f} s: {Path(args.out) / 'summary.json'}")
    for p in summary["pairs"]:
        if p["status"] == "failed":
            print(f"  {p['name']}: {p['error']}", file=sys.stderr)
    return 1 if counts["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
