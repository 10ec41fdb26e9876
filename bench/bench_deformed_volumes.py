"""Tet-mesh pairs with a known smooth deformation: the default ``core.match``'s volume map against the truth.

Each pair is one tet mesh and the same tets with moved vertices (the truth is the identity; the match does not know
it), both scaled to unit volume. Deformations: a bend of the longest axis, and a smooth displacement of four sine
waves with random directions and phases, each of amplitude ``a`` x the shape's size (``smooth a``; the ``stretch``
column gives the 5th-95th percentiles of the edge-length ratios it causes). Shapes: a ball and a box from
``core.shapes``, and, when ``../shared/data`` is there, libigl's octopus and the cactus. Columns: volume-map error
(mean distance to the true vertex / cbrt(volume): the issue's bar is 0.05), its coverage of the source's vertices
(bar 0.9), inverted tets in the placed volume, seconds. Writes ``bench/results/deformed_volumes.json``.

    python bench/bench_deformed_volumes.py [--quick] [--landmarks N]
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import ROOT, isolated, print_table, write_results

DATA = ROOT.parent / "shared" / "data" / "volumetric"

#: (name, shape, deformation, parameter, seed); ``--quick`` keeps the first three.
CASES = [
    ("box 12x5x3, bent 90 deg", "box", "bend", 90.0, 0),
    ("ball, smooth 0.05", "ball", "smooth", 0.05, 0),
    ("box 12x5x3, smooth 0.04", "box", "smooth", 0.04, 1),
    ("octopus, smooth 0.03", "octopus", "smooth", 0.03, 2),
    ("cactus, bent 60 deg", "cactus", "bend", 60.0, 0),
    ("cactus, smooth 0.01 (seed 3)", "cactus", "smooth", 0.01, 3),
    ("cactus, smooth 0.02 (seed 3)", "cactus", "smooth", 0.02, 3),
    ("cactus, smooth 0.03 (seed 3)", "cactus", "smooth", 0.03, 3),
    ("cactus, smooth 0.01 (seed 4)", "cactus", "smooth", 0.01, 4),
    ("cactus, smooth 0.02 (seed 4)", "cactus", "smooth", 0.02, 4),
    ("cactus, smooth 0.03 (seed 4)", "cactus", "smooth", 0.03, 4),
    ("box 12x5x3, smooth 0.06 (seed 5)", "box", "smooth", 0.06, 5),
    ("cactus, bent 90 deg", "cactus", "bend", 90.0, 0),
    ("cactus, smooth 0.04 (seed 5)", "cactus", "smooth", 0.04, 5),
    ("octopus, smooth 0.05 (seed 5)", "octopus", "smooth", 0.05, 5),
]


def smooth_displacement(vertices: np.ndarray, amplitude: float, seed: int) -> np.ndarray:
    """(n, 3): ``vertices`` moved by four sine waves of random wave vectors (wavelength about the shape's size),
    directions and phases, each of ``amplitude`` x the size."""
    rng = np.random.default_rng(seed)
    size = float(np.ptp(vertices, axis=0).max())
    out = vertices.copy()
    for _ in range(4):
        wave = rng.normal(size=3) * 2.0 * np.pi / size
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        out += amplitude * size * np.outer(np.sin(vertices @ wave + rng.uniform(0.0, 2.0 * np.pi)), direction)
    return out


def bend(vertices: np.ndarray, degrees: float) -> np.ndarray:
    """(n, 3): the longest axis bent into an arc of ``degrees``, lengths along it kept."""
    p = vertices - vertices.mean(axis=0)
    axis = int(np.argmax(np.ptp(p, axis=0)))
    other = (axis + 2) % 3
    radius = float(np.ptp(p[:, axis])) / np.radians(degrees)
    theta = p[:, axis] / radius
    q = p.copy()
    q[:, axis] = (radius - p[:, other]) * np.sin(theta)
    q[:, other] = radius - (radius - p[:, other]) * np.cos(theta)
    return q


def _shape(name: str):
    from core import read_mesh
    from core.shapes import ball_tet_mesh, box_tet_mesh

    if name == "ball":
        return ball_tet_mesh(8)
    if name == "box":
        return box_tet_mesh((12, 5, 3), (3.0, 1.25, 0.75))
    path = {"octopus": DATA / "libigl" / "octopus-low.mesh", "cactus": DATA / "cactus" / "cactusA.mesh"}[name]
    return read_mesh(path) if path.exists() else None


def case(name: str, shape: str, deformation: str, parameter: float, seed: int, landmarks: int) -> dict:
    import time

    from core import MatchOptions, TetMesh, match
    from core.experiments import _unit
    from core.pointmap import farthest_point_sampling

    rest = _shape(shape)
    if rest is None:
        return {"pair": name, "error": "skipped: ../shared/data is absent"}
    moved = bend(rest.vertices, parameter) if deformation == "bend" else smooth_displacement(rest.vertices, parameter,
                                                                                              seed)
    edges = rest.tets[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2)
    ratio = (np.linalg.norm(moved[edges[:, 0]] - moved[edges[:, 1]], axis=1)
             / np.linalg.norm(rest.vertices[edges[:, 0]] - rest.vertices[edges[:, 1]], axis=1))
    source, target = _unit(rest), _unit(TetMesh(moved, rest.tets))
    options = MatchOptions()
    if landmarks:
        picked = farthest_point_sampling(target.boundary.surface.vertices, landmarks)
        options = MatchOptions(correspondence="landmarks", landmarks=np.column_stack([picked, picked]))
    start = time.perf_counter()
    result = match(source, target, options)
    seconds = time.perf_counter() - start
    error = float(np.linalg.norm(source.vertices[result.volume_map] - source.vertices, axis=1).mean())
    return {"pair": name, "tet_vertices": source.n_vertices,
            "stretch": f"{np.percentile(ratio, 5):.2f}-{np.percentile(ratio, 95):.2f}",
            "volume_error": error, "coverage": float(len(np.unique(result.volume_map)) / source.n_vertices),
            "inverted_tets": result.diagnostics.get("flipped_tets"), "seconds": round(seconds, 1),
            "kept": result.diagnostics.get("initial_map_kept", "")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the three generated pairs without shared data")
    parser.add_argument("--landmarks", type=int, default=0,
                        help="farthest points of the target's boundary with their true partners (0: automatic)")
    args = parser.parse_args()
    cases = CASES[:3] if args.quick else CASES
    rows = [isolated(case, *c, args.landmarks) for c in cases]
    for row, c in zip(rows, cases):
        row.setdefault("pair", c[0])
    print_table(rows, ["pair", "tet_vertices", "stretch", "volume_error", "coverage", "inverted_tets", "seconds",
                       "kept", "error"])
    passed = [r for r in rows if "volume_error" in r]
    print(f"within 0.05 x cbrt(volume) and coverage >= 0.9: "
          f"{sum(r['volume_error'] <= 0.05 and r['coverage'] >= 0.9 for r in passed)} of {len(passed)}")
    write_results("deformed_volumes" + (f"_landmarks{args.landmarks}" if args.landmarks else ""), rows,
                  {"landmarks": args.landmarks})


if __name__ == "__main__":
    main()
