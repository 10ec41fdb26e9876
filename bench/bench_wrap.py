"""Retopology benchmark: ``core.wrap`` from each start (the matched vertices, the placed volume, ``"auto"``).

For each shared surface pair with ground truth (``core.experiments.surface_pairs``: FAUST 089 -> 090 with its 5
truth landmarks and automatic, FAUST_r, TOSCA dog and horse, cat -> lion; or a messy surface against its copy scaled
by (1.15, 1, 0.9)), in its own process: the default match, then the wrap from each start. Reports the faces
``core.wrap_defects`` flags, the mean distance of the wrapped source vertices from their true places
(``/ sqrt(area)``; metres on FAUST), on FAUST and the messy copies the faces flipped against the true target's
faces (same connectivity), the start ``"auto"`` kept and each wrap's time; ``unmended``: ``"auto"`` without
:func:`core.mend_defects` (``mend_steps=0``). Prints a table and writes
bench/results/wrap.json (wrap_messy.json for the messy copies alone).

    python bench/bench_wrap.py [--pairs "FAUST 5" FAUST FAUST_r dog horse cat cow airplane ant suzanne]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import ROOT, isolated, print_table, truth_landmarks, write_results

DATA = ROOT.parent / "shared" / "data"
#: --pairs choice: (folder of core.experiments.surface_pairs, the pair's name prefix, with 5 landmarks)
PAIRS = {"FAUST 5": ("faust", "FAUST ", True), "FAUST": ("faust", "FAUST ", False),
         "FAUST_r": ("faust_r", "FAUST_r", False), "dog": ("tosca_iso", "TOSCA dog", False),
         "horse": ("tosca_iso", "TOSCA horse", False), "cat": ("lion_cat", "cat", False)}
#: --pairs choice: a messy surface (``../shared/data/messy``) against its copy scaled by (1.15, 1, 0.9)
MESSY = {"cow": "libigl_cow.off", "airplane": "pyvista_airplane.ply", "ant": "pyvista_ant.ply",
         "suzanne": "trimesh_suzanne.ply"}


def _normals(vertices, faces):
    return np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])


def _pair(prefix: str) -> tuple[dict, bool]:
    """The pair (``source``, ``target``, ``gt``, ``covered``, ``name``) and whether to match with 5 landmarks."""
    import core
    from core.experiments import surface_pairs

    if prefix in MESSY:
        s = core.read_mesh(DATA / "messy" / MESSY[prefix])
        t = core.TriMesh(s.vertices * [1.15, 1.0, 0.9], s.faces)
        identity = np.arange(t.n_vertices)
        return {"name": f"{MESSY[prefix]}, scaled copy", "source": s, "target": t, "gt": identity,
                "covered": identity}, False
    folder, name, landmarks = PAIRS[prefix]
    return next(p for p in surface_pairs(DATA, quick=False, only=(folder,)) if p["name"].startswith(name)), landmarks


def case(prefix: str) -> dict:
    import core

    pair, landmarks = _pair(prefix)
    options = core.MatchOptions(**({"correspondence": "landmarks", "landmarks": truth_landmarks(pair)}
                                   if landmarks else {}))
    r = core.match(pair["source"], pair["target"], options)
    s, t = r.source_surface, r.target_surface  # a messy surface as the match cleaned it
    same = s.n_vertices == t.n_vertices and np.array_equal(s.faces, t.faces)
    gt, covered = (np.arange(t.n_vertices), np.arange(t.n_vertices)) if prefix in MESSY else (pair["gt"],
                                                                                              pair["covered"])
    if prefix in MESSY and not same:
        raise RuntimeError(f"{prefix}: the match changed the connectivity of one copy; no truth to compare")
    faust = prefix.startswith("FAUST") and prefix != "FAUST_r"
    unit = 1.0 if faust else float(np.sqrt(t.area))
    out: dict = {"pair": pair["name"] + (", 5 landmarks" if landmarks else ""), "faces": s.n_faces,
                 "match_s": r.diagnostics["total_seconds"]}
    for label, start, mend_steps in (("map", "map", core.MEND_STEPS), ("volume", "volume", core.MEND_STEPS),
                                     ("auto", "auto", core.MEND_STEPS), ("unmended", "auto", 0)):
        began = time.perf_counter()
        how: dict = {}
        wrapped = core.wrap(r, start=start, mend_steps=mend_steps, stats=how)
        out[f"{label}_s"] = time.perf_counter() - began
        out[f"{label}_flagged"] = int(core.wrap_defects(wrapped, t, s).sum())
        out[f"{label}_error"] = float(np.linalg.norm(wrapped.vertices[gt[covered]] - t.vertices[covered],
                                                     axis=1).mean() / unit)
        if faust or prefix in MESSY:
            facing = np.einsum("ij,ij->i", _normals(wrapped.vertices, s.faces), _normals(t.vertices, t.faces))
            out[f"{label}_truth_flips"] = int((facing < 0).sum())
        if label == "auto":
            out["auto_kept"] = how["start"]
            out["defects_at_choice"] = how.get("defects_at_choice")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=[*PAIRS, *MESSY],
                        help='pairs to run ("FAUST 5": with its 5 truth landmarks; cow airplane ant suzanne: a '
                             "messy surface against its scaled copy)")
    args = parser.parse_args()
    rows = []
    for prefix in args.pairs:
        rows.append(isolated(case, prefix))
        print(rows[-1], flush=True)
    print_table(rows, ["pair", "faces", "map_flagged", "volume_flagged", "auto_flagged", "unmended_flagged",
                       "auto_kept", "map_error", "volume_error", "auto_error", "unmended_error", "map_truth_flips",
                       "volume_truth_flips", "auto_truth_flips", "unmended_truth_flips", "map_s", "volume_s", "auto_s",
                       "unmended_s", "error"])
    name = "wrap_messy" if all(p in MESSY for p in args.pairs) else "wrap"
    print(f"wrote {write_results(name, rows)}")


if __name__ == "__main__":
    main()
