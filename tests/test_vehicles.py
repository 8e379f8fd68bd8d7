"""Half and full car builders against hand-derived equations of motion, statics, modes and symmetry; the two-post
and four-poster problem files against the tracking goal, growing modes and their certificate."""

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
from conftest import MODEL as QC_MODEL

from studio.discretize import discretize
from studio.errors import DimensionError, ProblemError
from studio.plant import (
    FULL_CAR_OUTPUTS,
    FULL_CAR_PARAMS,
    HALF_CAR_OUTPUTS,
    HALF_CAR_PARAMS,
    QUANTITIES,
    QUANTITY_UNITS,
    SymbolicPlant,
    full_car,
    half_car,
    plant_from_matrices,
    quarter_car,
)
from studio.structure import canonical_form, invariant_zeros

TS = 0.005
G_ACC = 9.81
HALF = dict(m_c=1200.0, I_p=1800.0, a_f=1.1, a_r=1.5, c_cf=44000.0, d_cf=3400.0, m_wf=80.0, c_wf=400000.0,
            c_cr=36000.0, d_cr=2600.0, m_wr=70.0, c_wr=380000.0)


def full_params(symmetric=True, seed=0):
    p = dict(m_c=1200.0, I_p=1800.0, I_r=450.0, a_f=1.1, a_r=1.5, t_f=0.75, t_r=0.72)
    corner = {"f": (22000.0, 1700.0, 40.0, 200000.0), "r": (18000.0, 1300.0, 35.0, 190000.0)}
    rng = np.random.default_rng(seed)
    for c in ("fl", "fr", "rl", "rr"):
        for k, v in zip(("c_c", "d_c", "m_w", "c_w"), corner[c[0]]):
            p[f"{k}{c}"] = v if symmetric else v * rng.uniform(0.8, 1.2)
    return p


def half_hand(p):
    """M, D, K, input matrix of the half car written out from the free-body diagrams (q = [z, θ, z_f, z_r])."""
    a, b = p["a_f"], p["a_r"]
    kf, kr, cf, cr, tf, tr = (p[k] for k in ("c_cf", "c_cr", "d_cf", "d_cr", "c_wf", "c_wr"))
    M = np.diag([p["m_c"], p["I_p"], p["m_wf"], p["m_wr"]])

    def stiff(kf, kr, tf=0.0, tr=0.0):
        return np.array([
            [kf + kr, -a * kf + b * kr, -kf, -kr],
            [-a * kf + b * kr, a * a * kf + b * b * kr, a * kf, -b * kr],
            [-kf, a * kf, kf + tf, 0.0],
            [-kr, -b * kr, 0.0, kr + tr],
        ])

    K = stiff(kf, kr, tf, tr)
    D = stiff(cf, cr)
    Bq = np.array([[0, 0], [0, 0], [tf, 0], [0, tr]], dtype=float)
    return M, D, K, Bq


def first_order(M, D, K, Bq):
    nq = M.shape[0]
    Mi = np.linalg.inv(M)
    A = np.block([[np.zeros((nq, nq)), np.eye(nq)], [-Mi @ K, -Mi @ D]])
    B = np.vstack([np.zeros_like(Bq), Mi @ Bq])
    return A, B


def test_half_car_equals_hand_derived_equations():
    sp = half_car(outputs=HALF_CAR_OUTPUTS[:2])
    Ac, Bc, _ = sp.matrices(HALF)
    A, B = first_order(*half_hand(HALF))
    assert np.allclose(Ac, A, rtol=1e-13, atol=1e-9) and np.allclose(Bc, B, rtol=1e-13, atol=1e-9)


def test_half_car_undamped_modes_match_the_mass_stiffness_eigenproblem():
    p = dict(HALF, d_cf=0.0, d_cr=0.0)
    M, _, K, _ = half_hand(p)
    omega = np.sqrt(sla.eigh(K, M, eigvals_only=True))  # the independent generalized eigenproblem
    lam = np.linalg.eigvals(half_car().matrices(p)[0])
    assert np.max(np.abs(lam.real)) < 1e-9 * np.max(np.abs(lam))
    assert np.allclose(np.sort(lam.imag[lam.imag > 0]), np.sort(omega), rtol=1e-10)
    # plausibility: body modes near 1.2-1.3 Hz, wheel hop near 11-12 Hz
    f = np.sort(omega) / 2 / np.pi
    assert 0.9 < f[0] < f[1] < 1.6 and 10 < f[2] < f[3] < 14


