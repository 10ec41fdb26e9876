"""What changes the volume-vs-surface comparison on FAUST: one pair, many option sets, shared tet meshes.

FAUST tr_reg_089 -> tr_reg_090 (the issue's direction; ``--reverse`` for 090 -> 089), same
connectivity, so the truth is the identity. Every row runs ``core.match`` on the same two surfaces;
tet meshes and eigenbases are computed once per shape (and per tet resolution) and shared through
one ``core.DiskCache``, so the volume rows differ only in their options, not in fTetWild's
nondeterministic meshes. Landmarks: 5 farthest points of the target and their true images.

Prints a Markdown table of the mean Euclidean error (m) and the geodesic error / sqrt(area) with
its AUC, and writes ``bench/results/faust_ablation.json``.

    python bench/bench_faust_ablation.py [--reverse] [--cache-dir DIR] [--skip-fine] [--holes N]

``--holes N`` damages the target first: every face within 2 cm of N random vertices (seed 0) is
deleted and only the largest remaining piece kept, as in a scan with holes. fTetWild closes the
holes; the surface LBO gets free boundaries there. Only the paper-default, k_init 40 and
orientation rows run then.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
from _common import ROOT, print_table, write_results

DATA = ROOT.parent / "shared" / "data" / "surface" / "faust"

PYFM_WEIGHTS = (1.0, 0.1, 1e-2)  # pyFM's example weights: descriptor, commutativity, Laplacian

# (label, spaces, uses landmarks, MatchOptions fields)
VARIANTS: list[tuple[str, tuple[str, ...], bool, dict]] = [
    ("paper defaults", ("surface", "volume"), True, {}),
    ("paper defaults", ("surface", "volume"), False, {}),
    ("k_init 40", ("surface", "volume"), True, {"k_init": 40}),
    ("k_init 40", ("surface", "volume"), False, {"k_init": 40}),
    ("pyFM weights 1 / 0.1 / 0.01", ("surface", "volume"), True, {"weights": PYFM_WEIGHTS}),
    ("pyFM weights 1 / 0.1 / 0.01", ("surface", "volume"), False, {"weights": PYFM_WEIGHTS}),
    ("k_init 40, orientation 0.01", ("surface", "volume"), False, {"k_init": 40, "orientation_weight": 0.01}),
    ("k_init 40, 5 ICP steps", ("surface", "volume"), True, {"k_init": 40, "icp_iterations": 5}),
    ("60 x 60, 5 ICP steps, no ZoomOut (reference solver's recipe)", ("surface", "volume"), True,
     {"k_init": 60, "icp_iterations": 5, "zoomout": "none"}),
    ("CMH, k_init 40", ("surface", "volume"), True, {"k_init": 40, "basis": "cmh"}),
    ("k_init 40, k_final 200", ("volume",), True, {"k_init": 40, "k_final": 200}),
]
HOLES_VARIANTS = ("paper defaults", "k_init 40", "k_init 40, orientation 0.01")
FINE = [  # finer tets: about 11-13k tet vertices instead of 2.4k
    ("tets edge_length_fac 0.012", ("volume",), True, {"edge_length_fac": 0.012}),
    ("tets edge_length_fac 0.012, k_init 40", ("volume",), True, {"edge_length_fac": 0.012, "k_init": 40}),
    ("tets edge_length_fac 0.012, k_init 40, k_final 200", ("volume",), True,
     {"edge_length_fac": 0.012, "k_init": 40, "k_final": 200}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--reverse", action="store_true", help="match 090 -> 089 instead")
    parser.add_argument("--cache-dir", default=None, help="keep tet meshes and bases here (default: a temp dir)")
    parser.add_argument("--skip-fine", action="store_true", help="skip the finer-tet rows (about 3 min)")
    parser.add_argument("--holes", type=int, default=0, help="punch this many 2 cm holes in the target")
    args = parser.parse_args()

    import core
    from core import metrics
    from core.fmap import FmapEnergyWeights
    from core.pointmap import farthest_point_sampling

    names = ("tr_reg_090.off", "tr_reg_089.off") if args.reverse else ("tr_reg_089.off", "tr_reg_090.off")
    if not all((DATA / n).is_file() for n in names):
        raise SystemExit(f"needs {names} in {DATA} (see ../shared/data/README.md)")
    source, target = (core.read_mesh(DATA / n) for n in names)
    pair = f"FAUST {names[0][7:10]} -> {names[1][7:10]}"
    truth = np.arange(target.n_vertices)  # same connectivity
    variants = VARIANTS + ([] if args.skip_fine else FINE)
    if args.holes:
        target, truth = punch_holes(target, args.holes, 0.02)
        pair += f", {args.holes} holes in the target"
        variants = [v for v in VARIANTS if v[0] in HOLES_VARIANTS]
    n = target.n_vertices
    lm_t = farthest_point_sampling(target.vertices, 5)
    landmarks = np.column_stack([truth[lm_t], lm_t])
    sample = np.arange(0, n, max(1, n // 1500))

    with tempfile.TemporaryDirectory() as tmp:
        cache = core.DiskCache(args.cache_dir or tmp)
        rows = []
        for label, spaces, use_lm, fields in variants:
            for space in spaces:
                opts = dict(fields, space=space, transfer_volume=False)
                if "weights" in opts:
                    opts["weights"] = FmapEnergyWeights(*opts["weights"])
                if use_lm:
                    opts.update(correspondence="landmarks", landmarks=landmarks)
                start = time.perf_counter()
                r = core.match(source, target, core.MatchOptions.paper(**opts), cache=cache)
                geo = metrics.geodesic_error(r.surface_map[sample], truth[sample], source)
                eu = metrics.euclidean_error(r.surface_map, truth, source.vertices)
                row = {"pair": pair, "variant": label, "landmarks": 5 if use_lm else 0, "space": space,
                       "mean_euclidean_m": float(eu.mean()), "median_euclidean_m": float(np.median(eu)),
                       "mean_geodesic": float(geo.mean()), "auc": metrics.auc(geo),
                       "tet_vertices": r.diagnostics["sizes"]["target_tet_vertices"],
                       "seconds": round(time.perf_counter() - start, 1)}
                rows.append(row)
                print(row, flush=True)
    print_table(rows, ["variant", "landmarks", "space", "mean_euclidean_m", "median_euclidean_m", "mean_geodesic",
                       "auc", "tet_vertices", "seconds"])
    name = "faust_ablation" + ("_reversed" if args.reverse else "") + (f"_holes{args.holes}" if args.holes else "")
    print(f"wrote {write_results(name, rows)}")


def punch_holes(mesh, n_holes: int, radius: float, seed: int = 0):
    """Delete the faces within ``radius`` of ``n_holes`` random vertices; keep the largest piece.

    Returns the damaged TriMesh and, for each of its vertices, the vertex of ``mesh`` it was.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    from core import TriMesh

    centres = mesh.vertices[np.random.default_rng(seed).choice(mesh.n_vertices, n_holes, replace=False)]
    near, _ = cKDTree(centres).query(mesh.vertices[mesh.faces].mean(axis=1))
    faces = mesh.faces[near > radius]
    ring = np.roll(faces, 1, axis=1)
    graph = sp.coo_matrix((np.ones(faces.size), (faces.ravel(), ring.ravel())), shape=(mesh.n_vertices,) * 2)
    _, label = connected_components(graph, directed=False)
    largest = np.bincount(label[np.unique(faces)]).argmax()
    damaged, kept = TriMesh(mesh.vertices, faces[label[faces[:, 0]] == largest]).remove_unreferenced()
    return damaged, kept


if __name__ == "__main__":
    main()
