"""Batched closed-loop simulation (studio.kernels, studio.rig, studio.verify) against step-by-step references."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import PROBLEMS

from studio.box import box_points
from studio.errors import DimensionError, ProblemError
from studio.kernels import compile_casadi, simulate_loops, simulate_lti, stack_loops
from studio.loop import closed_loop
from studio.problem import VerifySpec
from studio.rig import ActuatorLimits, MeasurementNoise, NonlinearTerms, Rig, rig_from_settings, zoh_gamma
from studio.smc import Controller
from studio.verify import loops_at_points

RTOL = 1e-12


def _stable(rng, n, radius):
    A = rng.standard_normal((n, n))
    return A * radius / np.max(np.abs(np.linalg.eigvals(A)))


def _rel_err(a, b):
    """max |a - b| / max |b| per sample (axis 0), then the worst sample."""
    num = np.abs(a - b).reshape(a.shape[0], -1).max(axis=1)
    den = np.abs(b).reshape(b.shape[0], -1).max(axis=1)
    return float(np.max(num / den))


def _reference_lti(A, B, C, D, w, x0):
    S = A.shape[0]
    N = w.shape[-2]
    y = np.empty((S, N, C.shape[1]))
    for s in range(S):
        ws = w[s] if w.ndim == 3 else w
        x = x0[s].copy()
        for k in range(N):
            y[s, k] = C[s] @ x + D[s] @ ws[k]
            x = A[s] @ x + B[s] @ ws[k]
    return y


@pytest.mark.parametrize("per_sample", [False, True])
def test_lti_equals_step_by_step_reference(per_sample):
    rng = np.random.default_rng(0)
    S, nx, nw, ny, N = 7, 5, 3, 2, 400
    A = np.stack([_stable(rng, nx, rng.uniform(0.5, 0.99)) for _ in range(S)])
    B = rng.standard_normal((S, nx, nw))
    C = rng.standard_normal((S, ny, nx))
    D = rng.standard_normal((S, ny, nw))
    w = rng.standard_normal((S, N, nw) if per_sample else (N, nw))
    x0 = rng.standard_normal((S, nx))
    y = simulate_lti(A, B, C, D, w, x0=x0)
    assert y.shape == (S, N, ny)
    assert _rel_err(y, _reference_lti(A, B, C, D, w, x0)) < RTOL


def test_lti_shares_unstacked_matrices():
    rng = np.random.default_rng(1)
    A = _stable(rng, 3, 0.9)
    B, C, D = rng.standard_normal((3, 1)), rng.standard_normal((2, 3)), np.zeros((2, 1))
    w = rng.standard_normal((4, 50, 1))  # four samples, one system
    y = simulate_lti(A, B, C, D, w)
    ref = _reference_lti(*(np.broadcast_to(M, (4,) + M.shape) for M in (A, B, C, D)), w, np.zeros((4, 3)))
    assert _rel_err(y, ref) < RTOL


# ----------------------------------------------------------------------------------------- rig loops
def _random_loops(rng, S, n=4, m=1, p=2, nc=2):
    """Random stable plants and dynamic controllers: (plants, controllers) with a stable closed loop."""
    plants, ctrls = [], []
    while len(plants) < S:
        A = _stable(rng, n, 0.9)
        B = rng.standard_normal((n, m))
        C = rng.standard_normal((p, n))
        ctrl = Controller(kind="smc_de", Ak=_stable(rng, nc, 0.5), Bk=0.2 * rng.standard_normal((nc, p)),
                          Ck=0.2 * rng.standard_normal((m, nc)), Dk=0.1 * rng.standard_normal((m, p)),
                          Ts=0.01, S=np.zeros((m, p)), Phi=np.zeros((m, m)))
        if closed_loop(A, B, C, ctrl).spectral_radius() < 0.97:
            plants.append((A, B, C))
            ctrls.append(ctrl)
    return plants, ctrls


def _reference_rig(plant, ctrl, u_ff, r, *, lo, hi, rate_step, noise=None, f=None, g=None, Gamma=None):
    """Plant and controller stepped separately (not through the closed-loop matrices)."""
    A, B, C = plant
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    x = np.zeros(n)
    xc = np.zeros(ctrl.Ak.shape[0])
    u_prev = np.zeros(m)
    N = u_ff.shape[0]
    Y = np.empty((N, p))
    U = np.empty((N, m))
    for k in range(N):
        y = C @ x + (g(x) if g is not None else 0.0)
        e = y + (noise[k] if noise is not None else 0.0) - r[k]
        v = u_cmd = u_ff[k] + ctrl.Ck @ xc + ctrl.Dk @ e
        if rate_step is not None:
            v = np.clip(v, u_prev - rate_step, u_prev + rate_step)
        u = np.clip(v, lo, hi)
        Y[k], U[k] = y, u
        x_next = A @ x + B @ u
        if f is not None:
            x_next = x_next + Gamma @ f(x, u)
        xc_next = ctrl.Ak @ xc + ctrl.Bk @ e
        if getattr(ctrl, "Baw", None) is not None:
            xc_next = xc_next + ctrl.Baw @ (u - u_cmd)  # anti-windup: the controller is fed the drive applied
        x, xc, u_prev = x_next, xc_next, u
    return Y, U


def test_rig_loop_with_saturation_rate_limit_and_noise_equals_reference():
    rng = np.random.default_rng(2)
    S, N, ts = 6, 600, 0.01
    plants, ctrls = _random_loops(rng, S)
    stack = stack_loops([closed_loop(*pl, c) for pl, c in zip(plants, ctrls)])
    scale = np.array([0.2, 0.3, 3.0, 4.0, 0.25, 5.0])  # samples 2, 3, 5 hit the limits
    u_ff = scale[:, None, None] * rng.standard_normal((S, N, 1))
    r = rng.standard_normal((N, 2))
    limits = ActuatorLimits(u_min=[-2.0], u_max=[2.0], rate_max=[300.0])
    noise = MeasurementNoise(std=[0.05, 0.1], seed=7)
    sim = Rig(limits=limits, noise=noise).simulate(stack, u_ff, r, ts=ts)
    nz = noise.draw(S, N)
    for s in range(S):
        Y, U = _reference_rig(plants[s], ctrls[s], u_ff[s], r, lo=-2.0, hi=2.0, rate_step=3.0, noise=nz[s])
        assert np.max(np.abs(sim.y[s] - Y)) <= RTOL * np.max(np.abs(Y))
        assert np.max(np.abs(sim.u[s] - U)) <= RTOL * np.max(np.abs(U))
    # the kernel takes arrays: the rig value's translation is exactly these arrays
    direct = simulate_loops(stack, u_ff, r, ts=ts, u_min=[-2.0], u_max=[2.0], rate_max=[300.0], noise=nz)
    np.testing.assert_array_equal(direct.y, sim.y)
    np.testing.assert_array_equal(direct.u, sim.u)
    assert np.all(sim.limited[[2, 3, 5]] > 0)
    assert np.all(sim.limited[[0, 1, 4]] == 0)
    np.testing.assert_array_equal(sim.y_measured, sim.y + nz)
    # where no limit acted and without noise, the rig path equals the fast linear path
    lin = simulate_loops(stack, u_ff, r, ts=ts)
    rig = Rig(limits=limits).simulate(stack, u_ff, r, ts=ts)
    for s in (0, 1, 4):
        assert np.max(np.abs(rig.y[s] - lin.y[s])) <= RTOL * np.max(np.abs(lin.y[s]))
    # a sample's noise does not depend on the other samples
    np.testing.assert_array_equal(noise.draw(2, N, first_sample=4)[1], nz[5])


def test_rig_loop_with_anti_windup_equals_reference():
    """Controllers with an anti-windup input Baw (methods.md §9): the kernel feeds the drive deficit
    Δ = u_applied - u_cmd into the controller states through ClosedLoop.Baw = [0; Baw], exactly as the
    plant and controller stepped separately; loops with and without Baw stacked together."""
    import dataclasses

    rng = np.random.default_rng(21)
    S, N, ts = 6, 600, 0.01
    plants, ctrls = _random_loops(rng, S)
    ctrls = [dataclasses.replace(c, Baw=rng.standard_normal((c.nc, 1))) if s % 3 else c
             for s, c in enumerate(ctrls)]
    loops = [closed_loop(*pl, c) for pl, c in zip(plants, ctrls)]
    assert loops[0].Baw is None and np.array_equal(loops[1].Baw[4:], ctrls[1].Baw) and not loops[1].Baw[:4].any()
    stack = stack_loops(loops)
    assert stack.Baw.shape == (S, 6, 1) and not stack.Baw[0].any()
    u_ff = 3.0 * rng.standard_normal((S, N, 1))
    r = rng.standard_normal((N, 2))
    limits = ActuatorLimits(u_min=[-2.0], u_max=[2.0], rate_max=[300.0])
    noise = MeasurementNoise(std=[0.05, 0.1], seed=3)
    sim = Rig(limits=limits, noise=noise).simulate(stack, u_ff, r, ts=ts)
    nz = noise.draw(S, N)
    assert np.all(sim.limited > 50)
    for s in range(S):
        Y, U = _reference_rig(plants[s], ctrls[s], u_ff[s], r, lo=-2.0, hi=2.0, rate_step=3.0, noise=nz[s])
        assert np.max(np.abs(sim.y[s] - Y)) <= RTOL * np.max(np.abs(Y))
        assert np.max(np.abs(sim.u[s] - U)) <= RTOL * np.max(np.abs(U))
    # the anti-windup input changes the limited runs (the test would pass if Baw were ignored otherwise)
    plain = Rig(limits=limits, noise=noise).simulate(stack_loops([closed_loop(*pl, dataclasses.replace(c, Baw=None))
                                                             for pl, c in zip(plants, ctrls)]), u_ff, r, ts=ts)
    assert np.max(np.abs(plain.u[1] - sim.u[1])) > 1e-3
    np.testing.assert_array_equal(plain.u[0], sim.u[0])
    with pytest.raises(DimensionError, match="Baw"):
        dataclasses.replace(stack, Baw=np.zeros((S, 6, 2)))


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
def test_rig_problem_laws_with_anti_windup_equal_reference(kind):
    """The three laws with anti-windup on the full rig of the rig problem (noise, stroke and velocity limits,
    progressive spring), its target and drive scaled by 2.5 so that both limits act, at the system and a box
    corner, against the plant and controller stepped by hand, to 1e-12. Designs with a damped loop (surface
    radius 0.85, Φ = 0.5, observer radius 0.6): the file's dead-beat laws sit close to instability at the
    corners, and under saturation they amplify rounding differences (up to 1e-4 at the system for (23)-(24)),
    which would measure their conditioning rather than the kernel."""
    from studio.discretize import discretize
    from studio.pipeline import design_of, drive_of, plant_of, plants_of, target_of
    from studio.problem import load_problem
    from studio.smc import build_controller, design_surface

    problem = load_problem(PROBLEMS / "quarter_car_rig.toml")
    sp = plant_of(problem)
    model, system = plants_of(problem, sp)
    cf = design_of(problem, model).canonical
    ctrl = build_controller(kind, cf, design_surface(cf, radius=0.85), np.array([[0.5]]), Ts=problem.ts,
                            anti_windup=True, **({"radius": 0.6} if kind == "smc_seo" else {}))
    assert ctrl.Baw is not None and (kind == "smc" or ctrl.Baw.any())
    rig = rig_from_settings(problem.verify, sp)
    pts = [problem.params_system, box_points(problem.box, problem.params_model, kind="vertices")[5]]
    N = 1500
    target = target_of(problem, system)
    r = 2.5 * np.asarray(target.r)[:N]
    u_ff = 2.5 * np.asarray(drive_of(problem, model, target.r).u_ff)[:N]
    stack = loops_at_points(sp, pts, ctrl, ts=problem.ts, with_gamma=True)
    sim = rig.simulate(stack, u_ff, r, ts=problem.ts, points=pts)
    nz = rig.noise.draw(len(pts), N)
    f_ca, g_ca = rig.nonlinear.state, rig.nonlinear.output
    st = problem.verify
    for s, pt in enumerate(pts):
        d = discretize(sp, pt, problem.ts)
        th = rig.theta([pt])[0]
        Y, U = _reference_rig((d.A, d.B, d.C), ctrl, u_ff, r, lo=st.u_min[0], hi=st.u_max[0],
                              rate_step=st.rate_max[0] * problem.ts, noise=nz[s],
                              f=lambda x, u, th=th: np.array(f_ca(x, u, th)).ravel(),
                              g=lambda x, th=th: np.array(g_ca(x, th)).ravel(),
                              Gamma=zoh_gamma(sp.matrices(pt)[0], problem.ts))
        assert sim.limited[s] > 50
        assert np.max(np.abs(sim.y[s] - Y)) <= RTOL * np.max(np.abs(Y))
        assert np.max(np.abs(sim.u[s] - U)) <= RTOL * np.max(np.abs(U))


def test_casadi_terms_compile_to_numba_exactly():
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    th = ca.SX.sym("th", 2)
    e = ca.vertcat(
        th[0] * (x[0] - x[1]) ** 3 + ca.tanh(u[0]) * 2.5 - x[2] ** 2.5 * 0 + ca.fabs(x[2]) ** 1.5,
        ca.fmax(x[0], 0) * ca.sqrt(ca.fabs(x[1])) + ca.exp(-x[2] ** 2) / th[1],
        ca.if_else(x[0] > 0, x[0] ** 2, -x[1]) + ca.sin(x[1]) * ca.cos(u[0]) - ca.atan2(x[2], th[1]),
        ca.fmin(x[0], x[1]) + ca.sign(x[2]) * ca.log(1 + x[0] ** 2) + 0.0 * u[0],
    )
    fun = ca.Function("f", [x, u, th], [ca.densify(e)])
    g = compile_casadi(fun, name="probe")
    rng = np.random.default_rng(3)
    for _ in range(20):
        xv, uv, tv = rng.standard_normal(3), rng.standard_normal(1), rng.uniform(0.5, 2.0, 2)
        out = np.empty(4)
        g(xv, uv, tv, out)
        ref = np.array(fun(xv, uv, tv)).ravel()
        np.testing.assert_allclose(out, ref, rtol=1e-14, atol=1e-15)


def test_unsupported_casadi_operation_is_a_clear_error():
    x = ca.SX.sym("x", 2)
    fun = ca.Function("f", [x], [ca.erfinv(x[0])])
    with pytest.raises(ProblemError, match="cannot compile"):
        compile_casadi(fun)


def test_nonlinear_quarter_car_equals_reference():
    """Progressive spring on the quarter car under the direct SMC law, with saturation."""
    from studio.pipeline import design_of, plant_of, plants_of
    from studio.problem import load_problem

    problem = load_problem(PROBLEMS / "quarter_car_paper.toml")
    sp = plant_of(problem)
    model, _ = plants_of(problem, sp)
    ctrl = design_of(problem, model).controllers["smc"]
    names = list(sp.param_names) + ["k3"]
    pts = box_points(problem.box, problem.params_model, kind="vertices")[:3]
    pts = [dict(pt, k3=5.0e9) for pt in pts]
    stack = loops_at_points(sp, pts, ctrl, ts=problem.ts, with_gamma=True)
    xs = {nm: ca.SX.sym(nm) for nm in ("x_c", "x_w", "k3", "m_c", "m_w")}
    spring = xs["k3"] * (xs["x_c"] - xs["x_w"]) ** 3
    nl = NonlinearTerms.from_expressions(
        state_names=sp.state_names, input_names=sp.input_names, output_names=sp.output_names,
        param_names=names, state_terms={"xdot_c": -spring / xs["m_c"], "xdot_w": spring / xs["m_w"]},
        output_terms={"body_acceleration": -spring / xs["m_c"]},
    )
    theta = np.array([[pt[nm] for nm in names] for pt in pts])
    N = 800
    rng = np.random.default_rng(4)
    u_ff = np.cumsum(rng.standard_normal((N, 1)), axis=0) * 2e-3
    r = np.zeros((N, 2))
    sim = Rig(limits=ActuatorLimits(u_min=[-0.04], u_max=[0.04]), nonlinear=nl).simulate(stack, u_ff, r, ts=problem.ts,
                                                                                     points=pts)
    f_ca, g_ca = nl.state, nl.output
    for s, pt in enumerate(pts):
        from studio.discretize import discretize

        d = discretize(sp, pt, problem.ts)
        Ac = sp.matrices(pt)[0]
        Y, U = _reference_rig((d.A, d.B, d.C), ctrl, u_ff, r, lo=-0.04, hi=0.04, rate_step=None,
                              f=lambda x, u, th=theta[s]: np.array(f_ca(x, u, th)).ravel(),
                              g=lambda x, th=theta[s]: np.array(g_ca(x, th)).ravel(), Gamma=zoh_gamma(Ac, problem.ts))
        assert np.max(np.abs(sim.y[s] - Y)) <= 1e-10 * np.max(np.abs(Y))
        assert np.max(np.abs(sim.u[s] - U)) <= 1e-10 * np.max(np.abs(U))
    # the spring matters: the linear loop differs
    lin = Rig(limits=ActuatorLimits(u_min=[-0.04], u_max=[0.04])).simulate(stack, u_ff, r, ts=problem.ts)
    assert np.max(np.abs(lin.y - sim.y)) > 1e-3 * np.max(np.abs(sim.y))


def test_batch_equals_single_run_simulator_on_the_paper_loop():
    from studio.discretize import discretize
    from studio.pipeline import design_of, plant_of, plants_of
    from studio.problem import load_problem
    from studio.simulate import simulate

    problem = load_problem(PROBLEMS / "quarter_car_paper.toml")
    sp = plant_of(problem)
    model, _ = plants_of(problem, sp)
    design = design_of(problem, model)
    pts = box_points(problem.box, problem.params_model, kind="random", n=3, seed=5)
    rng = np.random.default_rng(6)
    u_ff = 0.01 * rng.standard_normal((500, 1))
    r = 0.01 * rng.standard_normal((500, 2))
    for kind, ctrl in design.controllers.items():
        sim = simulate_loops(loops_at_points(sp, pts, ctrl, ts=problem.ts), u_ff, r, ts=problem.ts)
        for s, pt in enumerate(pts):
            ref = simulate(discretize(sp, pt, problem.ts), ctrl, u_ff, r)
            assert np.max(np.abs(sim.y[s] - ref.y)) <= 1e-10 * np.max(np.abs(ref.y)), kind
            assert np.max(np.abs(sim.u[s] - ref.u)) <= 1e-10 * np.max(np.abs(ref.u)), kind


def test_box_points():
    box = {"a": (1.0, 2.0), "b": (10.0, 20.0)}
    nominal = {"a": 1.5, "b": 10.0, "c": 7.0}
    v = box_points(box, nominal, kind="vertices")
    assert len(v) == 4 and all(p["c"] == 7.0 for p in v)
    assert {(p["a"], p["b"]) for p in v} == {(1.0, 10.0), (1.0, 20.0), (2.0, 10.0), (2.0, 20.0)}
    g = box_points(box, nominal, kind="grid", n=3)
    assert len(g) == 9 and {p["a"] for p in g} == {1.0, 1.5, 2.0}
    r1 = box_points(box, nominal, kind="random", n=50, seed=1)
    r2 = box_points(box, nominal, kind="random", n=50, seed=1)
    assert r1 == r2 and all(1 <= p["a"] <= 2 and 10 <= p["b"] <= 20 for p in r1)
    with pytest.raises(ProblemError, match="kind"):
        box_points(box, nominal, kind="corners")


def test_bad_inputs():
    rng = np.random.default_rng(7)
    A = np.stack([_stable(rng, 3, 0.9)] * 2)
    with pytest.raises(DimensionError, match="has shape"):
        simulate_lti(A, np.zeros((3, 3, 1)), np.zeros((2, 1, 3)), np.zeros((2, 1, 1)), np.zeros((10, 1)))
    with pytest.raises(DimensionError, match="w has shape"):
        simulate_lti(A, np.zeros((2, 3, 1)), np.zeros((2, 1, 3)), np.zeros((2, 1, 1)), np.zeros((10, 2)))
    with pytest.raises(DimensionError, match="NaN"):
        simulate_lti(A, np.zeros((2, 3, 1)), np.zeros((2, 1, 3)), np.zeros((2, 1, 1)), np.full((10, 1), np.nan))
    with pytest.raises(ProblemError, match="u_min < u_max"):
        ActuatorLimits(u_min=[1.0], u_max=[-1.0])
    with pytest.raises(ProblemError, match="rate_max"):
        ActuatorLimits(u_min=[-1.0], u_max=[1.0], rate_max=[0.0])
    plants, ctrls = _random_loops(rng, 2)
    stack = stack_loops([closed_loop(*pl, c) for pl, c in zip(plants, ctrls)])
    with pytest.raises(DimensionError, match="same length"):
        simulate_loops(stack, np.zeros((10, 1)), np.zeros((11, 2)), ts=0.01)
    with pytest.raises(DimensionError, match="noise std"):
        Rig(noise=MeasurementNoise(std=[1.0])).simulate(stack, np.zeros((10, 1)), np.zeros((10, 2)), ts=0.01)
    with pytest.raises(DimensionError, match="noise has shape"):
        simulate_loops(stack, np.zeros((10, 1)), np.zeros((10, 2)), ts=0.01, noise=np.zeros((2, 10, 1)))
    with pytest.raises(DimensionError, match="u_min"):
        simulate_loops(stack, np.zeros((10, 1)), np.zeros((10, 2)), ts=0.01, u_min=[-1.0, -1.0])


# ---------------------------------------------------------------------------------------------- rig
def test_rig_from_settings_holds_every_effect_of_the_verify_section():
    from studio.pipeline import plant_of
    from studio.problem import load_problem

    problem = load_problem(PROBLEMS / "quarter_car_rig.toml")
    sp = plant_of(problem)
    st = problem.verify
    rig = rig_from_settings(st, sp)
    assert rig.active
    np.testing.assert_array_equal(rig.limits.u_min, st.u_min)
    np.testing.assert_array_equal(rig.limits.u_max, st.u_max)
    np.testing.assert_array_equal(rig.limits.rate_max, st.rate_max)
    np.testing.assert_array_equal(rig.noise.std, st.noise)
    assert rig.noise.seed == st.seed
    assert rig.nonlinear.param_names == tuple(sp.param_names) + ("k3",) and rig.extra_params == {"k3": 2.0e6}
    theta = rig.theta([problem.params_model, dict(problem.params_system, k3=1.0)])
    assert theta.shape == (2, len(sp.param_names) + 1)
    assert theta[1, -1] == 2.0e6  # the rig's extra parameters win over a point's value
    np.testing.assert_array_equal(theta[0, :-1], [problem.params_model[nm] for nm in sp.param_names])
    # one side of the stroke only: the other is unbounded; nothing at all: the linear plant
    half = rig_from_settings(VerifySpec(u_max=(0.1,)), sp)
    assert half.limits.u_min[0] == -np.inf and half.limits.rate_max is None and half.noise is None
    assert not rig_from_settings(VerifySpec(), sp).active and Rig().theta([{}]) is None
    with pytest.raises(ProblemError, match="Rig.noise"):
        Rig(noise=[0.1])


def test_baseline_rig_runner_equals_the_step_by_step_rig():
    """studio.twr.rig_runner on the Rig of the rig problem (spring, stroke and rate limits, noise) against
    the plant stepped by hand; run i draws the noise seeded seed * 1000 + i."""
    import dataclasses

    from studio.discretize import discretize
    from studio.pipeline import plant_of
    from studio.problem import load_problem
    from studio.twr import rig_runner

    problem = load_problem(PROBLEMS / "quarter_car_rig.toml")
    sp = plant_of(problem)
    st = problem.verify
    rig = rig_from_settings(st, sp)
    params, ts, N = problem.params_system, problem.ts, 1500
    rng = np.random.default_rng(8)
    u = np.cumsum(rng.standard_normal((N, 1)), axis=0) * 4e-3  # reaches the stroke and the rate limit
    d = discretize(sp, params, ts)
    th = rig.theta([params])[0]
    f_ca, g_ca = rig.nonlinear.state, rig.nonlinear.output
    m, p = d.B.shape[1], d.C.shape[0]
    open_loop = Controller(kind="smc", Ak=np.zeros((0, 0)), Bk=np.zeros((0, p)), Ck=np.zeros((m, 0)),
                           Dk=np.zeros((m, p)), Ts=ts, S=np.zeros((m, p)), Phi=np.zeros((m, m)))
    Y, U = _reference_rig((d.A, d.B, d.C), open_loop, u, np.zeros((N, p)), lo=st.u_min[0], hi=st.u_max[0],
                          rate_step=st.rate_max[0] * ts, f=lambda x, uu: np.array(f_ca(x, uu, th)).ravel(),
                          g=lambda x: np.array(g_ca(x, th)).ravel(), Gamma=zoh_gamma(sp.matrices(params)[0], ts))
    assert np.any(np.abs(U) == st.u_max[0]) and np.any(U != u)  # the limits act
    quiet = rig_runner(sp, params, ts=ts, rig=dataclasses.replace(rig, noise=None))
    np.testing.assert_allclose(quiet(u), Y, rtol=0, atol=1e-10 * np.abs(Y).max())
    noisy = rig_runner(sp, params, ts=ts, rig=rig)
    for i in range(2):
        nz = MeasurementNoise(std=st.noise, seed=st.seed * 1000 + i).draw(1, N)[0]
        np.testing.assert_allclose(noisy(u) - nz, Y, rtol=0, atol=1e-10 * np.abs(Y).max())