def test_half_car_static_deflection_under_gravity():
    """Axle loads from the lever rule, spring and tyre compressions from Hooke: the equilibrium of ẋ = Ax + g."""
    p = HALF
    sp = half_car()
    Ac, _, _ = sp.matrices(p)
    g = np.zeros(8)
    g[[4, 6, 7]] = -G_ACC  # gravity on body heave and both wheels, none on the pitch equation
    x = np.linalg.solve(Ac, -g)
    L = p["a_f"] + p["a_r"]
    Wf, Wr = p["m_c"] * G_ACC * p["a_r"] / L, p["m_c"] * G_ACC * p["a_f"] / L
    zf = -(Wf + p["m_wf"] * G_ACC) / p["c_wf"]
    zr = -(Wr + p["m_wr"] * G_ACC) / p["c_wr"]
    bf, br = zf - Wf / p["c_cf"], zr - Wr / p["c_cr"]
    theta = (br - bf) / L  # body front = z - a_f θ, rear = z + a_r θ
    z = bf + p["a_f"] * theta
    assert np.allclose(x[:4], [z, theta, zf, zr], rtol=1e-10, atol=1e-14)
    assert np.allclose(x[4:], 0, atol=1e-14)


def test_full_car_static_deflection_symmetric_car():
    p = full_params(symmetric=True)
    Ac = full_car().matrices(p)[0]
    g = np.zeros(14)
    g[[7, 10, 11, 12, 13]] = -G_ACC
    x = np.linalg.solve(Ac, -g)
    L = p["a_f"] + p["a_r"]
    Wf, Wr = 0.5 * p["m_c"] * G_ACC * p["a_r"] / L, 0.5 * p["m_c"] * G_ACC * p["a_f"] / L  # per corner
    zf = -(Wf + p["m_wfl"] * G_ACC) / p["c_wfl"]
    zr = -(Wr + p["m_wrl"] * G_ACC) / p["c_wrl"]
    bf, br = zf - Wf / p["c_cfl"], zr - Wr / p["c_crl"]
    theta = (br - bf) / L
    assert np.allclose(x[:7], [bf + p["a_f"] * theta, theta, 0.0, zf, zf, zr, zr], rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("seed", range(3))
def test_full_car_rigid_body_follows_a_plane_of_posts(seed):
    """Posts on a plane h - xθ0 + yφ0 (any corner parameters): the car follows rigidly, nothing deflects."""
    p = full_params(symmetric=False, seed=seed)
    sp = full_car(outputs=[f"suspension_deflection_{c}" for c in ("fl", "fr", "rl", "rr")])
    Ac, Bc, C = sp.matrices(p)
    h, th, ph = 0.01, 0.003, -0.002
    xy = [(p["a_f"], p["t_f"]), (p["a_f"], -p["t_f"]), (-p["a_r"], p["t_r"]), (-p["a_r"], -p["t_r"])]
    u = np.array([h - x * th + y * ph for x, y in xy])
    xs = -np.linalg.solve(Ac, Bc @ u)
    assert np.allclose(xs[:3], [h, th, ph], rtol=1e-9) and np.allclose(xs[3:7], u, rtol=1e-9)
    assert np.allclose(C @ xs, 0, atol=1e-14)


def test_full_car_equals_hand_derived_equations():
    """Second way for the full car: M, D, K written entry by entry (heave, pitch, roll rows and columns)."""
    p = full_params(symmetric=False, seed=4)
    cs = ("fl", "fr", "rl", "rr")
    x = {"fl": p["a_f"], "fr": p["a_f"], "rl": -p["a_r"], "rr": -p["a_r"]}
    y = {"fl": p["t_f"], "fr": -p["t_f"], "rl": p["t_r"], "rr": -p["t_r"]}

    def mat(key, tyre):
        K = np.zeros((7, 7))
        for i, c in enumerate(cs):
            k = p[f"{key}{c}"]
            K[0, 0] += k
            K[0, 1] += -x[c] * k
            K[0, 2] += y[c] * k
            K[1, 1] += x[c] ** 2 * k
            K[1, 2] += -x[c] * y[c] * k
            K[2, 2] += y[c] ** 2 * k
            K[0, 3 + i] = -k
            K[1, 3 + i] = x[c] * k
            K[2, 3 + i] = -y[c] * k
            K[3 + i, 3 + i] = k + (p[f"c_w{c}"] if tyre else 0.0)
        return np.triu(K) + np.triu(K, 1).T

    M = np.diag([p["m_c"], p["I_p"], p["I_r"]] + [p[f"m_w{c}"] for c in cs])
    Bq = np.vstack([np.zeros((3, 4)), np.diag([p[f"c_w{c}"] for c in cs])])
    A, B = first_order(M, mat("d_c", False), mat("c_c", True), Bq)
    Ac, Bc, _ = full_car().matrices(p)
    assert np.allclose(Ac, A, rtol=1e-12, atol=1e-9) and np.allclose(Bc, B, rtol=1e-12, atol=1e-9)
    omega = np.sqrt(sla.eigh(mat("c_c", True), M, eigvals_only=True))
    lam = np.linalg.eigvals(full_car().matrices({**p, **{f"d_c{c}": 0.0 for c in cs}})[0])
    assert np.allclose(np.sort(lam.imag[lam.imag > 0]), np.sort(omega), rtol=1e-10)


def _markov(Ac, Bc, C, v, k=16):
    return np.array([C @ np.linalg.matrix_power(Ac, i) @ Bc @ v for i in range(k)])


def test_symmetric_full_car_decouples_roll():
    p = full_params(symmetric=True)
    sp = full_car(outputs=["heave_velocity", "pitch_rate", "roll_rate"])
    Ac, Bc, C = sp.matrices(p)
    Ac, Bc = Ac / 50.0, Bc / 50.0  # time scaled: Markov parameters of similar size
    sym = [np.array([1, 1, 0, 0.0]), np.array([0, 0, 1, 1.0])]
    anti = [np.array([1, -1, 0, 0.0]), np.array([0, 0, 1, -1.0])]
    for v in sym:
        mk = _markov(Ac, Bc, C, v)
        assert np.max(np.abs(mk[:, 2])) < 1e-12 * np.max(np.abs(mk))  # roll not excited
    for v in anti:
        mk = _markov(Ac, Bc, C, v)
        assert np.max(np.abs(mk[:, :2])) < 1e-12 * np.max(np.abs(mk))  # heave and pitch not excited
    # asymmetric corners couple them (the test can fail)
    q = dict(p, c_cfl=1.2 * p["c_cfl"])
    mk = _markov(*(M / 50.0 for M in sp.matrices(q)[:2]), C, sym[0])
    assert np.max(np.abs(mk[:, 2])) > 1e-6 * np.max(np.abs(mk))


def test_equal_axles_decouple_heave_and_pitch():
    p = dict(HALF, a_r=HALF["a_f"], c_cr=HALF["c_cf"], d_cr=HALF["d_cf"], m_wr=HALF["m_wf"], c_wr=HALF["c_wf"])
    sp = half_car(outputs=["heave_velocity", "pitch_rate"])
    Ac, Bc, C = sp.matrices(p)
    Ac, Bc = Ac / 50.0, Bc / 50.0
    mk = _markov(Ac, Bc, C, np.array([1.0, 1.0]))
    assert np.max(np.abs(mk[:, 1])) < 1e-12 * np.max(np.abs(mk))
    mk = _markov(Ac, Bc, C, np.array([1.0, -1.0]))
    assert np.max(np.abs(mk[:, 0])) < 1e-12 * np.max(np.abs(mk))


def _freq_response(Ac, Bc, C, v, w):
    n = Ac.shape[0]
    return np.array([C @ np.linalg.solve(1j * wk * np.eye(n) - Ac, Bc @ v) for wk in w])


def test_quarter_car_limit_of_half_and_full_car():
    """Equal axles driven in phase: the heave of the half car is the quarter car with half the body mass;
    a symmetric full car driven on all posts is the quarter car with a quarter of it."""
    w = 2 * np.pi * np.array([0.3, 1.0, 1.3, 5.0, 12.0, 30.0])
    qc = quarter_car(outputs=["body_velocity", "body_acceleration"])
    k, d, mw, kt = 22000.0, 1700.0, 40.0, 200000.0
    ref = _freq_response(*qc.matrices(dict(m_c=600.0, m_w=mw, c_c=k, c_w=kt, d_c=d)), np.ones(1), w)
    hp = dict(m_c=1200.0, I_p=1800.0, a_f=1.3, a_r=1.3, c_cf=k, d_cf=d, m_wf=mw, c_wf=kt, c_cr=k, d_cr=d,
              m_wr=mw, c_wr=kt)
    got = _freq_response(*half_car(outputs=["heave_velocity", "heave_acceleration"]).matrices(hp), np.ones(2), w)
    assert np.allclose(got, ref, rtol=1e-10)
    fp = dict(m_c=2400.0, I_p=1800.0, I_r=450.0, a_f=1.3, a_r=1.3, t_f=0.75, t_r=0.75)
    for c in ("fl", "fr", "rl", "rr"):
        fp.update({f"c_c{c}": k, f"d_c{c}": d, f"m_w{c}": mw, f"c_w{c}": kt})
    got = _freq_response(*full_car(outputs=["heave_velocity", "heave_acceleration"]).matrices(fp), np.ones(4), w)
    assert np.allclose(got, ref, rtol=1e-10)


def test_symmetric_full_car_is_the_half_car_with_lumped_axles():
    p = full_params(symmetric=True)
    hp = {k: p[k] for k in ("m_c", "I_p", "a_f", "a_r")}
    for ax in ("f", "r"):
        for k in ("c_c", "d_c", "m_w", "c_w"):
            hp[f"{k}{ax}"] = p[f"{k}{ax}l"] + p[f"{k}{ax}r"]
    outs = ["heave_velocity", "heave_acceleration", "pitch_rate", "pitch_acceleration"]
    w = 2 * np.pi * np.array([0.5, 1.2, 8.0, 11.5, 40.0])
    for vf, vh in ((np.array([1, 1, 0, 0.0]), np.array([1, 0.0])), (np.array([0, 0, 1, 1.0]), np.array([0, 1.0]))):
        a = _freq_response(*full_car(outputs=outs).matrices(p), vf, w)
        b = _freq_response(*half_car(outputs=outs).matrices(hp), vh, w)
        assert np.allclose(a, b, rtol=1e-10)


def test_zeros_at_one_for_velocity_and_acceleration_outputs():
    """After sampling: one invariant zero at z = 1 per drive (constant post offsets are not measured), seen by
    the canonical form and, independently, by the rank of the Rosenbrock matrix at z = 1 and a zero DC gain."""
    for sp, p, m in ((half_car(), HALF, 2), (full_car(), full_params(symmetric=False, seed=1), 4)):
        d = discretize(sp, p, TS)
        cf = canonical_form(d.A, d.B, d.C)
        assert cf.sizes[0] == m and np.allclose(cf.zeros, 1.0, atol=1e-6)
        n = d.n
        R = np.block([[d.A - np.eye(n), d.B], [d.C, np.zeros((d.p, m))]])
        s = np.linalg.svd(R, compute_uv=False)
        assert np.sum(s < 1e-9 * s[0]) == m and s[-m - 1] > 1e-6 * s[0]
        dc = d.C @ np.linalg.solve(np.eye(n) - d.A, d.B)
        assert np.max(np.abs(dc)) < 1e-9
    # absolute displacements see constant offsets: no zero at 1
    sp = half_car(outputs=["heave_displacement", "pitch_angle", "heave_velocity", "pitch_rate"])
    d = discretize(sp, HALF, TS)
    z = invariant_zeros(d.A, d.B, d.C)
    assert z.size == 0 or np.min(np.abs(z - 1.0)) > 1e-3


def test_units_and_quantities():
    qc = quarter_car()
    assert dict(qc.param_units) == {"m_c": "kg", "m_w": "kg", "c_c": "N/m", "c_w": "N/m", "d_c": "N s/m"}
    assert qc.output_quantities == ("velocity", "acceleration") and qc.output_units == ("m/s", "m/s^2")
    assert qc.input_quantities == ("displacement",) and qc.input_units == ("m",)
    fc = full_car(outputs=list(FULL_CAR_OUTPUTS[:9]) + ["suspension_deflection_rl", "body_acceleration_fr"])
    assert fc.output_quantities == (
        "displacement", "velocity", "acceleration", "angle", "angular_velocity", "angular_acceleration",
        "angle", "angular_velocity", "angular_acceleration", "displacement", "acceleration",
    )
    assert all(QUANTITY_UNITS[q] == u for q, u in zip(fc.output_quantities, fc.output_units))
    assert set(fc.param_units) == set(FULL_CAR_PARAMS) and fc.param_units["I_r"] == "kg m^2"
    assert set(half_car().param_units) == set(HALF_CAR_PARAMS)
    assert set(fc.output_quantities) <= set(QUANTITIES)
    with pytest.raises(TypeError):
        fc.param_units["m_c"] = "g"  # read-only
    # matrix plants: optional, checked
    kw = dict(name="qc", param_names=list(QC_MODEL), A=[[0, 1], [-1, -1]], B=[[0], [1]], C=[[1, 0]], output_names=["y"])
    assert plant_from_matrices(**kw).output_units == ()
    assert plant_from_matrices(**kw, output_units=["m"], output_quantities=["displacement"]).output_units == ("m",)
    with pytest.raises(DimensionError, match="output_units"):
        plant_from_matrices(**kw, output_units=["m", "m"])
    with pytest.raises(ProblemError, match="quantities"):
        plant_from_matrices(**kw, output_quantities=["speed"])
    with pytest.raises(ProblemError, match="not parameters"):
        plant_from_matrices(**kw, param_units={"mass": "kg"})
    assert isinstance(qc, SymbolicPlant)


@pytest.mark.parametrize("builder,bad", [(half_car, "wheel_acceleration_f"), (full_car, "wheel_acceleration_rr"),
                                         (quarter_car, "wheel_acceleration")])
def test_feedthrough_outputs_are_refused(builder, bad):
    with pytest.raises(ProblemError, match="feed-through"):
        builder(outputs=[bad])
    with pytest.raises(ProblemError, match="unknown outputs"):
        builder(outputs=["roll_rat"])


def test_full_car_parameter_jacobian_matches_finite_differences():
    sp = full_car()
    th = sp.theta(full_params(symmetric=False, seed=2))
    dA = np.array(sp.jac_fun(th)[0])
    h = 1e-5
    fd = np.zeros_like(dA)
    for i in range(len(th)):
        e = np.zeros_like(th)
        e[i] = h * th[i]
        fd[:, i] = (np.array(sp.A_fun(th + e)).ravel(order="F") - np.array(sp.A_fun(th - e)).ravel(order="F")) / (
            2 * h * th[i])
    assert np.allclose(dA, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(dA)))


