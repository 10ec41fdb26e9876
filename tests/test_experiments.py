"""The experiments command and the sanity checks issue 5 asks to hold."""

import json
import math

import numpy as np
import pytest
from conftest import DATA, data_file

from core import TetMesh, read_mesh
from core import experiments as E
from core.pipeline import AUTOMATIC_ORIENTATION_WEIGHT
from core.shapes import twisted_bar


def _orthogonality_in_transported_inner_product(a: TetMesh, b: TetMesh) -> float:
    """Full bases: C = Phi_B^+ Phi_A is orthogonal in the inner product Phi_B^T A_A Phi_B."""
    import scipy.linalg as la

    from core import laplacian

    def full(mesh):
        S, M = laplacian(mesh)
        _, V = la.eigh(S.toarray(), M.toarray())
        return V, M

    Va, Ma = full(a)
    Vb, Mb = full(b)
    C = Vb.T @ (Mb @ Va)  # ground truth (identity correspondence) in the B-mass projection
    G = Vb.T @ (Ma @ Vb)  # the source's inner product expressed in B's basis
    return float(np.abs(C.T @ G @ C - np.eye(a.n_vertices)).max())


def test_ground_truth_map_is_orthogonal_to_machine_precision_generated():
    rest, bent = twisted_bar((6, 2, 2), twist=0.8, bend=0.5)
    assert _orthogonality_in_transported_inner_product(rest, bent) < 1e-10


def test_ground_truth_map_is_orthogonal_to_machine_precision_prism_ball():
    a = read_mesh(data_file("volumetric/expansion_cones/prism_ball.domain.mesh"))
    b = read_mesh(data_file("volumetric/expansion_cones/prism_ball.codomain.mesh"))
    assert _orthogonality_in_transported_inner_product(a, b) < 1e-9


@pytest.mark.slow
def test_flips_decrease_as_the_basis_grows_on_cactus():
    data_file("volumetric/cactus/cactusA.mesh")
    rows = E.fig13(DATA / "volumetric" / "cactus", quick=False)["rows"]
    for basis in ("LBO", "CMH"):
        sel = {r["k"]: r for r in rows if r["basis"] == basis}
        for key in ("transfer_flips_%", "extrapolation_flips_%"):
            assert sel[250][key] < sel[25][key] < sel[10][key]
            assert sel[250][key] < 0.1
        errors = [sel[k]["transfer_mean_error"] for k in sorted(sel)]
        assert all(x > y for x, y in zip(errors, errors[1:]))


def test_trace_reconstruction_errors_lie_in_unit_interval_and_decrease_with_k():
    data_file("volumetric/cactus/cactusA.mesh")
    rows = E.fig12(DATA / "volumetric" / "cactus", quick=True)["rows"]
    for r in rows:
        e = np.array(r["errors"])
        assert e.min() >= -1e-12 and e.max() <= 1 + 1e-12
    # the same surface eigenfunctions are reconstructed better from more traces
    first = [r["first10_mean"] for r in sorted(rows, key=lambda r: r["k"])]
    assert len(first) >= 2 and all(a > b for a, b in zip(first, first[1:]))
    assert 0 < first[-1] < 0.5


def test_quick_report_regenerates_with_finite_numbers(tmp_path):
    if not (DATA / "volumetric").is_dir() or not (DATA / "surface" / "faust").is_dir():
        pytest.skip(f"shared data not found at {DATA}")
    pytest.importorskip("matplotlib")
    assert E.main(["all", "--quick", "--data", str(DATA), "--out", str(tmp_path)]) == 0
    report = (tmp_path / "REPORT.md").read_text()
    for name in E.EXPERIMENTS:
        assert (tmp_path / f"{name}.png").stat().st_size > 1000, name
        result = json.loads((tmp_path / f"{name}.json").read_text())
        assert result["rows"], name
        for row in result["rows"]:
            for v in row.values():
                if isinstance(v, float):
                    assert math.isfinite(v), (name, row)
        assert f"({name}.png)" in report


def test_paper_settings_are_sec_h_and_the_defaults_are_the_product():
    """The paper's claim that the volume beats the surface was retired (issue 15; docs/matching.md): the
    defaults take the surface evidence, and paper() keeps the supplementary's Sec. H settings exactly."""
    from core import MatchOptions

    paper = MatchOptions.paper()
    assert (paper.space, paper.k_init, paper.k_final, paper.zoomout_step, paper.n_eigen) == ("volume", 20, 120, 5, 200)
    assert (paper.orientation_weight, paper.retry_mirrored, paper.placement, paper.untangle) == (0.0, False, "alg1",
                                                                                                 False)
    assert paper.working_vertices is None  # the paper matches at full resolution
    assert MatchOptions().working_vertices == 8000
    product = MatchOptions().validated()
    assert (product.space, product.k_init, product.orientation_weight) == ("surface", 40, AUTOMATIC_ORIENTATION_WEIGHT)
    assert product.retry_mirrored and product.untangle
    with_landmarks = MatchOptions(correspondence="landmarks", landmarks=[[0, 0], [1, 1]]).validated()
    assert (with_landmarks.k_init, with_landmarks.orientation_weight) == (20, 0.0)


def test_a_user_folder_without_faust_still_runs_quick(tmp_path):
    """Quick mode takes the first pair found, so a folder holding only FAUST_r-style pairs works."""
    faust_r = data_file("surface/faust_r/tr_reg_080.off").parent
    (tmp_path / "surface").mkdir()
    (tmp_path / "surface" / "faust_r").symlink_to(faust_r, target_is_directory=True)
    pairs = E.surface_pairs(tmp_path, quick=True)
    assert [p["name"] for p in pairs] == ["FAUST_r 080->084"]
    assert len(E.surface_pairs(DATA, quick=True)) == 1


def test_truth_helpers_sample_known_vertices_and_pair_landmarks_with_their_truth():
    """On a sphere whose truth is known on every other vertex: the sample and the landmarks stay on it."""
    from core.shapes import fibonacci_sphere

    target = fibonacci_sphere(400)
    covered = np.arange(0, target.n_vertices, 2)
    gt = np.full(target.n_vertices, -1)
    gt[covered] = target.n_vertices - 1 - covered
    pair = {"target": target, "covered": covered, "gt": gt}
    sample = E.truth_sample(pair, n=50)
    assert np.isin(sample, covered).all() and 50 <= len(sample) <= 60
    landmarks = E.truth_landmarks(pair, n=6)
    assert landmarks.shape == (6, 2) and np.isin(landmarks[:, 1], covered).all()
    assert np.array_equal(landmarks[:, 0], gt[landmarks[:, 1]])
    spread = np.linalg.norm(target.vertices[landmarks[0, 1]] - target.vertices[landmarks[1, 1]])
    assert spread > 0.5 * np.ptp(target.vertices[:, 0])  # farthest points: the second is far from the first
