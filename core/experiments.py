"""Reproduce the supplementary's experiments: ``python -m core.experiments NAME --data DIR --out DIR``.

NAME is one of ``fig9`` (spectra), ``fig10`` (ground-truth map quality), ``fig11`` (geodesic
distortion), ``fig12`` (boundary-trace reconstruction), ``fig13`` (flips against basis size),
``table3`` (automatic matching metrics), ``fig15`` (cumulative error curves, surface against volume),
or ``all``. Each writes ``OUT/NAME.json`` and ``OUT/NAME.png``; ``all`` also writes ``OUT/REPORT.md``
with the tables, plots, options, versions and wall times. ``--quick`` runs every experiment on the
smallest pair with small sizes (for CI).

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

from . import TetMesh, cmh_basis, eigen_basis, metrics, read_mesh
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

EXPERIMENTS = ("fig9", "fig10", "fig11", "fig12", "fig13", "table3", "fig15")


# ---------------------------------------------------------------------------------------------
# data


def volume_pairs(data: Path, quick: bool) -> list[tuple[str, TetMesh, TetMesh]]:
    """Same-connectivity tet pairs found under ``data`` (smallest first)."""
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
    if not pairs:
        raise VolFMapsError(f"no same-connectivity tet pairs found under {data}")
    pairs.sort(key=lambda p: p[1].n_vertices)
    if quick:
        return [p for p in pairs if p[1].n_vertices >= 150][:1] or pairs[:1]
    return pairs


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
    return {"rows": rows, "caption": f"Fig. 9: Weyl-compensated eigenvalue differences, first {k}"}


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
    return {"rows": rows, "caption": f"Fig. 10: ground-truth map quality, {k} x {k}"}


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
    return {"rows": rows, "caption": "Fig. 11: relative geodesic distortion of boundary point pairs"}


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
            rows.append({"pair": name, "k": k, "mean": float(err.mean()), "min": float(err.min()),
                         "max": float(err.max()), "errors": err.tolist()})
    return {"rows": rows, "caption": "Fig. 12: boundary-trace reconstruction error per surface eigenfunction"}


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
    return {"rows": rows, "caption": "Fig. 13: flipped tets against basis size (ground-truth map)"}


def table3(data: Path, quick: bool) -> dict:
    """Automatic volumetric matching: geodesic error, coverage, continuity, Dirichlet, flips."""
    from .pipeline import MatchOptions, match

    variants = {"FMaps": dict(zoomout="none"), "ZoomOut": dict(zoomout="full"),
                "ZoomOut Fast": dict(zoomout="fast"), "Orthoprods": dict(basis="orthoprods")}
    if quick:
        variants = {"ZoomOut": dict(zoomout="full", n_eigen=40, k_final=30)}
    rows = []
    for name, a, b in volume_pairs(data, quick):
        a, b = _unit(a), _unit(b)
        for variant, opts in variants.items():
            try:
                r = match(a, b, MatchOptions(**opts))
            except VolFMapsError as exc:
                rows.append({"pair": name, "variant": variant, "error": str(exc)})
                continue
            gt = np.arange(b.n_vertices)
            sample = np.arange(0, b.n_vertices, max(1, b.n_vertices // 2000))
            rows.append({
                "pair": name, "variant": variant,
                "geodesic_error": float(metrics.geodesic_error(r.volume_map, gt, a, sample=sample).mean()),
                "coverage_%": 100 * metrics.coverage(r.volume_map, a),
                "continuity": metrics.continuity(r.volume_map, a, b),
                "dirichlet": metrics.dirichlet_energy(r.volume_map, a, b),
                "flips_%": metrics.flipped_tets(r.transferred_volume, a),
            })
    return {"rows": rows, "caption": "Table 3: automatic matching on same-connectivity volume pairs"}


def fig15(data: Path, quick: bool) -> dict:
    """Cumulative geodesic-error curves and AUC, surface vs volume pipeline, LBO / CMH / Orthoprods."""
    from .pipeline import MatchOptions, match
    from .pointmap import farthest_point_sampling

    faust = data / "surface" / "faust"
    if not (faust / "tr_reg_089.off").is_file():
        raise VolFMapsError(f"fig15 needs {faust}/tr_reg_089.off and tr_reg_090.off")
    src, tgt = read_mesh(faust / "tr_reg_090.off"), read_mesh(faust / "tr_reg_089.off")
    lm = farthest_point_sampling(tgt.vertices, 5)
    bases = ("lbo",) if quick else ("lbo", "cmh", "orthoprods")
    extra = dict(n_eigen=60, k_final=40, preset="draft") if quick else {}
    rows = []
    sample = np.arange(0, tgt.n_vertices, 7)
    for basis in bases:
        for space in ("surface", "volume"):
            r = match(src, tgt, MatchOptions(space=space, basis=basis, correspondence="landmarks",
                                             landmarks=np.column_stack([lm, lm]), **extra))
            err = metrics.geodesic_error(r.surface_map, np.arange(tgt.n_vertices), src, sample=sample)
            t, f = metrics.cumulative_error_curve(err)
            rows.append({"pair": "FAUST 090->089", "basis": basis, "space": space,
                         "mean_geodesic_error": float(err.mean()), "auc": metrics.auc(err),
                         "curve_t": t.tolist(), "curve_f": f.tolist()})
    return {"rows": rows, "caption": "Fig. 15: cumulative geodesic error (5 landmarks), surface vs volume"}


# ---------------------------------------------------------------------------------------------
# plots and report


def plot(name: str, result: dict, path: Path) -> None:
    """One PNG per experiment (axes labelled, legends)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in result["rows"] if "error" not in r]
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
    elif name == "fig12":
        data = [r["errors"] for r in rows]
        ax.boxplot(data)
        ax.set_xticks(np.arange(1, len(rows) + 1), [f"{r['pair']}\nk={r['k']}" for r in rows])
        ax.set_ylabel("reconstruction error (eq. 19)")
        ax.set_ylim(-0.02, 1.02)
    elif name == "fig13":
        for key in ("transfer_flips_%", "extrapolation_flips_%"):
            for basis in ("LBO", "CMH"):
                sel = [r for r in rows if r["basis"] == basis]
                ax.plot([r["k"] for r in sel], [r[key] for r in sel], marker="o",
                        label=f"{key.split('_')[0]} {basis}")
        ax.set_xlabel("basis size k")
        ax.set_ylabel("flipped tets (%)")
    elif name == "table3":
        x = np.arange(len(rows))
        ax.bar(x, [r["flips_%"] for r in rows])
        ax.set_xticks(x, [f"{r['pair']}\n{r['variant']}" for r in rows], fontsize=7)
        ax.set_ylabel("flipped tets (%)")
    elif name == "fig15":
        for r in rows:
            ax.plot(r["curve_t"], r["curve_f"], label=f"{r['space']} {r['basis']} (AUC {r['auc']:.3f})")
        ax.set_xlabel("geodesic error / sqrt(area)")
        ax.set_ylabel("fraction of vertices")
    ax.set_title(result["caption"], fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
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
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(result, indent=1))
    try:
        plot(name, result, out / f"{name}.png")
    except ImportError:
        print(f"[{name}] matplotlib missing: no plot", flush=True)
    print(f"[{name}] done in {result['seconds']} s", flush=True)
    return result


