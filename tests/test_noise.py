"""Sensor noise through the closed loop (studio.noise), the bandwidth designed against it, and the choice of a
design by its worst case over the box (studio.verify.pick_design); anti-windup on the rig problem."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.errors import DesignError, DimensionError
from studio.frf import frf_of_model
from studio.kernels import stack_loops
from studio.loop import closed_loop
from studio.noise import (
    bandwidth_candidates,
    design_bandwidth,
    design_estimator_bandwidth,
    finite_gramian,
    noise_gains,
    predict_tracking,
)
from studio.rig import MeasurementNoise, Rig
from studio.smc import build_controller, design_surface, surface_from_S
from studio.structure import canonical_form
from studio.verify import pick_design

NOISE = np.array([7e-5, 4e-4])  # the rig problem's sensor noise (m/s, m/s^2)


@pytest.fixture(scope="module")
def laws(quarter_car_plants):
    """Damped designs of the three laws with anti-windup (surface radius 0.85, Φ = 0.5, observer radius 0.6),
    and the estimator with the paper's dead-beat settings."""
    model, _ = quarter_car_plants
    cf = canonical_form(model.A, model.B, model.C)
    surf = design_surface(cf, radius=0.85)
    Phi = np.array([[0.5]])
    out = {k: build_controller(k, cf, surf, Phi, Ts=model.Ts, anti_windup=True,
                               **({"radius": 0.6} if k == "smc_seo" else {})) for k in ("smc", "smc_de", "smc_seo")}
    paper = surface_from_S(cf, [[0.123, 0.00058]], model.C, model.B)
    out["smc_de_paper"] = build_controller("smc_de", cf, paper, np.zeros((1, 1)), Ts=model.Ts, anti_windup=True)
    out["smc_de_leak"] = build_controller("smc_de", cf, surf, Phi, Ts=model.Ts, leak=0.999, anti_windup=True)
    return cf, surf, out


def test_finite_gramian_equals_the_sum():
    rng = np.random.default_rng(0)
    for rho in (0.5, 1.0, 1.01):
        A = rng.standard_normal((4, 4))
        A *= rho / np.max(np.abs(np.linalg.eigvals(A)))
        B = rng.standard_normal((4, 2))
        Q = B @ B.T
        for N in (0, 1, 7, 64, 333):
            W = np.zeros((4, 4))
            P = np.eye(4)
            for _ in range(N):
                W += P @ Q @ P.T
                P = A @ P
            got = finite_gramian(A, Q, N)
            assert np.max(np.abs(got - W)) <= 1e-12 * max(1.0, np.max(np.abs(W)))
    with pytest.raises(DimensionError, match="steps"):
        finite_gramian(A, Q, -1)


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
def test_noise_gains_against_monte_carlo(quarter_car_plants, laws, kind):
    """Variances of the run from rest against 400 seeded noise runs of the rig kernel (second way): the
    measured error and drive velocity in the stationary part, the drive at the last sample."""
    _, system = quarter_car_plants
    K = laws[2][kind]
    S, N = 400, 1500
    g = noise_gains(system.A, system.B, system.C, K, noise_std=NOISE, steps=N)
    cl = closed_loop(system.A, system.B, system.C, K)
    sim = Rig(noise=MeasurementNoise(std=NOISE, seed=11)).simulate(stack_loops([cl] * S), np.zeros((N, 1)),
                                                                   np.zeros((N, 2)), ts=K.Ts)
    em = sim.y_measured[:, 500:, :].reshape(-1, 2)
    du = np.diff(sim.u[:, 499:, 0], axis=1).ravel() / K.Ts
    assert np.allclose(em.std(axis=0), g.measured_error_std, rtol=0.01)
    assert np.allclose(du.std(), g.drive_velocity_std, rtol=0.01)
    assert np.allclose(sim.u[:, -1, 0].std(), g.drive_std, rtol=0.12)  # 400 samples: 3.5 % std of the estimate
    assert np.all(g.measured_error_std > NOISE)  # the loop adds to the sensor noise it is fed


