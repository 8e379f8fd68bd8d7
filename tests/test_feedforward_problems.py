"""The NMP and limited-drive rigs end to end through ``studio run`` (problems/two_mass_shaker_nmp.toml,
problems/quarter_car_limited.toml), with the feed-forward report in results.json checked a second way."""

import json

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.cli import main
from studio.errors import ProblemError
from studio.io.csv import read_csv
from studio.problem import load_problem


def _run(tmp_path_factory, name):
    out = tmp_path_factory.mktemp(name)
    assert main(["run", str(PROBLEMS / f"{name}.toml"), "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def nmp_run(tmp_path_factory):
    return _run(tmp_path_factory, "two_mass_shaker_nmp")


@pytest.fixture(scope="module")
def limited_run(tmp_path_factory):
    return _run(tmp_path_factory, "quarter_car_limited")


def test_nmp_rig_stable_inversion(nmp_run):
    _, res = nmp_run
    ff = res["feedforward"]
    assert ff["method"] == "stable_inversion"
    unstable = [z for z in ff["zeros"] if z["class"] == "unstable"]
    assert len(unstable) == 1 and unstable[0]["re"] < -1.0  # the sampling zero of relative degree 3
    s = ff["solver"]
    assert s["lead_in_sufficient"] and s["target_quiet_lead_in"] >= s["lead_in_samples"] > 0
    assert max(ff["residual"]["relative"]) < 1e-8  # exact tracking of the model
    # second way: the model's residual is far below the model error seen on the system
    assert 50.0 < res["controllers"]["ff"]["vaf"][0] < 99.99
    assert set(res["controllers"]) == {"ff"}


def test_nmp_target_file_matches_generator():
    import importlib.util

    spec = importlib.util.spec_from_file_location("mk", PROBLEMS / "make_shaker_target.py")
    mk = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mk)
    _, r, _ = read_csv(PROBLEMS / "two_mass_shaker_target.csv", ["table_displacement"], ts=0.005)
    assert np.allclose(r[:, 0], mk.shaker_target(), rtol=1e-8, atol=1e-15)


def test_limited_rig_respects_limits(limited_run):
    _, res = limited_run
    ff = res["feedforward"]
    assert ff["method"] == "constrained_qp"
    lim = ff["limits"]
    spec = load_problem(PROBLEMS / "quarter_car_limited.toml").feedforward.limits.as_mapping()
    for key in ("displacement", "velocity", "acceleration"):
        assert lim["active"][key]["bound"] == pytest.approx(spec[key])
        assert lim["violation"][key] <= 1e-12
        assert lim["active"][key]["peak_fraction"][0] <= 1 + 1e-12
    assert ff["drive"]["peak"][0] <= spec["displacement"][0] * (1 + 1e-12)
    assert lim["cost_constrained"] > lim["cost_unconstrained"] > 0
    assert all(c < 0.1 for c in lim["residual_relative_constrained"])
    # the whole-horizon interior point, accepted on its own convergence test and on the NumPy re-check
    s = ff["solver"]
    assert s["qp_solver"] == "riccati_ipm" and s["status"] == "converged" and s["iterations"] < 60
    assert s["check"]["stationarity_relative"] <= 1e-6 and s["check"]["duality_gap_relative"] <= 1e-8
    assert s["check"]["cost_mismatch_relative"] <= 1e-8 and s["check"]["multipliers_nonnegative"]
    assert all(v <= 1e-12 for v in s["violation_before_repair"].values()) and s["repair_max_change"] <= 1e-12
    assert set(res["controllers"]) == {"ff", "smc", "smc_de", "smc_seo"}


def test_limited_rig_optimum_against_windowed_qp(limited_run):
    # second way on the rig's own target: the windowed CasADi Opti('conic') QP (OSQP) reaches no lower cost
    # than the whole-horizon optimum in results.json, and at most 1 % more (the windows are not quite optimal)
    from studio import pipeline
    from studio.feedforward import feedforward

    _, res = limited_run
    problem = load_problem(PROBLEMS / "quarter_car_limited.toml")
    model, system = pipeline.plants_of(problem, pipeline.plant_of(problem))
    r = pipeline.target_of(problem, system).r
    spec = problem.feedforward
    lim = dict(spec.limits.as_mapping(), qp_solver="osqp")
    win = feedforward(model, r, reg=spec.reg, reg_rate=spec.reg_rate, limits=lim)
    assert win.report.solver["windows"] > 1
    J = res["feedforward"]["cost"]
    assert J * (1 - 1e-9) <= win.report.cost <= J * 1.01


def test_unknown_limit_key_rejected_at_load(tmp_path):
    text = (PROBLEMS / "quarter_car_limited.toml").read_text().replace("velocity = 0.5", "stroke = 0.5")
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ProblemError, match="feedforward.limits"):
        load_problem(p)


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_auto_drive_of_the_nmp_shaker_is_playable(noise):
    """The shaker system driven by a known broadband force (1-95 Hz, 50 N RMS) makes the target (with 1 %
    sensor noise in the second case): the drive `auto` chooses stays within a small factor of that force, and
    where the exact inverse would inflate the drive it plays regularised LQ tracking and says why."""
    from studio.feedforward import INFLATION_PEAK, INFLATION_RMS, feedforward
    from studio.lti import lsim
    from studio.pipeline import plant_of, plants_of

    problem = load_problem(PROBLEMS / "two_mass_shaker_nmp.toml")
    model, system = plants_of(problem, plant_of(problem))
    rng = np.random.default_rng(1)
    N, ts = 4000, problem.ts
    F = np.fft.rfft(rng.standard_normal(N))
    f = np.fft.rfftfreq(N, ts)
    F[(f < 1.0) | (f > 95.0)] = 0.0
    force = np.fft.irfft(F, N)
    force *= 50.0 / np.sqrt(np.mean(force**2))
    w = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 200))
    force[:200] *= w
    force[-200:] *= w[::-1]
    r, _ = lsim(system.A, system.B, system.C, system.D, force[:, None])
    r = r + noise * np.std(r) * rng.standard_normal(r.shape)
    drive = feedforward(model, r)
    u = np.asarray(drive.u_ff)[:, 0]
    assert np.sqrt(np.mean(u**2)) <= 2.0 * 50.0 and np.abs(u).max() <= 2.0 * np.abs(force).max()
    infl = drive.report.stable_inversion_drive_over_lq
    if drive.method == "lq_tracking":
        assert infl["rms"] > INFLATION_RMS or infl["peak"] > INFLATION_PEAK
        assert "would ask for" in drive.report.method_reason
    else:
        assert infl["rms"] <= INFLATION_RMS and infl["peak"] <= INFLATION_PEAK
    assert 0.0 <= drive.report.drive.power_above_band[0] <= 1.0