def report(results: dict, out: Path, quick: bool) -> Path:
    """REPORT.md with every table and plot, the versions and the wall times."""
    import numpy
    import scipy

    lines = ["# VolFMaps: the supplementary's experiments, regenerated", "",
             f"Mode: {'quick' if quick else 'full'}; Python {platform.python_version()}, numpy "
             f"{numpy.__version__}, scipy {scipy.__version__}; command: `python -m core.experiments "
             f"{' '.join(sys.argv[1:])}`", ""]
    for name, res in results.items():
        lines += [f"## {res.get('caption', name)}", "", f"Wall time: {res.get('seconds')} s", ""]
        if "failed" in res:
            lines += [f"Not run: {res['failed']}", ""]
            continue
        lines += [f"![{name}]({name}.png)", "", _table(res["rows"]), ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m core.experiments", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", choices=[*EXPERIMENTS, "all"])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    parser.add_argument("--out", default="reports")
    parser.add_argument("--quick", action="store_true", help="smallest pair, small sizes (CI)")
    args = parser.parse_args(argv)
    data, out = Path(args.data), Path(args.out)
    names = EXPERIMENTS if args.name == "all" else (args.name,)
    results = {}
    for name in names:
        try:
            results[name] = run(name, data, out, args.quick)
        except VolFMapsError as exc:
            print(f"[{name}] not run: {exc}", flush=True)
            results[name] = {"failed": str(exc), "caption": name}
    if args.name == "all":
        print(f"wrote {report(results, out, args.quick)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
