"""Reproduce the supplementary's experiments: ``python -m core.experiments NAME --data DIR --out DIR``.

NAME is one of ``fig9`` (spectra), ``fig10`` (ground-truth map quality), ``fig11`` (geodesic
distortion), ``fig12`` (boundary-trace reconstruction), ``fig13`` (flips against basis size),
``table3`` (automatic matching metrics), ``fig15`` (cumulative error curves, surface against volume),
or ``all``. Each writes ``OUT/NAME.json`` and ``OUT/NAME.png``, then ``OUT/REPORT.md`` is rebuilt from
every JSON in OUT: the tables, plots, the comparison with the paper, versions and wall times.
``--quick`` runs every experiment on the smallest pair with small sizes (for CI).

Pairs come from the shared data layout (``volumetric/cactus``, ``volumetric/expansion_cones``,
``volumetric/su2019``, ``surface/faust``, ...). Any folder holding files named ``NAME.domain.mesh``
and ``NAME.codomain.mesh``, or ``NAMEA.mesh`` and ``NAMEB.mesh``, is read as extra same-connectivity
volume pairs. matplotlib is needed for the plots (a development dependency, not one of the add-on).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from . import TetMesh, TriMesh, cmh_basis, eigen_basis, metrics, read_mesh
from .errors import VolFMapsError
from .spectral_metrics import (
    boundary_trace_reconstruction_error,
    eigenvalue_relative_difference,
    fmap_laplacian_commutativity,
    fmap_orthogonality,
    geodesic_distances,
    offset_difference,
    weyl_compensate,
)
from .transfer import connectivity_transfer, coordinate_extrapolation

TABLE3_TUNED = "ZoomOut, k_init 40, orientation 0.01"
#: The rows with core.MatchOptions() (the product's defaults); every other row uses MatchOptions.paper().
PRODUCT = "product defaults"
PRODUCT_SETTINGS: dict = {}  # a marker: compared by identity
EXPERIMENTS = ("fig9", "fig10", "fig11", "fig12", "fig13", "table3", "fig15")


# ---------------------------------------------------------------------------------------------
# data


_PAIRS: dict = {}


def volume_pairs(data: Path, quick: bool) -> list[tuple[str, TetMesh, TetMesh]]:
    """Same-connectivity tet pairs found under ``data`` (smallest first; read once per process)."""
    key = (Path(data).resolve(), quick)
    if key not in _PAIRS:
        _PAIRS[key] = _find_volume_pairs(Path(data), quick)
    return _PAIRS[key]


def _find_volume_pairs(data: Path, quick: bool) -> list[tuple[str, TetMesh, TetMesh]]:
    found: list[tuple[str, Path, Path]] = []
    for dom in sorted(data.rglob("*.domain.mesh")):
        cod = dom.with_name(dom.name.replace(".domain.", ".codomain."))
        if cod.is_file():
            found.append((dom.name.split(".")[0], dom, cod))
    for a in sorted(data.rglob("*A.mesh")):
        b = a.with_name(a.name[:-6] + "B.mesh")
        if b.is_file():
            found.append((a.name[:-6], a, b))
    for rest in sorted(data.rglob("*-rest.mesh")):
        res = rest.with_name(rest.name.replace("-rest", "-result"))
        if res.is_file():
            found.append((rest.name.replace("-rest.mesh", ""), rest, res))
    pairs = []
    for name, a, b in found:
        ma, mb = read_mesh(a), read_mesh(b)
        if isinstance(ma, TetMesh) and isinstance(mb, TetMesh) and np.array_equal(ma.tets, mb.tets):
            pairs.append((name, ma, mb))
    if not quick:
        pairs += faust_volume_pairs(data)
    if not pairs:
        raise VolFMapsError(f"no same-connectivity tet pairs found under {data}")
    pairs.sort(key=lambda p: p[1].n_vertices)
    if quick:
        return [p for p in pairs if p[1].n_vertices >= 150][:1] or pairs[:1]
    return pairs


def faust_volume_pairs(data: Path) -> list[tuple[str, TetMesh, TetMesh]]:
    """FAUST 090 -> 089 as a same-connectivity volume pair (when ``data`` holds surface/faust).

    fTetWild fills 090 (preset balanced) and the tet mesh follows the registration onto 089 by
    :func:`core.shapes.deform_with_surface`. fTetWild varies run to run, so this pair does too.
    """
    from .shapes import deform_with_surface
    from .tetrahedralize import tetrahedralize

    faust = data / "surface" / "faust"
    if not (faust / "tr_reg_090.off").is_file() or not (faust / "tr_reg_089.off").is_file():
        return []
    a_surf, b_surf = read_mesh(faust / "tr_reg_090.off"), read_mesh(faust / "tr_reg_089.off")
    a, _ = tetrahedralize(a_surf, "balanced")
    return [("FAUST 090->089 (tets)", a, deform_with_surface(a, a_surf, b_surf.vertices))]


def _unit(mesh):
    return (mesh.scaled_to_unit_volume() if isinstance(mesh, TetMesh) else mesh.scaled_to_unit_area())[0]


# ---------------------------------------------------------------------------------------------
# experiments: each returns (table rows, plot data)


def fig9(data: Path, quick: bool) -> dict:
    """Eigenvalue relative and offset differences, Weyl-compensated, volume vs boundary surface."""
    k = 30 if quick else 100
    rows = []
    for name, a, b in volume_pairs(data, quick):
        for kind, ma, mb in (("volume", a, b), ("surface", a.boundary.surface, b.boundary.surface)):
            ea, eb = (eigen_basis(_unit(m), min(k, m.n_vertices - 1)).evals for m in (ma, mb))
            dim = 3 if kind == "volume" else 2
            wa, wb = weyl_compensate(ea, dim), weyl_compensate(eb, dim)
            rel = eigenvalue_relative_difference(wa, wb)
            off = offset_difference(wa, wb) / np.maximum(np.abs(np.diff(wa)).mean(), 1e-300)
            rows.append({"pair": name, "kind": kind, "k": len(ea),
                         "relative_mean": float(rel.mean()), "relative_max": float(rel.max()),
                         "offset_mean": float(off.mean()), "curve_relative": rel.tolist()})
    return {"rows": rows, "caption": f"Fig. 9: Weyl-compensated eigenvalue differences, first {k}",
            "options": {"k": k, "scaling": "unit volume (tets) / unit area (boundary surfaces)", "mass": "lumped"}}


def fig10(data: Path, quick: bool) -> dict:
    """||C||_O and ||C||_L of the ground-truth map, volume vs boundary surface."""
    k = 20 if quick else 50
    rows = []
    for name, a, b in volume_pairs(data, quick):
        for kind, ma, mb in (("volume", a, b), ("surface", a.boundary.surface, b.boundary.surface)):
            ba, bb = (eigen_basis(_unit(m), min(k, m.n_vertices - 1)) for m in (ma, mb))
            C = bb.functions.T @ (bb.mass @ ba.functions)  # identity correspondence
            rows.append({"pair": name, "kind": kind, "orthogonality": fmap_orthogonality(C),
                         "laplacian_commutativity": fmap_laplacian_commutativity(C, ba.evals, bb.evals)})
    return {"rows": rows, "caption": f"Fig. 10: ground-truth map quality, {k} x {k}",
            "options": {"k": k, "map": "identity correspondence, C = Phi_B^T A_B Phi_A", "scaling": "unit"}}


def fig11(data: Path, quick: bool) -> dict:
    """Geodesic distortion of random boundary point pairs: SurfErr (eq. 17) vs VolErr (eq. 18)."""
    n_src, n_pairs = (10, 200) if quick else (50, 5000)
    rng = np.random.default_rng(0)
    rows = []
    for name, a, b in volume_pairs(data, quick):
        a, b = _unit(a), _unit(b)
        bid = a.boundary.vertex_ids
        src_local = rng.choice(len(bid), size=min(n_src, len(bid)), replace=False)
        dst_local = rng.integers(0, len(bid), size=n_pairs)
        rows_of = rng.integers(0, len(src_local), size=n_pairs)
        out = {"pair": name}
        for kind, ma, mb, ids in (("surface", a.boundary.surface, b.boundary.surface, None),
                                  ("volume", a, b, bid)):
            src = src_local if ids is None else bid[src_local]
            dst = dst_local if ids is None else bid[dst_local]
            da, db = geodesic_distances(ma, src), geodesic_distances(mb, src)
            ok = da[rows_of, dst] > 0
            err = np.abs(da[rows_of, dst] - db[rows_of, dst])[ok] / da[rows_of, dst][ok]
            out[f"{kind}_mean"] = float(err.mean())
            out[f"{kind}_std"] = float(err.std())
        rows.append(out)
    return {"rows": rows, "caption": "Fig. 11: relative geodesic distortion of boundary point pairs",
            "options": {"source_points": n_src, "point_pairs": n_pairs, "seed": 0, "distance": "Dijkstra on edges"}}


def fig12(data: Path, quick: bool) -> dict:
    """Reconstruction error of the surface eigenbasis from the volume's boundary traces (eq. 19)."""
    ks = (10, 20) if quick else (10, 25, 50, 100)
    rows = []
    for name, a, _ in volume_pairs(data, quick):
        a = _unit(a)
        surf = a.boundary.surface
        kmax = min(max(ks), surf.n_vertices - 1, a.n_vertices - 1)
        vol = eigen_basis(a, kmax)
        sb = eigen_basis(surf, kmax)
        traces = vol.boundary_trace(a.boundary.vertex_ids)
        for k in ks:
            if k > kmax:
                continue
            err = boundary_trace_reconstruction_error(traces[:, :k], sb.functions[:, :k], sb.mass)
            # the first 10 surface eigenfunctions from k traces: nested spans, so this cannot grow with k
            first = boundary_trace_reconstruction_error(traces[:, :k], sb.functions[:, :min(10, k)], sb.mass)
            rows.append({"pair": name, "k": k, "mean": float(err.mean()), "min": float(err.min()),
                         "max": float(err.max()), "first10_mean": float(first.mean()), "errors": err.tolist()})
    return {"rows": rows, "caption": "Fig. 12: boundary-trace reconstruction error per surface eigenfunction",
            "options": {"ks": list(ks), "projection": "surface-mass orthogonal", "scaling": "unit volume"}}


