"""Run one core function in this process: ``python _child_worker.py CORE_DIR MODULE FUNCTION IN.npz OUT.npz``.

Started by :func:`core.child_process.call_in_child`. The core package is imported from ``CORE_DIR`` under a
private name, so this works wherever the core lives (a checkout, or an installed Blender extension whose
package name exists only inside Blender). A :class:`VolFMapsError` (its class name and message) is written to
``OUT.npz.error`` for the parent to raise again; any other failure ends the process with a non-zero code.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import sys

_ALIAS = "volfmaps_child_core"


def _import_core(core_dir: str):
    spec = importlib.util.spec_from_file_location(_ALIAS, os.path.join(core_dir, "__init__.py"),
                                                  submodule_search_locations=[core_dir])
    package = importlib.util.module_from_spec(spec)
    sys.modules[_ALIAS] = package
    spec.loader.exec_module(package)
    return package


def main(argv: list[str]) -> int:
    from _parent_watch import watch_parent  # this file's folder is first on sys.path

    watch_parent()  # before anything heavy is imported: it forks
    import numpy as np

    core_dir, module, function, source, destination = argv[1:6]
    core = _import_core(core_dir)
    with np.load(source) as data:
        arrays = {k: data[k] for k in data.files if k != "_options"}
        options = json.loads(str(data["_options"]))
    fn = getattr(importlib.import_module(f"{_ALIAS}.{module}"), function)
    try:
        result, info = fn(**arrays, **options)
    except core.VolFMapsError as exc:
        with open(destination + ".error", "w", encoding="utf-8") as f:
            json.dump({"type": type(exc).__name__, "message": str(exc)}, f)
        return 0
    partial = destination + ".partial.npz"
    np.savez(partial, **result, _info=json.dumps(info))
    os.replace(partial, destination)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
