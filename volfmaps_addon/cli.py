"""Headless command line: ``blender -b --command volfmaps SUBCOMMAND ...``.

Subcommands:

- ``tetrahedralize MESH --output OUT.blend [--report R.json] [--preset P]``
- ``match SOURCE TARGET --output OUT.blend [--report R.json] [options]``: also writes the
  placed volume (unless ``--no-volume``) and the correspondence colours
- ``transfer SOURCE TARGET --output OUT.blend [--attributes a,b]``: match, then transfer attributes
- ``batch PAIRS.csv --out DIR [--blend] [--workers N | --scheduler ADDRESS]``: many pairs
  (:mod:`core.batch`: ``result.npz`` and ``report.json`` per pair, ``summary.json``); ``--blend`` also
  writes ``DIR/<name>/scene.blend`` with both meshes, the map as an attribute and the placed volume

MESH, SOURCE and TARGET are mesh files (.obj, .ply, .stl, .off, .mesh, ...) or ``file.blend:Object``.
The same entry point runs from a Python interpreter that imports bpy:
``python tools/volfmaps_cli.py match SOURCE TARGET --output OUT.blend``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import bpy

from ..core import VolFMapsError, read_mesh
from ..core.mesh import TetMesh
from ..core.pipeline import AUTOMATIC_ORIENTATION_WEIGHT
from .bridge import new_mesh_object, set_attribute
from .properties import MULTI_START_TEXT


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="blender -b --command volfmaps",
        description="Volumetric functional maps: tetrahedralise, match and transfer between meshes.",
        epilog="examples:\n"
               "  blender -b --command volfmaps match a.obj b.obj -o out.blend -r report.json\n"
               "  blender -b --command volfmaps transfer scene.blend:Body scene.blend:Armor -o out.blend\n"
               "  blender -b --command volfmaps tetrahedralize bunny.ply -o bunny.blend --preset fine\n"
               "exit status: 0 on success, 1 on a reported error, 2 on bad arguments",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(sp, pair: bool):
        if pair:
            sp.add_argument("source", help="source mesh file or file.blend:Object")
            sp.add_argument("target", help="target mesh file or file.blend:Object")
        else:
            sp.add_argument("mesh", help="mesh file or file.blend:Object")
        sp.add_argument("--output", "-o", required=True, help="write the resulting scene to this .blend")
        sp.add_argument("--report", "-r", help="write a JSON report to this file")
        sp.add_argument("--preset", choices=["draft", "balanced", "fine"], default="balanced",
                        help="tetrahedralisation resolution (default: balanced)")
        sp.add_argument("--edge-length", type=float, default=0.0,
                        help="tet edge length as a fraction of the bounding-box diagonal, overriding "
                             "--preset (default: 0, the preset's)")
        sp.add_argument("--keep-scene", action="store_true",
                        help="add to the current scene instead of starting from an empty one")
        sp.add_argument("--cache-dir", default="",
                        help="keep tet meshes and eigenbases in this folder, so reruns repeat exactly")

    b = sub.add_parser("batch", help="many pairs from a CSV (name,source,target[,correspondence,landmarks])")
    b.add_argument("pairs", help="the CSV file")
    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--blend", action="store_true", help="also write DIR/<name>/scene.blend per pair")
    b.add_argument("--workers", type=int, default=1, help=argparse.SUPPRESS)
    b.add_argument("--scheduler", help="address of a running Dask scheduler (default: the pairs one after the "
                                       "other in this Blender)")
    b.add_argument("--cache-dir", default="", help="keep tet meshes and eigenbases in this folder")
    b.add_argument("--no-volume", action="store_true", help="do not place the source volume in the target")

    t = sub.add_parser("tetrahedralize", help="fill a mesh with tetrahedra")
    common(t, pair=False)
    for name, help_text in (("match", "dense correspondence, volume transfer and colours"),
                            ("transfer", "match, then transfer attributes onto the target")):
        m = sub.add_parser(name, help=help_text)
        common(m, pair=True)
        m.add_argument("--space", choices=["surface", "volume"], default="surface",
                       help="compute the correspondence with the surface Laplacian (default, the more accurate) "
                            "or the volume one (the paper); the volume is placed either way")
        m.add_argument("--no-volume", action="store_true", help="do not place the source's tets in the target")
        m.add_argument("--no-untangle", action="store_true",
                       help="keep the raw placed volume, inverted tets included (default: untangle it)")
        m.add_argument("--basis", choices=["lbo", "cmh", "orthoprods"], default="lbo",
                       help="function basis ZoomOut refines in (default: lbo)")
        m.add_argument("--correspondence", choices=["auto", "identity", "landmarks"], default="auto",
                       help="descriptors only, same vertex numbering, or paired landmark vertex groups")
        m.add_argument("--landmark-prefix", default="landmark",
                       help="vertex-group prefix of landmark pairs (with --correspondence landmarks)")
        m.add_argument("--n-eigen", type=int, default=200, help="eigenfunctions per shape (default: 200)")
        m.add_argument("--k-init", type=int, default=0,
                       help=f"initial functional-map size (default 0: automatic; without landmarks {MULTI_START_TEXT} "
                            "are tried and the most self-consistent map is kept; 20 with landmarks)")
        m.add_argument("--orientation-weight", type=float, default=-1.0,
                       help="weight of the orientation-preserving term (default -1: automatic, "
                            f"{AUTOMATIC_ORIENTATION_WEIGHT:g} without landmarks, 0 with)")
        m.add_argument("--no-retry-mirrored", action="store_true",
                       help="keep a map (automatic or from landmarks) even when it looks mirrored (default: "
                            "retry it with a 40 initial map and the orientation term)")
        m.add_argument("--k-final", type=int, default=120, help="functional-map size after ZoomOut (default: 120)")
        m.add_argument("--working-vertices", type=int, default=8000,
                       help="match meshes with more vertices on decimated copies of about this many, lifting the "
                            "map back to every vertex (default 8000; 0: full resolution)")
        m.add_argument("--one-to-one", type=int, default=-1,
                       help="rounds that make the map one-to-one and refine it (default -1: 6 when both meshes "
                            "share one mesh (same vertices and faces), else off; 0: off, as in the paper)")
        m.add_argument("--full-coverage", action="store_true",
                       help="between differently meshed shapes, pair vertices one-to-one by position so that "
                            "nearly every source vertex is used (96-98%% on FAUST_r and TOSCA), at some accuracy")
        m.add_argument("--zoomout", choices=["full", "fast"], default="full",
                       help="full-resolution ZoomOut or fast ZoomOut on samples (default: full)")
        if name == "transfer":
            m.add_argument("--attributes", default="", help="comma-separated names (default: all)")
    return p


def load_object(spec: str):
    """A mesh object from a mesh file or ``file.blend:Object``, linked into the current scene."""
    if ".blend:" in spec:
        path, name = spec.rsplit(":", 1)
        if not Path(path).is_file():
            raise VolFMapsError(f"no such .blend file: {path}")
        try:
            with bpy.data.libraries.load(path, link=False) as (src, dst):
                if name not in src.objects:
                    raise VolFMapsError(f"{path} has no object named {name!r} (it has: {', '.join(src.objects)})")
                dst.objects = [name]
        except (OSError, ValueError) as exc:
            raise VolFMapsError(f"cannot read {path}: {exc}") from None
        obj = dst.objects[0]
        bpy.context.scene.collection.objects.link(obj)
        return obj
    mesh = read_mesh(spec)
    surface = mesh.boundary.surface if isinstance(mesh, TetMesh) else mesh
    return new_mesh_object(Path(spec).stem, surface.vertices, surface.faces)


def _batch(args) -> int:
    """``volfmaps batch``: :func:`core.batch.run_batch` (on a Dask cluster given by ``--scheduler``, else one
    pair after the other in this process), then a .blend per pair when asked."""
    import numpy as np

    from ..core.batch import read_pairs, run_batch

    try:
        pairs = read_pairs(args.pairs)
        # local workers would have to import this extension's modules, which only Blender can: one pair after
        # the other here, unless a running Dask cluster (whose workers have core installed) is given
        engine = "dask" if args.scheduler else "serial"
        summary = run_batch(pairs, args.out, args.workers, args.scheduler,
                            {"transfer_volume": False} if args.no_volume else None, args.cache_dir or None,
                            engine=engine)
        if args.blend:
            for pair, entry in zip(pairs, summary["pairs"]):
                if entry["status"] == "failed":
                    continue
                folder = Path(args.out) / pair.name
                data = np.load(folder / "result.npz")
                bpy.ops.wm.read_homefile(use_empty=True)
                source, target = (read_mesh(p) for p in (pair.source, pair.target))
                new_mesh_object(f"{pair.name}_source", source.vertices, source.faces)
                tgt = new_mesh_object(f"{pair.name}_target", target.vertices, target.faces)
                set_attribute(tgt.data, "volfmaps_source_vertex", data["surface_map"])
                if len(data["transferred_tets"]):
                    placed = TetMesh(data["transferred_vertices"], data["transferred_tets"]).boundary.surface
                    new_mesh_object(f"{pair.name}_placed_volume", placed.vertices, placed.faces)
                bpy.ops.wm.save_as_mainfile(filepath=str((folder / "scene.blend").resolve()))
    except VolFMapsError as exc:
        print(f"volfmaps batch: error: {exc}", file=sys.stderr)
        return 2
    failed = [p for p in summary["pairs"] if p["status"] == "failed"]
    for p in failed:
        print(f"volfmaps batch: {p['name']} failed: {p['error']}", file=sys.stderr)
    print(f"volfmaps batch: {len(summary['pairs']) - len(failed)} of {len(summary['pairs'])} pairs ok or skipped "
          f"({summary['engine']}); wrote {Path(args.out) / 'summary.json'}")
    return 1 if failed else 0


def _run(op, **kwargs) -> None:
    result = op(**kwargs)
    if "FINISHED" not in result:
        raise VolFMapsError(f"{op.idname_py()} did not finish: {result}")


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``--command volfmaps``; returns the process exit code."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.command == "batch":
        return _batch(args)
    if not args.keep_scene:
        bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    settings = scene.volfmaps
    settings.cache_directory = str(Path(args.cache_dir).resolve()) if args.cache_dir else ""
    try:
        if args.command == "tetrahedralize":
            obj = load_object(args.mesh)
            settings.preset = args.preset
            settings.edge_length = args.edge_length
            for o in scene.objects:
                o.select_set(o is obj)
            bpy.context.view_layer.objects.active = obj
            _run(bpy.ops.volfmaps.tetrahedralize)
        else:
            source, target = load_object(args.source), load_object(args.target)
            settings.source, settings.target = source, target
            settings.preset = args.preset
            settings.edge_length = args.edge_length
            settings.basis = args.basis
            settings.correspondence = args.correspondence
            settings.landmark_prefix = args.landmark_prefix
            settings.n_eigen = args.n_eigen
            settings.k_init = args.k_init
            settings.orientation_weight = args.orientation_weight
            settings.k_final = args.k_final
            settings.zoomout = args.zoomout
            settings.working_vertices = args.working_vertices
            settings.one_to_one = args.one_to_one
            settings.full_coverage = args.full_coverage
            settings.space = args.space
            settings.retry_mirrored = not args.no_retry_mirrored
            settings.untangle = not args.no_untangle
            _run(bpy.ops.volfmaps.match)
            if not args.no_volume:
                _run(bpy.ops.volfmaps.transfer_volume)
            _run(bpy.ops.volfmaps.show_correspondence)
            if args.command == "transfer":
                _run(bpy.ops.volfmaps.transfer_attributes, names=args.attributes)
        report = settings.report_dict()
        bpy.ops.wm.save_as_mainfile(filepath=str(Path(args.output).resolve()))
        if args.report:
            Path(args.report).write_text(json.dumps(report, indent=2, default=float))
        print(f"volfmaps {args.command}: wrote {args.output}")
        return 0
    except (VolFMapsError, RuntimeError) as exc:
        print(f"volfmaps {args.command}: error: {exc}", file=sys.stderr)
        return 1