def fig13(data: Path, quick: bool) -> dict:
    """Flipped tets of coordinate transfer (Alg. 1) and extrapolation (Alg. 2) vs basis size."""
    ks = (10, 20, 40) if quick else (10, 25, 50, 100, 150, 250)
    rows = []
    for name, a, b in volume_pairs(data, quick):
        s = 1 / np.sqrt(a.boundary.surface.area)
        a, b = TetMesh(a.vertices * s, a.tets), TetMesh(b.vertices / np.sqrt(b.boundary.surface.area), b.tets)
        kmax = min(max(ks), a.n_vertices // 2)
        full = {"LBO": (eigen_basis(a, kmax), eigen_basis(b, kmax)),
                "CMH": (cmh_basis(a, kmax, replace_last=False), cmh_basis(b, kmax, replace_last=False))}
        for basis, (ba, bb) in full.items():
            for k in ks:
                if k > kmax:
                    continue
                idx = np.r_[0:k] if basis == "LBO" else np.r_[0:k - 3, kmax:kmax + 3]
                fa, fb = ba.functions[:, idx], bb.functions[:, idx]
                ta = type(ba)(fa, ba.evals[idx], ba.mass, ba.stiffness, basis.lower())
                tb = type(bb)(fb, bb.evals[idx], bb.mass, bb.stiffness, basis.lower())
                C = fa.T @ (ba.mass @ fb)
                R = connectivity_transfer(a, b, ta, tb, C)
                X = coordinate_extrapolation(a, ta, b.vertices[b.boundary.vertex_ids])
                rows.append({"pair": name, "basis": basis, "k": k,
                             "transfer_flips_%": metrics.flipped_tets(R, a),
                             "extrapolation_flips_%": metrics.flipped_tets(X, a),
                             "transfer_mean_error": float(np.linalg.norm(R.vertices - b.vertices, axis=1).mean())})
    return {"rows": rows, "caption": "Fig. 13: flipped tets against basis size (ground-truth map)",
            "options": {"ks": list(ks), "scaling": "1 / sqrt(boundary area)", "map": "ground truth",
                        "CMH": "k - 3 eigenfunctions + 3 coordinates"}}


def table3(data: Path, quick: bool) -> dict:
    """Automatic volumetric matching: geodesic error, coverage, continuity, Dirichlet, flips."""
    from .pipeline import MatchOptions, match

    paper = MatchOptions.paper
    variants = {"FMaps": paper(zoomout="none"), "ZoomOut": paper(zoomout="full"),
                "ZoomOut Fast": paper(zoomout="fast"), "Orthoprods": paper(basis="orthoprods"),
                TABLE3_TUNED: paper(zoomout="full", k_init=40, orientation_weight=0.01),
                PRODUCT: MatchOptions()}
    if quick:
        variants = {"ZoomOut": paper(zoomout="full", n_eigen=40, k_final=30),
                    PRODUCT: MatchOptions(n_eigen=40, k_final=30)}
    rows = []
    for name, a, b in volume_pairs(data, quick):
        a, b = _unit(a), _unit(b)
        cache: dict = {}
        for variant, opts in variants.items():
            print(f"[table3] {name} ({a.n_vertices} vertices) {variant}", flush=True)
            start = time.perf_counter()
            try:
                r = match(a, b, opts, cache=cache)
            except VolFMapsError as exc:
                rows.append({"pair": name, "variant": variant, "error": str(exc)})
                continue
            seconds = round(time.perf_counter() - start, 1)  # the first variant also builds the bases
            gt = np.arange(b.n_vertices)
            sample = np.arange(0, b.n_vertices, max(1, b.n_vertices // 1000))  # Dijkstra from 1000 vertices
            rows.append({
                "pair": name, "variant": variant,
                "geodesic_error": float(metrics.geodesic_error(r.volume_map, gt, a, sample=sample).mean()),
                "coverage_%": 100 * metrics.coverage(r.volume_map, a),
                "continuity": metrics.continuity(r.volume_map, a, b),
                "dirichlet": metrics.dirichlet_energy(r.volume_map, a, b),
                "flips_%": metrics.flipped_tets(r.transferred_volume, a),
                "seconds": seconds,
            })
    return {"rows": rows, "caption": "Table 3: automatic matching on same-connectivity volume pairs",
            "options": {v: o.to_dict() for v, o in variants.items()}}


def surface_pairs(data: Path, quick: bool, only: tuple[str, ...] = ("faust", "faust_r", "lion_cat")) -> list[dict]:
    """Surface pairs with ground truth under ``data/surface``: FAUST, FAUST_r, lion/cat, TOSCA (``tosca_iso``).

    Each entry: ``name``, ``source``, ``target`` (TriMesh), ``gt`` (for each target vertex its true
    source vertex, -1 where unknown), ``sym`` (the left/right mirrored truth or None) and
    ``covered`` (target vertices with a known truth). Layouts read: a folder of same-connectivity
    registrations (``faust``: the first two files, or 089 -> 090 when present); a folder with
    ``corres/NAME.vts`` (and ``NAME.sym.vts``) template correspondences (``faust_r``); a folder
    with ``SRC2TGT``-style map files (``lion_cat``: ``lion2cat``). ``only`` names the folders to read;
    ``quick`` keeps only the first pair found.
    """
    root = data / "surface"
    pairs: list[dict] = []
    loaders = (("faust", _faust_pair), ("faust_r", _faust_r_pair), ("lion_cat", _lion_cat_pair),
               ("tosca_iso", _tosca_pairs))
    for folder, load in loaders:
        found = load(root / folder) if folder in only and (root / folder).is_dir() else None
        found = [] if found is None else found if isinstance(found, list) else [found]
        pairs.extend(found)
        if quick and pairs:  # the first layout found (FAUST when present); the rest is not read
            pairs = pairs[:1]
            break
    if not pairs:
        raise VolFMapsError(f"no surface pairs with ground truth found under {root}")
    return pairs


def truth_sample(pair: dict, n: int = 1500) -> np.ndarray:
    """Every k-th target vertex with a known truth, about ``n`` of them (where surface-pair errors are read).

    Parameters
    ----------
    pair : dict
        An entry of :func:`surface_pairs` (``covered``: target vertices with a known truth).
    n : int

    Returns
    -------
    (m,) int ndarray
    """
    covered = pair["covered"]
    return covered[:: max(1, len(covered) // n)]


def truth_landmarks(pair: dict, n: int = 5, target: TriMesh | None = None) -> np.ndarray:
    """``n`` landmark pairs: farthest points among the target's vertices with a known truth, and their partners.

    Parameters
    ----------
    pair : dict
        An entry of :func:`surface_pairs`.
    n : int
    target : TriMesh, optional
        The target to pick on (default ``pair["target"]``).

    Returns
    -------
    (n, 2) int ndarray
        Columns: source vertex, target vertex (``MatchOptions.landmarks``).
    """
    from .pointmap import farthest_point_sampling

    covered, gt = pair["covered"], pair["gt"]
    t = pair["target"] if target is None else target
    picked = covered[farthest_point_sampling(t.vertices[covered], n)]
    return np.column_stack([gt[picked], picked])


def _faust_pair(faust: Path) -> dict | None:
    names = ["tr_reg_089.off", "tr_reg_090.off"]  # the direction of the issue and the reference run
    if not all((faust / n).is_file() for n in names):
        names = [p.name for p in sorted(faust.glob("*.off"))[:2]]
    if len(names) != 2:
        return None
    s, t = read_mesh(faust / names[0]), read_mesh(faust / names[1])
    if s.n_vertices != t.n_vertices:
        return None
    n = t.n_vertices
    return dict(name=f"FAUST {names[0][-7:-4]}->{names[1][-7:-4]}", source=s, target=t,
                gt=np.arange(n), sym=None, covered=np.arange(n))


def _faust_r_pair(faust_r: Path) -> dict | None:
    names = ["tr_reg_080", "tr_reg_084"]
    if not all((faust_r / "corres" / f"{n}.vts").is_file() for n in names):
        names = [p.stem for p in sorted((faust_r / "corres").glob("*.vts")) if ".sym" not in p.name][:2]
    if len(names) != 2:
        return None
    return _vts_pair(faust_r, names, f"FAUST_r {names[0][-3:]}->{names[1][-3:]}")


def _tosca_pairs(tosca: Path) -> list[dict]:
    """TOSCA animals in two poses: dog0 -> dog3 and horse0 -> horse5 (the issue's pairs) when present."""
    found = [names for names in (["dog0", "dog3"], ["horse0", "horse5"])
             if all((tosca / "corres" / f"{n}.vts").is_file() for n in names)]
    return [_vts_pair(tosca, names, f"TOSCA {names[0]}->{names[1]}") for names in found]


def _vts_pair(folder: Path, names: list[str], label: str) -> dict:
    """A pair whose truth is two template correspondences: line k of A.vts <-> line k of B.vts (1-based)."""
    s, t = read_mesh(folder / f"{names[0]}.off"), read_mesh(folder / f"{names[1]}.off")
    va = np.loadtxt(folder / "corres" / f"{names[0]}.vts", dtype=np.int64) - 1
    vb = np.loadtxt(folder / "corres" / f"{names[1]}.vts", dtype=np.int64) - 1
    gt = np.full(t.n_vertices, -1)
    gt[vb] = va
    sym = None
    sym_file = folder / "corres" / f"{names[0]}.sym.vts"
    if sym_file.is_file():
        sym = np.full(t.n_vertices, -1)
        sym[vb] = np.loadtxt(sym_file, dtype=np.int64) - 1
    return dict(name=label, source=s, target=t, gt=gt, sym=sym, covered=np.unique(vb))


def _lion_cat_pair(lion_cat: Path) -> dict | None:
    if not (lion_cat / "lion2cat").is_file():
        return None
    cat, lion = read_mesh(lion_cat / "cat-00.off"), read_mesh(lion_cat / "lion-00.off")
    gt = np.loadtxt(lion_cat / "lion2cat", dtype=np.int64)
    return dict(name="cat->lion", source=cat, target=lion, gt=gt, sym=None, covered=np.arange(lion.n_vertices))


def fig15(data: Path, quick: bool) -> dict:
    """Cumulative geodesic-error curves and AUC, surface vs volume pipeline, LBO / CMH / Orthoprods.

    Every surface pair with ground truth; LBO automatic and with 5 landmarks (farthest points of the
    target and their true images), CMH and Orthoprods with the landmarks. Tet meshes and bases
    are computed once per shape and shared by all variants.
    """
    from .pipeline import MatchOptions, match
    from .pointmap import farthest_point_sampling

    tuned = dict(k_init=40, orientation_weight=0.01)  # docs/matching.md; not the paper's defaults
    variants = [("lbo", False, {}), ("lbo", True, {}), ("cmh", True, {}), ("orthoprods", True, {}),
                ("lbo", False, tuned), ("lbo", False, PRODUCT_SETTINGS), ("lbo", True, PRODUCT_SETTINGS)]
    extra: dict = {}
    if quick:
        variants, extra = [("lbo", True, {})], dict(n_eigen=60, k_final=40, preset="draft")
    rows = []
    for pair in surface_pairs(data, quick):
        cache: dict = {}
        src, tgt, gt, covered = pair["source"], pair["target"], pair["gt"], pair["covered"]
        lm_t = covered[farthest_point_sampling(tgt.vertices[covered], 5)]
        sample = covered[:: max(1, len(covered) // 1500)]
        for basis, use_lm, settings in variants:
            for space in ("surface", "volume"):
                product = settings is PRODUCT_SETTINGS
                opts = dict(space=space, basis=basis, transfer_volume=False, **extra, **settings)
                if use_lm:
                    opts.update(correspondence="landmarks", landmarks=np.column_stack([gt[lm_t], lm_t]))
                print(f"[fig15] {pair['name']} {space} {basis} {'5 landmarks' if use_lm else 'automatic'}"
                      f"{' (product defaults)' if product else ' (tuned)' if settings else ''}", flush=True)
                options = MatchOptions(**opts) if product else MatchOptions.paper(**opts)
                r = match(src, tgt, options, cache=cache)
                err = metrics.geodesic_error(r.surface_map[sample], gt[sample], src)
                t, f = metrics.cumulative_error_curve(err)
                row = {"pair": pair["name"], "basis": basis, "landmarks": 5 if use_lm else 0, "space": space,
                       "settings": PRODUCT if product else "k_init 40, orientation 0.01" if settings
                       else "paper defaults",
                       "mean_geodesic_error": float(err.mean()), "auc": metrics.auc(err),
                       "orientation_reversed": r.diagnostics["surface_orientation_reversed"],
                       "seconds": r.diagnostics["total_seconds"]}
                if pair["sym"] is not None:
                    mirror = float(metrics.geodesic_error(r.surface_map[sample], pair["sym"][sample], src).mean())
                    row["symmetric_flip"] = bool(mirror < err.mean())
                row.update(curve_t=t.tolist(), curve_f=f.tolist())
                rows.append(row)
    return {"rows": rows,
            "caption": "Fig. 15: cumulative geodesic error (/ sqrt(area)), surface vs volume pipeline",
            "options": {f"{b} {'5 landmarks' if lm else 'automatic'}{' tuned' if st else ''}":
                        (MatchOptions(basis=b, transfer_volume=False, **extra) if st is PRODUCT_SETTINGS
                         else MatchOptions.paper(basis=b, transfer_volume=False, **extra, **st)).to_dict()
                        for b, lm, st in variants}}


# ---------------------------------------------------------------------------------------------
# plots and report


def plot(name: str, result: dict, path: Path) -> None:
    """One PNG per experiment (axes labelled, legends)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in result["rows"] if "error" not in r]
    if name in ("fig12", "fig13", "fig15", "table3"):
        plotters = {"fig12": _plot_fig12, "fig13": _plot_fig13, "fig15": _plot_fig15, "table3": _plot_table3}
        plotters[name](rows, result["caption"], path, plt)
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    if name == "fig9":
        for r in rows:
            ax.plot(r["curve_relative"], label=f"{r['pair']} {r['kind']}")
        ax.set_xlabel("eigenvalue index (non-zero)")
        ax.set_ylabel("relative difference of lambda^(d/2)")
        ax.set_yscale("log")
    elif name == "fig10":
        labels = [f"{r['pair']}\n{r['kind']}" for r in rows]
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r["orthogonality"] for r in rows], 0.4, label="||C||_O")
        ax.bar(x + 0.2, [r["laplacian_commutativity"] for r in rows], 0.4, label="||C||_L")
        ax.set_xticks(x, labels)
        ax.set_ylabel("relative Frobenius norm")
    elif name == "fig11":
        x = np.arange(len(rows))
        for off, kind in ((-0.2, "surface"), (0.2, "volume")):
            ax.bar(x + off, [r[f"{kind}_mean"] for r in rows], 0.4, yerr=[r[f"{kind}_std"] for r in rows],
                   label=kind)
        ax.set_xticks(x, [r["pair"] for r in rows])
        ax.set_ylabel("relative geodesic distortion")
    ax.set_title(result["caption"], fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_table3(rows: list[dict], caption: str, path: Path, plt) -> None:
    pairs = list(dict.fromkeys(r["pair"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    width = 0.8 / max(len(variants), 1)
    x = np.arange(len(pairs))
    for ax, key, label in ((axes[0], "geodesic_error", "geodesic error / cbrt(volume)"),
                           (axes[1], "flips_%", "flipped tets after Alg. 1 (%)")):
        for i, variant in enumerate(variants):
            by_pair = {r["pair"]: r[key] for r in rows if r["variant"] == variant}
            ax.bar(x + (i - (len(variants) - 1) / 2) * width, [by_pair.get(p, np.nan) for p in pairs], width,
                   label=variant)
        ax.set_xticks(x, pairs, fontsize=8, rotation=15)
        ax.set_ylabel(label)
    fig.suptitle(caption, fontsize=9)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="upper center", ncol=len(variants), fontsize=7,
               bbox_to_anchor=(0.5, 0.95))
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_fig12(rows: list[dict], caption: str, path: Path, plt) -> None:
    pairs = list(dict.fromkeys(r["pair"] for r in rows))
    fig, axes = plt.subplots(1, len(pairs), figsize=(2.6 * len(pairs) + 1, 3.8), squeeze=False, sharey=True)
    for ax, pair in zip(axes[0], pairs):
        sel = [r for r in rows if r["pair"] == pair]
        ax.boxplot([r["errors"] for r in sel])
        ax.set_xticks(np.arange(1, len(sel) + 1), [str(r["k"]) for r in sel])
        ax.set_title(pair, fontsize=8)
        ax.set_xlabel("k (basis size)")
        ax.set_ylim(-0.02, 1.02)
    axes[0][0].set_ylabel("reconstruction error (eq. 19)")
    fig.suptitle(caption, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_fig13(rows: list[dict], caption: str, path: Path, plt) -> None:
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8), sharey=True)
    panels = [(key, basis) for key in ("transfer_flips_%", "extrapolation_flips_%") for basis in ("LBO", "CMH")]
    for ax, (key, basis) in zip(axes, panels):
        sel = [r for r in rows if r["basis"] == basis]
        for pair in dict.fromkeys(r["pair"] for r in sel):
            pr = sorted((r for r in sel if r["pair"] == pair), key=lambda r: r["k"])
            ax.plot([r["k"] for r in pr], [r[key] for r in pr], marker=".", lw=1, label=pair)
        ks = sorted({r["k"] for r in sel})
        ax.plot(ks, [_mean(sel, key, k=k) for k in ks], color="black", lw=2.5, label="mean")
        ax.set_title(f"{'coordinate transfer' if key.startswith('transfer') else 'extrapolation'}, {basis}",
                     fontsize=9)
        ax.set_xlabel("basis size k")
    axes[0].set_ylabel("flipped tets (%)")
    axes[-1].legend(fontsize=7)
    fig.suptitle(caption, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_fig15(rows: list[dict], caption: str, path: Path, plt) -> None:
    pairs = list(dict.fromkeys(r["pair"] for r in rows))
    fig, axes = plt.subplots(1, len(pairs), figsize=(5 * len(pairs), 4.2), squeeze=False)
    for ax, pair in zip(axes[0], pairs):
        for r in (r for r in rows if r["pair"] == pair):
            style = "-" if r["space"] == "volume" else "--"
            tuned = " tuned" if r.get("settings", "").startswith("k_init") else ""
            lm = ("5 lm" if r["landmarks"] else "auto") + tuned
            ax.plot(r["curve_t"], r["curve_f"], style,
                    label=f"{r['space']} {r['basis']} {lm} (AUC {r['auc']:.3f})")
        ax.set_title(pair, fontsize=9)
        ax.set_xlabel("geodesic error / sqrt(area)")
        ax.set_ylabel("fraction of target vertices")
        ax.set_ylim(0, 1.01)
        ax.legend(fontsize=6)
    fig.suptitle(caption + "; dashed: surface, solid: volume", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _table(rows: list[dict]) -> str:
    keys = [k for k in rows[0] if not isinstance(rows[0][k], list)] if rows else []
    for r in rows:
        keys += [k for k in r if k not in keys and not isinstance(r[k], list)]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = [f"{r[k]:.4g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run(name: str, data: Path, out: Path, quick: bool) -> dict:
    """Run one experiment, write NAME.json and NAME.png, return its result with timing."""
    start = time.perf_counter()
    print(f"[{name}] running ({'quick' if quick else 'full'})", flush=True)
    result = globals()[name](data, quick)
    result["seconds"] = round(time.perf_counter() - start, 1)
    result["mode"] = "quick" if quick else "full"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(result, indent=1))
    try:
        plot(name, result, out / f"{name}.png")
    except ImportError:
        print(f"[{name}] matplotlib missing: no plot", flush=True)
    print(f"[{name}] done in {result['seconds']} s", flush=True)
    return result


#: Table 3 of the supplementary (averages over the Su et al. dataset; Dirichlet is a percentage there).
PAPER_TABLE3 = {
    "FMaps": {"continuity": 1.32, "coverage_%": 91.48, "dirichlet_%": 3.82, "flips_%": 10.03},
    "ZoomOut": {"continuity": 1.26, "coverage_%": 92.63, "dirichlet_%": 3.80, "flips_%": 9.72},
    "ZoomOut Fast": {"continuity": 1.32, "coverage_%": 92.88, "dirichlet_%": 3.79, "flips_%": 10.80},
    "Orthoprods": {"continuity": 1.29, "coverage_%": 87.78, "dirichlet_%": 3.81, "flips_%": 5.80},
}


def _mean(rows: list[dict], key: str, **where) -> float:
    vals = [r[key] for r in rows if key in r and all(r.get(k) == v for k, v in where.items())]
    return float(np.mean(vals)) if vals else float("nan")


def discussion(name: str, result: dict) -> list[str]:
    """What the paper reports for this experiment, what we measured, and why they may differ."""
    rows = [r for r in result.get("rows", []) if "error" not in r]
    if not rows:
        return []
    if name == "fig9":
        v, s = _mean(rows, "relative_mean", kind="volume"), _mean(rows, "relative_mean", kind="surface")
        return [f"Paper: the spectral similarity of the pairs is comparable for volumes and surfaces. "
                f"Here: mean Weyl-compensated relative difference {v:.3g} (volume) vs {s:.3g} (surface), "
                f"a ratio of {v / s:.2f}. Our operator is the exact P1 stiffness with lumped mass; the "
                "reference's figure used a 4-edge stiffness without the mass, which roughly halves its spectrum."]
    if name == "fig10":
        out = []
        for key, label in (("orthogonality", "||C||_O"), ("laplacian_commutativity", "||C||_L")):
            v, s = _mean(rows, key, kind="volume"), _mean(rows, key, kind="surface")
            out.append(f"{label}: volume {v:.3g}, surface {s:.3g} (ratio {v / s:.2f}).")
        return ["Paper: the quality of ground-truth volumetric maps is comparable to the surface case. Here: "
                + " ".join(out)]
    if name == "fig11":
        v, s = _mean(rows, "volume_mean"), _mean(rows, "surface_mean")
        return [f"Paper: distortions are comparable, volumes slightly lower. Here: mean relative geodesic "
                f"distortion {v:.3g} (volume, Dijkstra on tet edges) vs {s:.3g} (surface): "
                f"{'volume lower' if v < s else 'surface lower'} by {abs(v - s) / max(s, 1e-300):.0%}. "
                "Dijkstra on edges overestimates geodesics, differently on tet and triangle graphs."]
    if name == "fig12":
        ks = sorted({r["k"] for r in rows})
        means = [_mean(rows, "mean", k=k) for k in ks]
        ok = all(0 <= r["min"] and r["max"] <= 1 for r in rows)
        first = [_mean(rows, "first10_mean", k=k) for k in ks]
        return [f"Paper: the errors lie in [0, 1] and most surface eigenfunctions are reconstructed "
                f"reasonably. Here: all errors in [0, 1]: {ok}; mean error of the first k surface "
                "eigenfunctions from k traces, by k: " + ", ".join(f"{k}: {m:.3f}" for k, m in zip(ks, means))
                + ". That mean need not fall, since each k adds harder, higher-frequency functions. The error "
                "of a FIXED set (the first 10 surface eigenfunctions) does fall as traces are added: "
                + ", ".join(f"{k}: {m:.3f}" for k, m in zip(ks, first)) + "."]
    if name == "fig13":
        out = []
        for basis in ("LBO", "CMH"):
            sel = sorted((r for r in rows if r["basis"] == basis), key=lambda r: r["k"])
            if sel:
                out.append(f"{basis} transfer flips {sel[0]['transfer_flips_%']:.1f}% at k={sel[0]['k']} -> "
                           f"{sel[-1]['transfer_flips_%']:.1f}% at k={sel[-1]['k']}")
        return ["Paper: flips decrease as the basis grows; CMH aligns the outliers but slows small bases. "
                "Here (ground-truth map): " + "; ".join(out) + "."]
    if name == "table3":
        lines = ["Paper (Su et al. dataset, averages) against ours (mean over the pairs run here):", "",
                 "| variant | continuity paper / ours | coverage % paper / ours | flips % paper / ours |",
                 "|---|---|---|---|"]
        for variant, ref in PAPER_TABLE3.items():
            if not any(r.get("variant") == variant for r in rows):
                continue
            c, cov, f = (_mean(rows, k, variant=variant) for k in ("continuity", "coverage_%", "flips_%"))
            lines.append(f"| {variant} | {ref['continuity']} / {c:.2f} | {ref['coverage_%']} / {cov:.1f} | "
                         f"{ref['flips_%']} / {f:.1f} |")
        tuned = [r for r in rows if r.get("variant") == TABLE3_TUNED]
        if tuned:
            base = {r["pair"]: r for r in rows if r.get("variant") == "ZoomOut"}
            lines += ["", f"{TABLE3_TUNED} (not in the paper; the setting docs/matching.md recommends for "
                      "automatic matching) against ZoomOut with the paper's defaults, per pair (geodesic error, "
                      "coverage, flips):", ""]
            for r in tuned:
                b = base.get(r["pair"])
                if b is not None:
                    lines.append(f"- {r['pair']}: {b['geodesic_error']:.3g} -> {r['geodesic_error']:.3g}, "
                                 f"{b['coverage_%']:.1f}% -> {r['coverage_%']:.1f}%, "
                                 f"{b['flips_%']:.2f}% -> {r['flips_%']:.2f}%")
        su = [r for r in rows if "armadillo" in r["pair"]]
        if su:
            lines += ["", "On armadillo03, the one pair of Su et al.'s dataset in the shared data (paper / ours):", ""]
            for r in (r for r in su if r["variant"] in PAPER_TABLE3):
                ref = PAPER_TABLE3[r["variant"]]
                lines.append(f"- {r['variant']}: continuity {ref.get('continuity')} / {r['continuity']:.2f}, "
                             f"coverage {ref.get('coverage_%')} / {r['coverage_%']:.1f}%, flips "
                             f"{ref.get('flips_%')} / {r['flips_%']:.2f}%")
            lines += ["", "There our maps have fewer flips and a lower continuity ratio than the paper's "
                      "averages, but a lower coverage. A nearest-neighbour map between meshes of similar "
                      "resolution is many-to-one, and the paper does not say how it counts coverage."]
        lines += ["", "On meshes with fewer vertices than `fast_samples` (5000), fast ZoomOut samples every "
                  "vertex and equals full ZoomOut.",
                  "", "Our maps are automatic (no landmarks, no ground truth). The pairs here include "
                  "strongly non-isometric expansion cones (prism -> ball, notch -> tetrahedron), which "
                  "intrinsic descriptors cannot match, and the left/right-symmetric cactus, where an "
                  "automatic map may flip. The paper's \"Dirichlet %\" has no stated normalisation, so "
                  "our column (the map's coordinate energy relative to the identity's) is not comparable."]
        return lines
    if name == "fig15":
        lines = ["Paper: the volumetric pipeline is consistently better (higher AUC). Here, AUC volume / surface:",
                 ""]
        for pair in dict.fromkeys(r["pair"] for r in rows):
            for basis in dict.fromkeys(r["basis"] for r in rows):
                for lm in (0, 5):
                    for setting in dict.fromkeys(r.get("settings", "paper defaults") for r in rows):
                        sel = dict(pair=pair, basis=basis, landmarks=lm)
                        if any("settings" in r for r in rows):
                            sel["settings"] = setting
                        v = _mean(rows, "auc", space="volume", **sel)
                        s = _mean(rows, "auc", space="surface", **sel)
                        if np.isfinite(v) and np.isfinite(s):
                            lines.append(f"- {pair}, {basis}, {'5 landmarks' if lm else 'automatic'}, {setting}: "
                                         f"{v:.3f} / {s:.3f} ({'volume' if v > s else 'surface'} better)")
        auto = [r for r in rows if r["landmarks"] == 0 and r.get("orientation_reversed") is not None]
        if auto:
            lines += ["", "Orientation reversal of the automatic maps (the share of the target surface the map "
                      f"mirrors, computed without ground truth; above {metrics.MIRRORED_SHARE} the add-on warns), "
                      "with their mean geodesic error:", ""]
            lines += [f"- {r['pair']}, {r['space']}, {r['settings']}: {r['orientation_reversed']:.3f} "
                      f"(error {r['mean_geodesic_error']:.3g})" for r in auto]
        lines += ["", "Why the volume loses on FAUST (measured, docs/matching.md): with an exact volumetric "
                  "map the boundary traces localise points about as well as the surface basis, but "
                  "ZoomOut in the volume does not refine a 20 x 20 map: the low volume eigenfunctions "
                  "are nearly constant across the torso and limbs, so the front and the back are confused "
                  "and stay confused. A 40 x 40 initial map halves the volume's error; finer tets and ZoomOut "
                  "to 200 bring FAUST 089 -> 090 with landmarks to 0.030 m, still 1.8x the surface's "
                  "0.017 m (bench/bench_faust_ablation.py)."]
        return lines
    return []


def report(out: Path, quick: bool) -> Path:
    """REPORT.md from every ``OUT/NAME.json`` present: tables, plots, comparison with the paper, times."""
    import numpy
    import scipy

    lines = ["# VolFMaps: the supplementary's experiments, regenerated", "",
             f"Mode: {'quick' if quick else 'full'}; Python {platform.python_version()}, numpy "
             f"{numpy.__version__}, scipy {scipy.__version__}. Regenerate with `make reproduce` "
             "(`python -m core.experiments all --out reports`); each experiment's exact options are in "
             "its JSON file.", ""]
    for name in EXPERIMENTS:
        path = out / f"{name}.json"
        if not path.is_file():
            continue
        res = json.loads(path.read_text())
        lines += [f"## {res.get('caption', name)}", ""]
        if "failed" in res:
            lines += [f"Not run: {res['failed']}", ""]
            continue
        lines += [f"Wall time: {res.get('seconds')} s ({res.get('mode', 'full')} mode)", ""]
        if res.get("options"):
            lines += ["<details><summary>options</summary>", "", "```json",
                      json.dumps(res["options"], indent=1, default=str), "```", "", "</details>", ""]
        lines += [f"![{name}]({name}.png)", "", _table(res["rows"]), ""]
        lines += discussion(name, res) + [""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m core.experiments", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", choices=[*EXPERIMENTS, "all", "report"],
                        help="an experiment, all of them, or 'report' (re-plot and rebuild REPORT.md from OUT/*.json)")
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    parser.add_argument("--out", default="reports")
    parser.add_argument("--quick", action="store_true", help="smallest pair, small sizes (CI)")
    args = parser.parse_args(argv)
    data, out = Path(args.data), Path(args.out)
    if args.name == "report":
        for name in EXPERIMENTS:
            path = out / f"{name}.json"
            result = json.loads(path.read_text()) if path.is_file() else {}
            if result.get("rows"):
                plot(name, result, out / f"{name}.png")
        print(f"wrote {report(out, args.quick)}")
        return 0
    names = EXPERIMENTS if args.name == "all" else (args.name,)
    for name in names:
        try:
            run(name, data, out, args.quick)
        except VolFMapsError as exc:
            print(f"[{name}] not run: {exc}", flush=True)
            out.mkdir(parents=True, exist_ok=True)
            (out / f"{name}.json").write_text(json.dumps({"failed": str(exc), "caption": name}))
    print(f"wrote {report(out, args.quick)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
