"""Damaged and hostile inputs through ``core.match``, each in its own process (crashes, hangs, errors).

Every case must end in a result whose maps are in range and whose positions are finite, or in a
``VolFMapsError`` with a message of 20+ characters: never a crash (signal), a hang (over the timeout) or
another exception. Prints a table and writes bench/results/hostile.json.

    python bench/bench_hostile.py [--timeout 120]
"""

from __future__ import annotations

import argparse

from _common import ROOT, isolated, print_table, write_results

MESSY = ROOT.parent / "shared" / "data" / "messy"


def _cases() -> list[str]:
    names = ["tiny 1e-12", "huge 1e9", "far from origin 1e7", "nan vertex", "inf vertex", "flat square",
             "single triangle", "two disjoint spheres vs one", "duplicate faces", "out-of-range face",
             "negative face index", "empty mesh", "options k_final='120'", "options n_eigen=-3",
             "options preset='magic'", "landmarks out of range", "landmarks NaN", "landmarks duplicated",
             "landmarks wrong shape", "identity, different counts", "tet vs surface", "inverted winding",
             "needle triangles"]
    names += [f"messy {p.name}" for p in sorted(MESSY.glob("*"))] if MESSY.is_dir() else []
    # the same through the working-resolution proxies (decimation is native code in this process)
    names += [f"proxy {n}" for n in ("duplicate faces", "two disjoint spheres vs one", "inverted winding",
                                     "needle triangles", "tiny 1e-12", "identity, same mesh", "landmarks close")]
    names += [f"proxy messy {p.name}" for p in sorted(MESSY.glob("*"))] if MESSY.is_dir() else []
    return names


def case(name: str) -> dict:
    import numpy as np

    import core
    from core.shapes import icosphere, twisted_bar

    sphere = icosphere(2)
    V, F = sphere.vertices, sphere.faces
    other = core.TriMesh(V * [1.2, 1.0, 0.9], F)
    options = dict(n_eigen=40, k_final=30, preset="draft")
    source = target = None
    label = name
    if name.startswith("proxy "):  # proxies of about 60 vertices: every input here is decimated
        options["working_vertices"] = 100
        name = name[len("proxy "):]
    try:
        if name.startswith("messy "):
            source = core.read_mesh(MESSY / name[len("messy "):])
            target = source
        elif name == "tiny 1e-12":
            source, target = core.TriMesh(V * 1e-12, F), core.TriMesh(other.vertices * 1e-12, F)
        elif name == "huge 1e9":
            source, target = core.TriMesh(V * 1e9, F), core.TriMesh(other.vertices * 1e9, F)
        elif name == "far from origin 1e7":
            source, target = core.TriMesh(V + 1e7, F), other
        elif name in ("nan vertex", "inf vertex"):
            bad = V.copy()
            bad[3, 1] = np.nan if name == "nan vertex" else np.inf
            source, target = core.TriMesh(bad, F), other
        elif name == "flat square":
            source = target = core.TriMesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]),
                                           np.array([[0, 1, 2], [0, 2, 3]]))
        elif name == "single triangle":
            source = target = core.TriMesh(np.eye(3), np.array([[0, 1, 2]]))
        elif name == "two disjoint spheres vs one":
            two = core.TriMesh(np.vstack([V, V + 5.0]), np.vstack([F, F + len(V)]))
            source, target = two, other
        elif name == "duplicate faces":
            source, target = core.TriMesh(V, np.vstack([F, F])), other
        elif name == "out-of-range face":
            source, target = core.TriMesh(V, np.vstack([F, [[0, 1, len(V) + 5]]])), other
        elif name == "negative face index":
            source, target = core.TriMesh(V, np.vstack([F, [[0, 1, -1]]])), other
        elif name == "empty mesh":
            source, target = core.TriMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int)), other
        elif name.startswith("options "):
            field, value = name[len("options "):].split("=")
            options[field] = eval(value)  # noqa: S307 - fixed strings of this file
            source, target = sphere, other
        elif name == "landmarks close":
            options.update(correspondence="landmarks", landmarks=np.array([[0, 0], [12, 12], [13, 13]]))
            source, target = sphere, other
        elif name.startswith("landmarks"):
            lm = {"landmarks out of range": [[0, 0], [1, 10_000]], "landmarks NaN": [[0.0, 0.0], [np.nan, 1.0]],
                  "landmarks duplicated": [[0, 0], [0, 1]], "landmarks wrong shape": [[0, 1, 2]]}[name]
            options.update(correspondence="landmarks", landmarks=np.array(lm))
            source, target = sphere, other
        elif name == "identity, same mesh":
            options["correspondence"] = "identity"
            source, target = sphere, other
        elif name == "identity, different counts":
            options["correspondence"] = "identity"
            source, target = sphere, icosphere(3)
        elif name == "tet vs surface":
            source, target = twisted_bar((6, 2, 2))[0], sphere
        elif name == "inverted winding":
            source, target = core.TriMesh(V, F[:, ::-1]), other
        elif name == "needle triangles":
            W = V.copy()
            W[:, 2] *= 1e-4
            source, target = core.TriMesh(W, F), other
        r = core.match(source, target, core.MatchOptions(**options))
    except core.VolFMapsError as exc:
        return {"case": label, "outcome": "clear error" if len(str(exc)) >= 20 else "short error",
                "message": str(exc)[:90]}
    except Exception as exc:  # noqa: BLE001 - the point is to count these
        return {"case": label, "outcome": "OTHER EXCEPTION", "message": f"{type(exc).__name__}: {exc}"[:90]}
    valid = (r.surface_map.min() >= 0 and r.surface_map.max() < r.source_surface.n_vertices
             and len(r.surface_map) == r.target_surface.n_vertices
             and (r.transferred_volume is None or np.isfinite(r.transferred_volume.vertices).all()))
    return {"case": label, "outcome": "result" if valid else "INVALID RESULT",
            "message": f"inverted tets {r.diagnostics.get('flipped_tets')}"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--timeout", type=float, default=120.0)
    args = parser.parse_args()
    rows = []
    for name in _cases():
        row = isolated(case, name, timeout=args.timeout)
        row.setdefault("case", name)
        if "error" in row:  # the child died or hung: isolated() says how
            row["outcome"] = "HANG" if "timeout" in row["error"] else "CRASH"
            row["message"] = row.pop("error")
        rows.append(row)
        print(f"{name}: {row['outcome']}", flush=True)
    print_table(rows, ["case", "outcome", "wall_s", "message"])
    counts = {k: sum(r["outcome"] == k for r in rows) for k in
              ("result", "clear error", "short error", "OTHER EXCEPTION", "INVALID RESULT", "CRASH", "HANG")}
    print(counts)
    print(f"wrote {write_results('hostile', rows, {'counts': counts, 'timeout_s': args.timeout})}")


if __name__ == "__main__":
    main()