def test_stationary_noise_equals_the_sensitivity_integral(quarter_car_plants, laws):
    """Second way, in the frequency domain and without the loop builder: the measured error is S_o n with
    S_o = (I - G K)⁻¹ (studio.noise module doc), so its stationary variance is (1/π) ∫ |S_o diag σ|² dθ."""
    _, system = quarter_car_plants
    for key in ("smc", "smc_de", "smc_seo", "smc_de_leak"):
        K = laws[2][key]
        g = noise_gains(system.A, system.B, system.C, K, noise_std=NOISE, steps=1000)
        f = np.linspace(1e-4, 0.5 / K.Ts, 400001)
        G = frf_of_model(system.A, system.B, system.C, None, ts=K.Ts, freqs=f)
        Kf = frf_of_model(K.Ak, K.Bk, K.Ck, K.Dk, ts=K.Ts, freqs=f) if K.nc else np.broadcast_to(K.Dk, (f.size, 1, 2))
        So = np.linalg.inv(np.eye(2)[None] - G @ Kf) * NOISE[None, None, :]
        var = 2 * K.Ts * np.trapezoid(np.sum(np.abs(So) ** 2, axis=2), f, axis=0)
        assert np.allclose(np.sqrt(var), g.stationary_measured_error_std, rtol=1e-4), key


def test_wander_of_the_unit_circle_mode(quarter_car_plants, laws):
    """The estimator's integrator meets the z = 1 zero: a closed-loop mode at 1 that the outputs do not see
    and the drive does. Its wander rate (eigenvectors) equals the growth of the drive variance (Gramian);
    the measured error stays stationary; a leak or the static law has no such mode."""
    _, system = quarter_car_plants
    K = laws[2]["smc_de"]
    g1 = noise_gains(system.A, system.B, system.C, K, noise_std=NOISE, steps=200_000)
    g2 = noise_gains(system.A, system.B, system.C, K, noise_std=NOISE, steps=400_000)
    assert g1.unit_circle_modes.size == 1 and abs(g1.unit_circle_modes[0] - 1) < 1e-9
    assert g1.wander_rate[0] > 0 and np.isinf(g1.stationary_drive_std[0])
    growth = (g2.drive_std**2 - g1.drive_std**2) / 200_000
    assert np.allclose(growth, g1.wander_rate, rtol=1e-6)
    assert np.isfinite(g1.stationary_measured_error_std).all()
    assert np.allclose(g2.measured_error_std, g1.stationary_measured_error_std, rtol=1e-9)
    for key in ("smc", "smc_de_leak"):
        # the leak λ = 0.999 moves the mode only to 1 - 5.5e-6 (the loop's gain at z = 1 is large): its
        # stationary variance is reached after some 1e6 samples
        h = noise_gains(system.A, system.B, system.C, laws[2][key], noise_std=NOISE, steps=4_000_000)
        assert h.unit_circle_modes.size == 0 and h.wander_rate[0] == 0.0 and h.spectral_radius < 1.0
        assert np.allclose(h.drive_std, h.stationary_drive_std, rtol=1e-6)
    with pytest.raises(DesignError, match="noise_std"):
        noise_gains(system.A, system.B, system.C, K, noise_std=[-1.0, 0.0], steps=10)


@pytest.fixture(scope="module")
def rig_problem():
    import dataclasses

    from studio.box import box_points
    from studio.discretize import discretize
    from studio.pipeline import design_of, drive_of, plant_of, plants_of, target_of
    from studio.problem import load_problem

    problem = load_problem(PROBLEMS / "quarter_car_rig.toml")
    # the file's settings as the paper's laws: the commanded drive fed back (no anti-windup)
    problem = dataclasses.replace(problem, controller=dataclasses.replace(problem.controller, anti_windup=False))
    sp = plant_of(problem)
    model, system = plants_of(problem, sp)
    design = design_of(problem, model)
    target = target_of(problem, system)
    drive = drive_of(problem, model, target.r)
    pts = [problem.params_model, problem.params_system] + box_points(problem.box, problem.params_model,
                                                                      kind="vertices")
    plants = [discretize(sp, pt, problem.ts) for pt in pts]
    return dict(problem=problem, sp=sp, model=model, system=system, design=design, r=np.asarray(target.r),
                u_ff=np.asarray(drive.u_ff), plants=plants)


