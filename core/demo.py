"""Built-in example: the core on two generated shapes, with a short report (``python -m core.demo``).

A bar and the same bar twisted by 90 degrees and bent (identical connectivity, so the ground-truth
correspondence is the identity), plus an icosphere tetrahedralised with fTetWild. Prints sizes,
timings, the first eigenvalues of both volumes, and the quality of the ground-truth functional map.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from . import eigen_basis, tet_quality, tetrahedralize
from .shapes import icosphere, twisted_bar
from .spectral_metrics import (
    eigenvalue_relative_difference,
    fmap_laplacian_commutativity,
    fmap_orthogonality,
)


def run(k: int = 30) -> dict:
    """Run the example and return the report as a dict."""
    report: dict = {}
    t0 = time.perf_counter()
    rest, bent = twisted_bar((24, 6, 6), twist=np.pi / 2, bend=np.pi / 3)
    rest, bent = rest.scaled_to_unit_volume()[0], bent.scaled_to_unit_volume()[0]
    ba = eigen_basis(rest, k)
    bb = eigen_basis(bent, k)
    # ground-truth functional map from the identity correspondence: C = Phi_B^T A_B Phi_A
    C = bb.functions.T @ (bb.mass @ ba.functions)
    report["bar"] = {
        "vertices": rest.n_vertices,
        "tets": rest.n_tets,
        "boundary_vertices": int(len(rest.boundary.vertex_ids)),
        "evals_rest": np.round(ba.evals[:8], 4).tolist(),
        "evals_bent": np.round(bb.evals[:8], 4).tolist(),
        "mean_relative_eigenvalue_difference": float(
            eigenvalue_relative_difference(ba.evals, bb.evals).mean()
        ),
        "C_orthogonality": fmap_orthogonality(C),
        "C_laplacian_commutativity": fmap_laplacian_commutativity(C, ba.evals, bb.evals),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    t0 = time.perf_counter()
    sphere = icosphere(3)
    tets, embedding = tetrahedralize(sphere, "draft")
    report["sphere"] = {
        "surface_vertices": sphere.n_vertices,
        "tet_vertices": tets.n_vertices,
        "tets": tets.n_tets,
        "volume": tets.volume,
        "volume_exact": 4.0 / 3.0 * np.pi,
        "embedding_max_distance": float(embedding.distance.max()),
        **tet_quality(tets),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    return report


def main(argv: list[str] | None = None) -> None:
    """Command line: ``python -m core.demo [--k K] [--json FILE]``."""
    parser = argparse.ArgumentParser(prog="python -m core.demo", description=__doc__)
    parser.add_argument("--k", type=int, default=30, help="eigenfunctions per shape (default 30)")
    parser.add_argument("--json", help="also write the report to this JSON file")
    args = parser.parse_args(argv)
    rep = run(args.k)
    bar, sph = rep["bar"], rep["sphere"]
    print("VolFMaps core demo")
    print(f"- bar vs twisted+bent bar: {bar['vertices']} vertices, {bar['tets']} tets "
          f"({bar['boundary_vertices']} on the boundary), {bar['seconds']} s")
    print(f"  first eigenvalues (unit volume), rest: {bar['evals_rest']}")
    print(f"                                   bent: {bar['evals_bent']}")
    print(f"  mean relative eigenvalue difference: {bar['mean_relative_eigenvalue_difference']:.4f}")
    print(f"  ground-truth map: ||C||_O = {bar['C_orthogonality']:.4f}, "
          f"||C||_L = {bar['C_laplacian_commutativity']:.4f}")
    print(f"- icosphere ({sph['surface_vertices']} vertices) tetrahedralised: {sph['tet_vertices']} "
          f"vertices, {sph['tets']} tets, volume {sph['volume']:.4f} (exact {sph['volume_exact']:.4f}), "
          f"min dihedral {sph['min_dihedral_deg']:.1f} deg, {sph['inverted']} inverted, "
          f"{sph['seconds']} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rep, fh, indent=2)


if __name__ == "__main__":
    main()
