"""Each kind of evidence measured on the shared pairs, in one table (issue 15, "Fuse the evidence").

Rows per pair, each method in its own process:
- ``default``: ``core.match()`` (surface correspondence, one-to-one rounds where the meshes share one mesh,
  volume placed);
- ``5 landmarks``: the same with 5 landmark pairs (farthest target points and their true partners);
- ``paper()``: ``MatchOptions.paper()``, the supplementary's Sec. H (volumetric map, surface map by Alg. 3);
- ``pyFM 1.3.1``: its standard automatic pipeline (WKS, 20 x 20, ZoomOut to 120), when ``pyFM`` imports
  (``pip install pyfmaps==1.3.1``; bench-only);
- the refinement per evidence, from the default's own initial map: ZoomOut on the surface eigenfunctions only,
  on the surface eigenfunctions and the volume eigenfunctions' boundary traces together (one embedding, two
  maps fitted each step; the traces' block scaled to the surface block's norm times ``weight``), and on the
  traces only (the paper's Alg. 3 search). Their seconds are those of the extra work (volume basis + ZoomOut).

Error (``mean_geodesic``): mean geodesic error on the source / sqrt(area) at up to 1,500 ground-truth points;
AUC of its curve on [0, 0.25]; coverage: the share of the source's area the map hits. Writes
``bench/results/evidence.json``.

    python bench/bench_evidence.py [--pairs FAUST FAUST_r dog horse cat] [--weights 0.5 1 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import ROOT, isolated, print_table, truth_landmarks, truth_sample, write_results

DATA = ROOT.parent / "shared" / "data"
PAIRS = {"FAUST": ("faust", "FAUST"), "FAUST_r": ("faust_r", "FAUST_r"), "dog": ("tosca_iso", "TOSCA dog"),
         "horse": ("tosca_iso", "TOSCA horse"), "cat": ("lion_cat", "cat")}


def _pair(key: str) -> dict:
    from core.experiments import surface_pairs

    folder, prefix = PAIRS[key]
    return next(p for p in surface_pairs(DATA, quick=False, only=(folder,)) if p["name"].startswith(prefix))


def _score(p2p: np.ndarray, pair: dict) -> dict:
    from core import metrics

    s, gt = pair["source"], pair["gt"]
    sample = truth_sample(pair)
    err = metrics.geodesic_error(np.asarray(p2p)[sample], gt[sample], s)
    return {"mean_geodesic": float(err.mean()), "auc": metrics.auc(err), "coverage": metrics.coverage(p2p, s)}


def match_case(key: str, method: str) -> dict:
    import core

    pair = _pair(key)
    options = {"default": core.MatchOptions(),
               "5 landmarks": core.MatchOptions(correspondence="landmarks", landmarks=truth_landmarks(pair)),
               "paper()": core.MatchOptions.paper()}[method]
    start = time.perf_counter()
    r = core.match(pair["source"], pair["target"], options)
    return {"pair": pair["name"], "method": method, **_score(r.surface_map, pair),
            "seconds": round(time.perf_counter() - start, 2)}


def pyfm_case(key: str) -> dict:
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    pair = _pair(key)
    start = time.perf_counter()
    meshes = [TriMesh(m.vertices, m.faces, area_normalize=True, center=False) for m in (pair["source"], pair["target"])]
    model = FunctionalMapping(*meshes)
    model.preprocess(n_descr=100, descr_type="WKS", subsample_step=5, k_process=200, verbose=False)
    model.fit(K=(20, 20), verbose=False)
    model.zoomout_refine(nit=20, step=5, verbose=False)
    p2p = model.get_p2p()
    return {"pair": pair["name"], "method": "pyFM 1.3.1", **_score(p2p, pair),
            "seconds": round(time.perf_counter() - start, 2)}


def joint_zoomout(C0: np.ndarray, surf: list, traces: list, weights2: np.ndarray, weight: float | None,
                  k_final: int = 120, step: int = 5) -> np.ndarray:
    """ZoomOut on one embedding of two bases: surface functions and volume traces, each with its own map.

    Parameters
    ----------
    C0 : (k0, k0) float ndarray
        The initial surface map.
    surf, traces : [(n1, K), (n2, K)] float ndarrays
        The surface eigenfunctions and the volume eigenfunctions' boundary traces at both shapes' vertices.
    weights2 : (n2,) float ndarray
        The target's vertex areas (the weighted least-squares fit of each map).
    weight : float or None
        The traces' block scaled to ``weight`` times the surface block's norm; 0: surface only; None: traces only.

    Returns
    -------
    (n2,) int ndarray
        For each target vertex a source vertex.
    """
    from core.pointmap import fmap_to_pointmap, nearest_neighbors

    sw = np.sqrt(weights2)[:, None]
    k0 = C0.shape[0]
    p2p = fmap_to_pointmap(C0, surf[0][:, :k0], surf[1][:, :k0])

    def fit(phi: list, k: int) -> np.ndarray:
        return np.linalg.lstsq(sw * phi[1][:, :k], sw * phi[0][p2p, :k], rcond=None)[0]

    sizes = list(range(k0 + step, k_final + 1, step)) + [k_final]
    for k in sizes:
        blocks_q, blocks_p = [], []
        if weight is None or weight > 0:
            Cv = fit(traces, k)
            q, p = traces[1][:, :k], traces[0][:, :k] @ Cv.T
            scale = 1.0 if weight is None else weight * np.linalg.norm(surf[1][:, :k]) / np.linalg.norm(q)
            blocks_q.append(scale * q)
            blocks_p.append(scale * p)
        if weight is not None:
            Cs = fit(surf, k)
            blocks_q.append(surf[1][:, :k])
            blocks_p.append(surf[0][:, :k] @ Cs.T)
        p2p = nearest_neighbors(np.hstack(blocks_q), np.hstack(blocks_p))
    return p2p


def evidence_case(key: str, weights: list[float]) -> dict:
    import core
    from core.basis import eigen_basis
    from core.operators import surface_mass
    from core.proxy import embed_on_tets

    pair = _pair(key)
    s, t = pair["source"], pair["target"]
    r = core.match(s, t, core.MatchOptions(bijective_iterations=0))
    start = time.perf_counter()
    k = r.C.shape[0]
    surf = [b.functions[:, :k] if e is None else e.interpolate(b.functions[:, :k])
            for b, e in ((r.source_basis, r.source_embedding), (r.target_basis, r.target_embedding))]
    traces = []
    for mesh, tets in ((s, r.source_tets), (t, r.target_tets)):
        vol = eigen_basis(tets, k + 1, child_process=True).functions[:, 1:]  # the constant adds nothing
        traces.append(embed_on_tets(mesh, tets).interpolate(vol))
    basis_seconds = time.perf_counter() - start
    w2 = np.asarray(surface_mass(t.vertices, t.faces).diagonal())
    rows = []
    for label, weight in [("surface only", 0.0), *((f"surface + volume traces x {w:g}", w) for w in weights),
                          ("volume traces only", None)]:
        begin = time.perf_counter()
        p2p = joint_zoomout(r.C_init, surf, traces, w2, weight, k_final=k)
        seconds = time.perf_counter() - begin + (0.0 if weight == 0 else basis_seconds)
        rows.append({"pair": pair["name"], "method": f"ZoomOut on {label}", **_score(p2p, pair),
                     "seconds": round(seconds, 2)})
    return {"rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    parser.add_argument("--weights", nargs="+", type=float, default=[0.5, 1.0])
    parser.add_argument("--skip-matches", action="store_true", help="only the refinement per evidence")
    args = parser.parse_args()
    rows: list[dict] = []
    for key in args.pairs:
        cases = [] if args.skip_matches else [isolated(match_case, key, m) for m in ("default", "5 landmarks",
                                                                                      "paper()")]
        try:
            import pyFM  # noqa: F401
            cases.append(isolated(pyfm_case, key))
        except ImportError:
            cases.append({"pair": key, "method": "pyFM 1.3.1", "error": "pyFM not installed"})
        out = isolated(evidence_case, key, args.weights)
        cases += out.get("rows", [{"pair": key, "method": "refinement per evidence", **out}])
        for c in cases:
            print(c, flush=True)
        rows += cases
    print_table(rows, ["pair", "method", "mean_geodesic", "auc", "coverage", "seconds", "error"])
    print(f"wrote {write_results('evidence', rows)}")


if __name__ == "__main__":
    main()
