"""The whole pipeline on the paper's quarter car, through the CLI, with results.json checked."""

import json

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.cli import main
from studio.discretize import DiscretePlant
from studio.io.csv import write_csv
from studio.loop import closed_loop_matrix
from studio.pipeline import run
from studio.problem import load_problem
from studio.smc import Controller


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("qc")
    code = main(["run", str(PROBLEMS / "quarter_car_paper.toml"), "--out", str(out)])
    assert code == 0
    return out, json.loads((out / "results.json").read_text())


def test_results_schema(paper_run):
    out, res = paper_run
    assert res["problem"] == "quarter_car_paper"
    assert res["outputs"] == ["body_velocity", "body_acceleration"]
    assert res["ts"] == 0.005
    assert res["target"]["source"] == "iso8608" and res["target"]["samples"] == 4000
    assert set(res["controllers"]) == {"ff", "smc", "smc_de", "smc_seo"}
    for kind, c in res["controllers"].items():
        assert len(c["vaf"]) == 2 and len(c["rms_error"]) == 2
        assert np.isfinite(c["rms_drive"]) and np.isfinite(c["spectral_radius"])
        assert (c["lti"] == {}) == (kind == "ff")
        assert (out / res["figures"][kind]).stat().st_size > 10_000
    d = res["design"]
    assert np.shape(d["S"]) == (1, 2) and np.shape(d["Phi"]) == (1, 1) and np.shape(d["L"]) == (2, 1)
    assert d["invariant_zeros"] == [[pytest.approx(1.0, abs=1e-9), pytest.approx(0.0, abs=1e-12)]]


def test_paper_claims_hold(paper_run):
    """All three SMC beat feed-forward on both outputs; (22) and (23)-(24) reach the paper's 99.6 % on acceleration."""
    _, res = paper_run
    c = res["controllers"]
    for kind in ("smc", "smc_de", "smc_seo"):
        for j in range(2):
            assert c[kind]["vaf"][j] > c["ff"]["vaf"][j]
    for kind in ("smc_de", "smc_seo"):
        assert c[kind]["vaf"][1] >= 99.6


def test_lti_in_results_rebuilds_the_reported_loop(paper_run):
    """Second way: the controller stored in results.json, closed around the system, has the reported radius."""
    _, res = paper_run
    problem = load_problem(PROBLEMS / "quarter_car_paper.toml")
    from studio.pipeline import plant_of, plants_of

    _, system = plants_of(problem, plant_of(problem))
    for kind in ("smc", "smc_de", "smc_seo"):
        lti = {k: np.array(v, dtype=float) for k, v in res["controllers"][kind]["lti"].items()}
        nc = lti["D"].shape[0] * 0 + (lti["A"].shape[0] if lti["A"].size else 0)
        ctrl = Controller(kind=kind, Ak=lti["A"].reshape(nc, nc), Bk=lti["B"].reshape(nc, 2),
                          Ck=lti["C"].reshape(1, nc), Dk=lti["D"], Ts=0.005, S=np.array(res["design"]["S"]),
                          Phi=np.array(res["design"]["Phi"]))
        rho = np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(system.A, system.B, system.C, ctrl))))
        assert rho == pytest.approx(res["controllers"][kind]["spectral_radius"], rel=1e-9)


def test_measured_target_csv_gives_same_result(tmp_path, paper_run):
    _, res = paper_run
    problem = load_problem(PROBLEMS / "quarter_car_paper.toml")
    r0 = run(problem)
    p = tmp_path / "road.csv"
    write_csv(p, r0.target.t, r0.target.r, columns=problem.outputs)
    r1 = run(problem, target_file=p)
    assert r1.target.info["source"] == "file"
    for kind in r0.metrics:
        assert np.allclose(r1.metrics[kind]["vaf"], res["controllers"][kind]["vaf"], rtol=1e-9)


def test_matrix_form_equals_builder():
    a = run(load_problem(PROBLEMS / "quarter_car_paper.toml"))
    b = run(load_problem(PROBLEMS / "quarter_car_matrices.toml"))
    for P, Q in ((a.model, b.model), (a.system, b.system)):
        assert isinstance(P, DiscretePlant)
        for k in "ABC":
            assert np.allclose(getattr(P, k), getattr(Q, k), rtol=1e-13, atol=1e-15)
    # the paper's S, given directly: its sliding eigenvalues, derived a second way from the equivalent
    # control on sigma = S C x = 0: x+ = (I - B (S C B)^-1 S C) A x has the sliding eigenvalues and m zeros
    S, M = np.asarray(b.design.surface.S), b.model
    P = np.eye(M.n) - M.B @ np.linalg.solve(S @ M.C @ M.B, S @ M.C)
    lam = np.linalg.eigvals(P @ M.A)
    lam = np.delete(lam, np.argsort(np.abs(lam))[: M.m])  # drop the m eigenvalues at 0
    np.testing.assert_allclose(np.sort_complex(lam), np.sort_complex(b.design.surface.eigenvalues), atol=1e-9)
    assert b.design.surface.movable.size == 1 and 0.3 < abs(b.design.surface.movable[0]) < 0.33
    assert b.metrics["smc_de"]["vaf"][1] >= 99.6
