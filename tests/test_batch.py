"""core.batch: many pairs on a local 2-worker Dask cluster, failures reported, reruns skip what is done."""

import json

import numpy as np
import pytest

import core
from core import MatchOptions, VolFMapsError, match
from core.batch import Pair, main, read_pairs, run_pair
from core.shapes import icosphere


def _write_pairs(folder):
    sphere = icosphere(3)
    x, y, z = sphere.vertices.T
    source = core.TriMesh(sphere.vertices * np.column_stack([1.5 + 0.3 * np.tanh(3 * x), 1 + 0 * y, 0.7 + 0 * z]),
                          sphere.faces)
    target = core.TriMesh(source.vertices + np.column_stack([0 * x, 0.2 * source.vertices[:, 0] ** 2, 0 * z]),
                          sphere.faces)
    core.write_mesh(folder / "a.off", source)
    core.write_mesh(folder / "b.off", target)
    np.savetxt(folder / "lm.txt", np.array([[0, 0], [7, 7], [200, 200], [400, 400]]), fmt="%d")
    (folder / "pairs.csv").write_text(
        "name,source,target,correspondence,landmarks\n"
        "plain,a.off,b.off,identity,\n"
        "clicked,a.off,b.off,landmarks,lm.txt\n"
        "broken,no_such_mesh.off,b.off,,\n")
    return folder / "pairs.csv"


def test_batch_on_two_dask_workers(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    pairs_csv = _write_pairs(tmp_path)
    out = tmp_path / "out"
    assert main([str(pairs_csv), "--out", str(out), "--workers", "2", "--no-progress"]) == 1  # one pair failed
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["engine"], summary["workers"]) == ("dask", 2)
    status = {p["name"]: p for p in summary["pairs"]}
    assert [p["name"] for p in summary["pairs"]] == ["plain", "clicked", "broken"]
    assert status["plain"]["status"] == status["clicked"]["status"] == "ok"
    assert status["broken"]["status"] == "failed" and "no_such_mesh.off" in status["broken"]["error"]
    assert "does not exist" in status["broken"]["error"]

    # the same numbers as a direct core.match (the surface map does not depend on fTetWild's tets)
    a, b = core.read_mesh(tmp_path / "a.off"), core.read_mesh(tmp_path / "b.off")
    lm = np.loadtxt(tmp_path / "lm.txt", dtype=np.int64)
    direct = match(a, b, MatchOptions(correspondence="landmarks", landmarks=lm))
    saved = np.load(out / "clicked" / "result.npz")
    assert np.array_equal(saved["surface_map"], direct.surface_map)
    np.testing.assert_allclose(saved["C"], direct.C, atol=1e-8)
    assert saved["transferred_tets"].shape[1] == 4 and len(saved["transferred_vertices"]) > 0
    report = json.loads((out / "clicked" / "report.json").read_text())
    assert report["status"] == "ok" and report["diagnostics"]["flipped_tets"] == 0

    # a rerun skips the finished pairs and tries the failed one again
    main([str(pairs_csv), "--out", str(out), "--workers", "2", "--no-progress"])
    again = {p["name"]: p["status"] for p in json.loads((out / "summary.json").read_text())["pairs"]}
    assert again == {"plain": "skipped", "clicked": "skipped", "broken": "failed"}


def test_a_bad_pair_is_reported_not_raised(tmp_path):
    (tmp_path / "x.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    entry = run_pair(Pair("flat", str(tmp_path / "x.off"), str(tmp_path / "x.off")), str(tmp_path / "out"))
    assert entry["status"] == "failed" and len(entry["error"]) >= 20
    assert json.loads((tmp_path / "out" / "flat" / "report.json").read_text())["status"] == "failed"


@pytest.mark.parametrize("text, message", [
    ("a,b,c\n1,2,3\n", "lacks the column"),
    ("name,source,target\nx,a.off,b.off\nx,a.off,b.off\n", "used twice"),
    ("name,source,target\n../up,a.off,b.off\n", "plain file name"),
    ("name,source,target,correspondence\nx,a.off,b.off,magic\n", "correspondence must be"),
    ("name,source,target\n", "has no pairs"),
])
def test_pairs_file_errors(tmp_path, text, message):
    path = tmp_path / "pairs.csv"
    path.write_text(text)
    with pytest.raises(VolFMapsError, match=message):
        read_pairs(path)
    with pytest.raises(VolFMapsError, match="does not exist"):
        read_pairs(tmp_path / "missing.csv")


def test_jsonable_makes_reports_json_ready():
    import json

    from core.fmap import FmapEnergyWeights
    from core.jsonable import jsonable

    value = {"a": np.float32(1.5), "b": (np.arange(2), [np.int64(3)]), 3: float("nan"), "w": FmapEnergyWeights(),
             "obj": object}
    out = jsonable(value)
    assert out["a"] == 1.5 and out["b"] == [[0, 1], [3]] and out["3"] is None
    assert out["w"] == {f: getattr(FmapEnergyWeights(), f) for f in out["w"]} and len(out["w"]) >= 3
    assert isinstance(out["obj"], str)
    json.dumps(out, allow_nan=False)  # strict JSON