def test_predicted_run_equals_the_sensitivity_filtered_feedforward_error(rig_problem, laws):
    """The noise-free run of predict_tracking (the kernels' linear path on studio.loop) against
    e = S_o e_ff computed by FFT from the frequency responses of plant and controller alone (second way);
    the in-band noise over the whole band [0, Nyquist] equals the total noise."""
    rp = rig_problem
    r, u_ff = rp["r"], rp["u_ff"]
    N = r.shape[0]
    plants = [rp["system"], rp["plants"][7]]
    for key in ("smc", "smc_de", "smc_seo"):
        K = laws[2][key]
        pred = predict_tracking(K, plants, u_ff, r, noise_std=None)
        Nf = 1 << 16  # the tail of the slowest mode (0.9994) decays to 1e-13 in the padding
        f = np.fft.rfftfreq(Nf, K.Ts)
        f[0] = 1e-9 / (Nf * K.Ts)
        Kf = frf_of_model(K.Ak, K.Bk, K.Ck, K.Dk, ts=K.Ts, freqs=f) if K.nc else np.broadcast_to(K.Dk, (f.size, 1, 2))
        for i, P in enumerate(plants):
            G = frf_of_model(P.A, P.B, P.C, None, ts=K.Ts, freqs=f)
            Eff = (G @ np.fft.rfft(u_ff, Nf, axis=0)[:, :, None])[:, :, 0] - np.fft.rfft(r, Nf, axis=0)
            E = (np.linalg.inv(np.eye(2)[None] - G @ Kf) @ Eff[:, :, None])[:, :, 0]
            e = np.fft.irfft(E, Nf, axis=0)[:N]
            rms = np.sqrt(np.mean(e**2, axis=0))
            assert np.allclose(pred.error_rms[i], rms, rtol=1e-8), key
            vaf = 100 * (1 - e.var(axis=0) / (r + e).var(axis=0))
            assert np.allclose(pred.vaf_noise_free[i], vaf, rtol=0, atol=1e-9)
            assert np.all(pred.band_error_rms[i] <= pred.error_rms[i] * (1 + 1e-12))
        full = predict_tracking(K, plants, u_ff, r, noise_std=NOISE, band=(0.0, 0.5 / K.Ts))
        assert np.allclose(full.band_noise_error_std, full.noise_error_std, rtol=2e-3), key


def test_predicted_vaf_with_noise_against_the_verifier(rig_problem, laws):
    """The predicted VAF with noise (expected noise variance) against the verifier's noisy runs on a rig with
    noise only: the VAF shortfalls agree within the scatter of one noise realisation."""
    import dataclasses

    from studio.verify import verify_over_box

    rp = rig_problem
    problem = rp["problem"]
    settings = dataclasses.replace(problem.verify, u_min=None, u_max=None, rate_max=None, nonlinear=None,
                                   points=("vertices",))
    ctrls = {k: laws[2][k] for k in ("smc", "smc_de", "smc_seo")}
    ver = verify_over_box(rp["sp"], ctrls, rp["u_ff"], rp["r"], ts=problem.ts, box=problem.box,
                          model_params=problem.params_model, system_params=problem.params_system, settings=settings)
    for k, K in ctrls.items():
        pred = predict_tracking(K, rp["plants"], rp["u_ff"], rp["r"], noise_std=problem.verify.noise)
        short_sim = 100 - ver.metrics[k].vaf
        short_pred = 100 - pred.vaf
        assert np.all(np.abs(short_sim - short_pred) <= 0.1 * short_pred), k
        assert np.all(pred.vaf <= pred.vaf_noise_free)


def test_unstable_candidate_is_predicted_as_the_worst_case(rig_problem):
    """The paper's dead-beat observer is unstable at corners of the box (spectral radius 1.52): the prediction
    says so instead of integrating a meaningless sensitivity, and the bandwidth design never picks it."""
    rp = rig_problem
    K = build_controller("smc_seo", rp["design"].canonical, rp["design"].surface, np.zeros((1, 1)),
                         Ts=rp["problem"].ts, anti_windup=True)
    pred = predict_tracking(K, rp["plants"], rp["u_ff"], rp["r"], noise_std=NOISE)
    bad = pred.spectral_radius > 1.0 + 1e-9
    assert bad.any() and np.all(np.isneginf(pred.vaf[bad])) and np.all(np.isfinite(pred.vaf[~bad]))
    bd = design_bandwidth([K, rp["design"].controllers["smc"]], rp["plants"], rp["u_ff"], rp["r"], noise_std=NOISE)
    assert bd.index == 1 and not bd.within_limits[0] and np.isinf(bd.excess[0])