# ------------------------------------------------------------------ the problem files: two-post and four-poster rigs

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
RIG_FILES = ("half_car_two_post", "full_car_four_poster")
GOAL = 99.5  # % VAF on every output for (21)-(22) and (23)-(24), in one run on the system


@pytest.fixture(scope="module")
def rig_runs():
    from studio.pipeline import run
    from studio.problem import load_problem

    return {name: run(load_problem(PROBLEMS / f"{name}.toml")) for name in RIG_FILES}


def _step_by_step(plant, ctrl, u_ff, r):
    """The closed loop written out sample by sample (second way to studio.simulate, which uses studio.lti)."""
    x = np.zeros(plant.n)
    xc = np.zeros(ctrl.nc)
    y = np.zeros_like(r)
    for k in range(r.shape[0]):
        y[k] = plant.C @ x
        e = y[k] - r[k]
        u = u_ff[k] + ctrl.Ck @ xc + ctrl.Dk @ e
        x, xc = plant.A @ x + plant.B @ u, ctrl.Ak @ xc + ctrl.Bk @ e
    return y


@pytest.mark.parametrize("name", RIG_FILES)
def test_rig_problem_meets_the_tracking_goal_on_every_output(rig_runs, name):
    """(21)-(22) and (23)-(24) reach 99.5 % VAF on every output, (19) beats the feed-forward on every output,
    on the system. Second way: the responses re-simulated sample by sample and the VAF from the paper's
    definition 100 (1 - var(y - r) / var(y))."""
    res = rig_runs[name]
    r = np.asarray(res.target.r)
    u_ff = np.asarray(res.drive.u_ff)

    def vaf(y):
        return 100.0 * (1.0 - np.var(y - r, axis=0) / np.var(y, axis=0))

    ff = vaf(np.asarray(res.simulations["ff"].y))
    np.testing.assert_allclose(res.metrics["ff"]["vaf"], ff, rtol=1e-10)
    got = {}
    for kind in ("smc", "smc_de", "smc_seo"):
        ctrl = res.design.controllers[kind]
        y = _step_by_step(res.system, ctrl, u_ff, r)
        np.testing.assert_allclose(y, res.simulations[kind].y, rtol=1e-7, atol=1e-9 * np.abs(r).max())
        got[kind] = vaf(y)
        np.testing.assert_allclose(res.metrics[kind]["vaf"], got[kind], rtol=1e-8)
    names = res.symbolic.output_names
    for kind in ("smc_de", "smc_seo"):
        low = {o: round(v, 3) for o, v in zip(names, got[kind]) if v < GOAL}
        assert not low, f"{name}: {kind} below {GOAL} % on {low}"
    worse = {o: (round(v, 3), round(f, 3)) for o, v, f in zip(names, got["smc"], ff) if v <= f}
    assert not worse, f"{name}: the direct law (19) does not beat the feed-forward on {worse}"


