"""Run fTetWild in its own process: ``python _ftetwild_worker.py IN.npz OUT.npz``.

fTetWild is native code that can crash (a segmentation fault takes the whole process, and in Blender the
artist's scene, with it) and cannot be interrupted. :func:`core.tetrahedralize.tetrahedralize` therefore
runs it here, in a child process of the same Python: a crash becomes an error message, and a cancel ends
the child at once. This file is run by path, so it imports nothing from the package.
"""

from __future__ import annotations

import json
import os
import sys
import types


def main(argv: list[str]) -> int:
    from _parent_watch import watch_parent  # this file's folder is first on sys.path

    watch_parent()  # before anything heavy is imported: it forks
    import numpy as np

    source, destination = argv[1], argv[2]
    data = np.load(source)
    options = json.loads(str(data["options"]))
    if "pyvista" not in sys.modules:  # pytetwild >= 0.3 imports pyvista only to register an accessor
        try:
            import pyvista  # noqa: F401
        except ImportError:
            sys.modules["pyvista"] = types.ModuleType("pyvista")
    import pytetwild

    os.chdir(os.path.dirname(os.path.abspath(destination)))  # fTetWild writes a scratch file here
    V, T = pytetwild.tetrahedralize(np.ascontiguousarray(data["vertices"], dtype=np.float64),
                                    np.ascontiguousarray(data["faces"], dtype=np.int32), quiet=True, **options)
    V = np.zeros((0, 3)) if V is None else np.asarray(V, dtype=np.float64)
    T = np.zeros((0, 4), dtype=np.int64) if T is None else np.asarray(T, dtype=np.int64)
    partial = destination + ".partial.npz"
    np.savez(partial, vertices=V, tets=T)
    os.replace(partial, destination)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