def test_bandwidth_design_trades_noise_against_rejection(rig_problem, laws):
    """More sensor noise makes the design choose a slower law (larger Φ) for the estimator (21)-(22); without
    noise the fastest. The choice follows its stated rule. (On a slow surface, radius 0.85: on the file's
    radius 0.3 even the noise-free worst case over the box prefers Φ = 0.85, for the margin at the corners.)"""
    rp = rig_problem
    cf, surf = rp["design"].canonical, laws[1]
    plants = rp["plants"][:2] + rp["plants"][2::4]
    lim = dict(u_min=rp["problem"].verify.u_min, u_max=rp["problem"].verify.u_max)
    chosen = {}
    for scale in (0.0, 1.0, 10.0):
        bd = design_estimator_bandwidth(cf, surf, plants, rp["u_ff"], rp["r"], Ts=rp["problem"].ts,
                                        noise_std=scale * NOISE, leaks=(1.0, 0.999), **lim)
        chosen[scale] = bd.labels[bd.index]["Phi"]
        score = bd.worst_vaf.min(axis=1)
        pool = np.flatnonzero(bd.within_limits) if bd.within_limits.any() else np.arange(len(score))
        assert score[bd.index] >= score[pool].max() - 0.002
        assert all(K.anti_windup for K in bd.candidates)
        rows = bd.table()
        assert sum(r["chosen"] for r in rows) == 1 and len(rows) == len(bd.candidates)
    assert chosen[0.0] == 0.0
    assert chosen[0.0] <= chosen[1.0] <= chosen[10.0] and chosen[10.0] > chosen[0.0]


def test_bandwidth_candidates_and_bad_input(rig_problem):
    rp = rig_problem
    cf, surf = rp["design"].canonical, rp["design"].surface
    ctrls, labels = bandwidth_candidates("smc_seo", cf, surf, Ts=0.005, phis=(0.0, 0.5), observer_radii=(0.3, 0.9))
    assert len(ctrls) == 4 and {lab["observer_radius"] for lab in labels} == {0.3, 0.9}
    L = ctrls[0].L
    given, lab = bandwidth_candidates("smc_seo", cf, surf, Ts=0.005, phis=(0.2,), L=L)
    assert len(given) == 1 and np.array_equal(given[0].L, L) and np.array_equal(given[0].Baw, L)
    two = (surf, design_surface(cf, radius=0.7))
    many, labs = bandwidth_candidates("smc", cf, two, Ts=0.005, phis=(0.0, 0.5))
    assert len(many) == 4 and [lab["surface"] for lab in labs] == [0, 0, 1, 1]
    assert np.allclose([lab["surface_radius"] for lab in labs], [0.3, 0.3, 0.7, 0.7], atol=1e-6)
    bd = design_bandwidth(many, rp["plants"][:6], rp["u_ff"], rp["r"], noise_std=NOISE, rate_max=[2.0], labels=labs)
    assert bd.ranking[0] == bd.index and sorted(bd.ranking) == list(range(4))
    short = bd.shortlist(1)
    score = bd.worst_vaf.min(axis=1)
    assert short[0] == bd.index and int(np.argmax(score)) in short and len(short) <= 2
    with pytest.raises(DesignError, match="kind"):
        bandwidth_candidates("pid", cf, surf, Ts=0.005)
    with pytest.raises(DesignError, match="candidate"):
        design_bandwidth([], rp["plants"], rp["u_ff"], rp["r"], noise_std=NOISE)
    with pytest.raises(DimensionError, match="labels"):
        design_bandwidth(ctrls, rp["plants"][:1], rp["u_ff"], rp["r"], noise_std=NOISE, labels=[{}])
    with pytest.raises(DimensionError, match="expected"):
        predict_tracking(ctrls[0], rp["plants"][:1], rp["u_ff"][:, [0, 0]], rp["r"])