@pytest.mark.parametrize("name", RIG_FILES)
def test_rig_problem_has_no_growing_mode(rig_runs, name):
    """Every closed loop on the system: spectral radius <= 1, and each unit-circle eigenvalue semisimple
    (geometric multiplicity from the rank of A - zI, independently of studio.loop.marginal_modes); the leaky
    estimator's loop is strictly stable; the observer's keeps one z = 1 eigenvalue per drive (the zeros)."""
    from studio.loop import closed_loop_matrix

    res = rig_runs[name]
    m = res.system.m
    for kind, ctrl in res.design.controllers.items():
        Acl = closed_loop_matrix(res.system.A, res.system.B, res.system.C, ctrl)
        lam = np.linalg.eigvals(Acl)
        assert np.max(np.abs(lam)) <= 1 + 1e-9, kind
        on = lam[np.abs(np.abs(lam) - 1) < 1e-7]
        for z in np.unique(np.round(on, 6)):
            alg = int(np.sum(np.abs(lam - z) < 1e-5))
            geo = Acl.shape[0] - np.linalg.matrix_rank(Acl - z * np.eye(Acl.shape[0]), tol=1e-8)
            assert alg == geo, f"{kind}: eigenvalue {z} has a Jordan block ({alg} > {geo}): a growing mode"
        if kind == "smc_de":
            assert np.max(np.abs(lam)) < 1 - 1e-5
        if kind == "smc_seo":
            assert on.size == m and np.allclose(on, 1.0, atol=1e-7)
        assert len(res.metrics[kind]["unit_circle_modes"]) == on.size


