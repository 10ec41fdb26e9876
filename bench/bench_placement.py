"""Placed volumes on the shared pairs (issue 11's measures), each case in its own process:

- FAUST 089 -> 090, default ``core.match`` with 5 landmarks: inverted tets before / after untangling, mean
  distance of the placed boundary vertices from their true positions, ``transfer_points`` error on midpoints
  between a surface vertex and its nearest vertex across the body;
- cactus A -> B with ``correspondence="identity"``: mean vertex distance (units of sqrt(boundary area)) and
  inverted tets, by default and with the paper's Alg. 1 (``space="volume"``).

    python bench/bench_placement.py     (about 3 minutes; needs ../shared/data)
"""

from __future__ import annotations

import time

from _common import ROOT, isolated, print_table, write_results

DATA = ROOT.parent / "shared" / "data"


def faust_case() -> dict:
    import numpy as np
    from scipy.spatial import cKDTree

    import core
    from core.metrics import _outward_vertex_normals, euclidean_error
    from core.pointmap import farthest_point_sampling
    from core.tetrahedralize import locate_on_surface

    folder = DATA / "surface" / "faust"
    src, tgt = core.read_mesh(folder / "tr_reg_089.off"), core.read_mesh(folder / "tr_reg_090.off")
    lm = farthest_point_sampling(tgt.vertices, 5)
    start = time.perf_counter()
    r = core.match(src, tgt, core.MatchOptions(correspondence="landmarks", landmarks=np.column_stack([lm, lm])))
    seconds = time.perf_counter() - start
    ids = r.source_tets.boundary.vertex_ids
    face, w, _ = locate_on_surface(r.source_tets.vertices[ids], src)
    truth = np.einsum("mk,mkd->md", w, tgt.vertices[src.faces[face]])
    boundary_error = float(np.linalg.norm(r.transferred_volume.vertices[ids] - truth, axis=1).mean())
    # midpoints between a vertex and its nearest vertex on the other side of the body
    normals = _outward_vertex_normals(src)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sample = np.random.default_rng(0).choice(src.n_vertices, 1000, replace=False)
    _, cand = cKDTree(src.vertices).query(src.vertices[sample], k=200)
    across = (normals[cand] * normals[sample][:, None]).sum(-1) < -0.5
    has = across.any(axis=1)
    a, b = sample[has], cand[np.arange(len(sample)), np.argmax(across, axis=1)][has]
    moved = core.transfer_points(r, 0.5 * (src.vertices[a] + src.vertices[b]))
    points_error = float(np.linalg.norm(moved - 0.5 * (tgt.vertices[a] + tgt.vertices[b]), axis=1).mean())
    d = r.diagnostics
    return {"case": "FAUST 089->090, 5 landmarks, default", "seconds": seconds,
            "surface_error_m": float(euclidean_error(r.surface_map, np.arange(tgt.n_vertices), src.vertices).mean()),
            "tets": r.source_tets.n_tets, "inverted_before": d["untangle"]["inverted_before"],
            "inverted_after": d["flipped_tets"], "boundary_error_m": boundary_error,
            "transfer_points_error_m": points_error, "points": int(len(a)),
            "placement_seconds": d["timings"]["transfer_volume"]}


def cactus_case(space: str) -> dict:
    import numpy as np

    import core

    folder = DATA / "volumetric" / "cactus"
    A, B = core.read_mesh(folder / "cactusA.mesh"), core.read_mesh(folder / "cactusB.mesh")
    start = time.perf_counter()
    r = core.match(A, B, core.MatchOptions(correspondence="identity", space=space))
    seconds = time.perf_counter() - start
    scale = np.sqrt(B.oriented().boundary.surface.area)
    error = float(np.linalg.norm(r.transferred_volume.vertices - r.target_tets.vertices, axis=1).mean() / scale)
    return {"case": f"cactus identity, space={space}", "seconds": seconds, "vertex_error_rel": error,
            "inverted_after": r.diagnostics["flipped_tets"], "tets": r.source_tets.n_tets,
            "placement": r.diagnostics["placement"]}


def main() -> None:
    if not (DATA / "surface" / "faust").is_dir():
        raise SystemExit(f"needs the shared data under {DATA} (see ../shared/data/README.md)")
    rows = [isolated(faust_case), isolated(cactus_case, "surface"), isolated(cactus_case, "volume")]
    print_table(rows, ["case", "seconds", "tets", "inverted_before", "inverted_after", "surface_error_m",
                       "boundary_error_m", "transfer_points_error_m", "vertex_error_rel", "peak_rss_mb"])
    print(f"wrote {write_results('placement', rows)}")


if __name__ == "__main__":
    main()