# ------------------------------------------------------------------------------------------ pick_design


def test_pick_design_ranks_and_certifies_lazily():
    cands = {k: object() for k in "abcde"}
    worst = {"a": ([99.99, 99.99], 1.3), "b": ([99.9, 99.8], 1.0), "c": ([99.9, 99.7], 0.99),
             "d": ([99.6, 99.55], 0.98), "e": ([99.0, 98.0], 0.9)}

    def worst_case(ctrls):
        assert set(ctrls) == set(cands)
        return {k: {"vaf": v, "spectral_radius": rho} for k, (v, rho) in worst.items()}

    calls = []

    def certified(name, K):
        calls.append(name)
        return name in ("c", "d", "a")

    choice = pick_design(cands, worst_case, certified=certified)
    assert choice.name == "c" and choice.controller is cands["c"] and calls == ["b", "c"]  # "a" grows: never tried
    assert choice.table[1]["worst"]["spectral_radius"] == 0.99 and choice.table[1]["certified"] is True
    names = [r["name"] for r in choice.table]
    assert names == ["b", "c", "d", "e", "a"] and choice.table[-1]["growing"]
    assert [r["meets_goal"] for r in choice.table] == [True, True, True, False, False]
    # among those reaching the goal, the ones keeping the nominal tracking first; a candidate that misses the
    # goal somewhere in the box ("e") never wins by its nominal figure
    nominal = {"a": [99.9, 99.9], "b": [99.9, 99.9], "c": [99.0, 99.0], "d": [99.9, 99.9], "e": [99.99, 99.99]}
    ch2 = pick_design(cands, worst_case, certified={"c": True, "d": True}, nominal=nominal, nominal_floor=[99.5, 99.5])
    assert ch2.name == "d" and [r["name"] for r in ch2.table] == ["b", "d", "c", "e", "a"]
    assert pick_design(cands, worst_case).name == "b"  # no certificate required
    none = pick_design(cands, worst_case, certified=lambda n, K: False)
    assert none.name is None and "none qualified" in none.rule
    with pytest.raises(DimensionError):
        pick_design({}, worst_case)


def test_anti_windup_and_bandwidth_on_the_rig_problem(rig_problem):
    """The issue on problems/quarter_car_rig.toml: without anti-windup the estimator winds up under noise and
    the velocity limit and the drive reaches the stroke; fed the applied drive it stays inside, and with the
    bandwidth designed from the noise every law meets 99.5 % in the worst case over the box."""
    import dataclasses

    from studio.verify import verify_over_box, worst_case_evaluator

    rp = rig_problem
    problem = rp["problem"]
    st = dataclasses.replace(problem.verify, points=("vertices",))  # the model, the system and the 32 corners
    de = rp["design"].controllers["smc_de"]
    ver = verify_over_box(rp["sp"], {"paper": de, "aw": dataclasses.replace(de, Baw=np.array([[-1.0], [0.0]]))},
                          rp["u_ff"], rp["r"], ts=problem.ts, box=problem.box, model_params=problem.params_model,
                          system_params=problem.params_system, settings=st)
    assert ver.worst("paper")["drive_peak"][0] >= st.u_max[0] - 1e-12
    assert ver.worst("aw")["drive_peak"][0] < st.u_max[0]
    assert min(ver.worst("aw")["vaf"]) > min(ver.worst("paper")["vaf"]) + 50
    evaluate = worst_case_evaluator(rp["sp"], rp["u_ff"], rp["r"], ts=problem.ts, box=problem.box,
                                    model_params=problem.params_model, system_params=problem.params_system,
                                    settings=st)
    cf, surf = rp["design"].canonical, rp["design"].surface
    for kind in ("smc", "smc_de", "smc_seo"):
        ctrls, labels = bandwidth_candidates(kind, cf, surf, Ts=problem.ts, leaks=(1.0,))
        bd = design_bandwidth(ctrls, rp["plants"], rp["u_ff"], rp["r"], noise_std=st.noise, u_min=st.u_min,
                              u_max=st.u_max, rate_max=st.rate_max)
        choice = pick_design({"designed": bd.controller}, evaluate)
        row = choice.table[0]
        assert choice.name == "designed" and row["meets_goal"], (kind, row)