@pytest.mark.parametrize("name", RIG_FILES)
def test_rig_problem_surface_sets_the_suspension_modes_aside(rig_runs, name):
    """The sliding eigenvalues the surface does not place are the suspensions' exp(-Ts c/d) of the *model*
    (continuous zeros s = -c/d of the body outputs); the fixed ones are z = 1, one per drive."""
    res = rig_runs[name]
    surf, p, Ts = res.design.surface, res.problem.params_model, res.problem.ts
    if name == "half_car_two_post":
        expected = [np.exp(-Ts * p["c_cf"] / p["d_cf"]), np.exp(-Ts * p["c_cr"] / p["d_cr"])]
    else:
        expected = [np.exp(-Ts * p[f"c_c{c}"] / p[f"d_c{c}"]) for c in ("fr", "rl", "rr")]
    assert np.allclose(np.sort(surf.near_fixed.real), np.sort(expected), atol=2e-3)
    assert np.allclose(surf.fixed, 1.0, atol=1e-7) and surf.fixed.size == res.system.m
    radius = res.problem.controller.surface.radius
    bound = 1e-9 if radius == "auto" else float(radius) + 1e-9
    assert np.max(np.abs(surf.movable)) <= bound


def test_results_json_names_the_drives(tmp_path):
    import json

    from studio.cli import main

    out = tmp_path / "half"
    assert main(["run", str(PROBLEMS / "half_car_two_post.toml"), "--out", str(out), "--no-report", "--quiet"]) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["outputs"] == list(half_car().output_names)
    assert data["inputs"] == ["x_0f", "x_0r"]


def test_half_car_estimator_certificate_is_checked_and_bounds_the_box():
    """The leaky estimator law of the two-post problem is certified strictly over its box and `studio check`
    accepts the certificate; second way: the spectral radius on a dense grid of the box stays below the
    certified rate."""
    from studio.box import box_points
    from studio.discretize import discretize as disc
    from studio.loop import closed_loop_matrix
    from studio.pipeline import certify, check, design_of, plant_of, plants_of
    from studio.problem import load_problem

    problem = load_problem(PROBLEMS / "half_car_two_post.toml")
    cert = certify(problem, kinds=["smc_de"], find_gamma=False)
    res = check(cert)
    assert res.valid, res.verdict
    entry = cert.document()["controllers"]["smc_de"]
    assert entry["strict"] and 0.99 < entry["rate"] < 1.0
    sp = plant_of(problem)
    model, _ = plants_of(problem, sp)
    ctrl = design_of(problem, model).controllers["smc_de"]
    for pt in box_points(problem.box, problem.params_model, kind="grid", n=7):
        d = disc(sp, pt, problem.ts)
        lam = np.linalg.eigvals(closed_loop_matrix(d.A, d.B, d.C, ctrl))
        assert np.max(np.abs(lam)) < entry["rate"]
