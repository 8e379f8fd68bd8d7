"""The servo actuator in the plant and the computation delay of the sampled plant, each checked a second way:
the sampled servo plant against scipy's ZOH of a series connection written out by hand, the delay against a
step-by-step shift of the drive, the schema's refusals."""

import math

import numpy as np
import pytest
import scipy.signal as ss
from conftest import MODEL, TS

from studio.discretize import delayed, discretize, zoh
from studio.errors import ProblemError
from studio.lti import lsim
from studio.plant import full_car, half_car, quarter_car, symbolic_plant, with_actuator
from studio.problem import parse_problem

SERVO = {"f_act": 30.0, "zeta_act": 0.7}


def _servo_by_hand(Ap, Bp, Cp, f, zeta):
    """Series connection: the servo's position drives the plant (written without studio)."""
    w = 2 * math.pi * f
    n, m = Bp.shape
    A = np.zeros((n + 2, n + 2))
    A[:n, :n] = Ap
    A[:n, n] = Bp[:, 0]
    A[n, n + 1] = 1.0
    A[n + 1, n], A[n + 1, n + 1] = -w * w, -2 * zeta * w
    B = np.zeros((n + 2, 1))
    B[n + 1, 0] = w * w
    return A, B, np.hstack([Cp, np.zeros((Cp.shape[0], 2))])


def test_servo_quarter_car_matches_cont2discrete_of_the_series_connection():
    sp = with_actuator(quarter_car())
    assert sp.param_names[-2:] == ("f_act", "zeta_act") and sp.n == 6
    assert dict(sp.param_units)["f_act"] == "Hz"
    params = dict(MODEL) | SERVO
    Ac, Bc, C = sp.matrices(params)
    A0, B0, C0 = _servo_by_hand(*quarter_car().matrices(MODEL), SERVO["f_act"], SERVO["zeta_act"])
    assert np.allclose(Ac, A0, rtol=1e-13, atol=1e-9) and np.allclose(Bc, B0) and np.allclose(C, C0)
    d = discretize(sp, params, TS)
    Ad, Bd, Cd, _, _ = ss.cont2discrete((A0, B0, C0, np.zeros((2, 1))), TS, method="zoh")
    assert np.allclose(d.A, Ad, rtol=1e-12, atol=1e-13) and np.allclose(d.B, Bd, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("f, zeta", [(25.0, 0.5), (45.0, 0.9)])
def test_servo_alone_has_unit_dc_gain_and_its_two_poles(f, zeta):
    sp = with_actuator(quarter_car())
    Ac, Bc, _ = sp.matrices(dict(MODEL) | {"f_act": f, "zeta_act": zeta})
    Aa, Ba = Ac[4:, 4:], Bc[4:]
    assert np.allclose(Ac[4:, :4], 0)  # the specimen does not load the servo's displacement loop
    assert -(np.linalg.solve(Aa, Ba))[0, 0] == pytest.approx(1.0, rel=1e-12)
    w = 2 * math.pi * f
    lam = np.sort_complex(np.linalg.eigvals(Aa))
    ref = np.sort_complex(np.roots([1, 2 * zeta * w, w * w]))
    assert np.allclose(lam, ref, rtol=1e-10)
    # sampled: the DC gain stays 1 (ZOH keeps it), from scipy's ZOH of the transfer function
    num, den, _ = ss.cont2discrete(([w * w], [1, 2 * zeta * w, w * w]), TS, method="zoh")
    assert np.polyval(np.ravel(num), 1.0) / np.polyval(den, 1.0) == pytest.approx(1.0, rel=1e-10)
    Ad, Bd = zoh(Aa, Ba, TS)
    assert (np.linalg.solve(np.eye(2) - Ad, Bd))[0, 0] == pytest.approx(1.0, rel=1e-10)


def test_per_drive_servo_parameters_of_the_vehicles():
    fc = with_actuator(full_car(), per_drive=True)
    assert fc.n == 14 + 8 and fc.param_names[-8:] == (
        "f_act_fl", "zeta_act_fl", "f_act_fr", "zeta_act_fr", "f_act_rl", "zeta_act_rl", "f_act_rr", "zeta_act_rr")
    hc = with_actuator(half_car())
    assert hc.param_names[-2:] == ("f_act", "zeta_act") and hc.state_names[-4:] == ("x_af", "xdot_af", "x_ar",
                                                                                     "xdot_ar")
    with pytest.raises(ProblemError, match="one drive"):
        with_actuator(quarter_car(), per_drive=True)


def test_per_drive_servo_of_the_rear_post_acts_on_the_rear_drive_only():
    base = half_car()
    hc = with_actuator(base, per_drive=True)
    from studio.plant import HALF_CAR_PARAMS

    p = dict(zip(HALF_CAR_PARAMS, [600, 900, 1.2, 1.4, 2e4, 2.2e4, 1500, 1500, 40, 45, 2e5, 2e5]))
    p |= {"f_act_f": 20.0, "zeta_act_f": 0.6, "f_act_r": 50.0, "zeta_act_r": 0.8}
    Ac, Bc, _ = hc.matrices(p)
    w_r = 2 * math.pi * 50.0
    assert Ac[-1, -2] == pytest.approx(-w_r * w_r) and Bc[-1, 1] == pytest.approx(w_r * w_r) and Bc[-1, 0] == 0


@pytest.mark.parametrize("k", [1, 3])
def test_delay_is_a_shift_of_the_drive(k):
    d = discretize(with_actuator(quarter_car()), dict(MODEL) | SERVO, TS)
    A, B, C = delayed(d.A, d.B, d.C, k)
    assert A.shape == (d.n + k, d.n + k)
    u = np.random.default_rng(1).standard_normal((300, 1))
    y, _ = lsim(A, B, C, None, u)
    shifted = np.vstack([np.zeros((k, 1)), u[:-k]])
    y_ref = np.zeros_like(y)
    x = np.zeros(d.n)
    for t in range(u.shape[0]):  # step by step, the drive applied k samples late
        y_ref[t] = d.C @ x
        x = d.A @ x + d.B @ shifted[t]
    assert np.allclose(y, y_ref, rtol=1e-12, atol=1e-15)
    assert np.allclose(C @ B, 0) and not np.allclose(C @ np.linalg.matrix_power(A, k) @ B, 0)


def _problem(plant_extra: dict, model_extra: dict, **sections):
    data = {
        "problem": {"name": "servo"},
        "plant": {"builder": "quarter_car", "outputs": ["body_velocity", "body_acceleration"], "ts": TS}
        | plant_extra,
        "parameters": {"model": dict(MODEL) | model_extra},
    } | sections
    return parse_problem(data)


def test_schema_of_the_actuator_keys():
    pr = _problem({"actuator": "servo", "delay_samples": 1}, SERVO)
    sp = symbolic_plant(pr.plant, pr.parameters)
    assert sp.delay_samples == 1 and sp.sampled_state_names[-1] == "x_0_d1"
    d = discretize(sp, pr.params_model, TS)
    assert d.n == 7 and d.state_names[-1] == "x_0_d1"
    with pytest.raises(ProblemError, match="choose from"):
        _problem({"actuator": "hydraulic"}, SERVO)
    with pytest.raises(ProblemError, match=r"missing \['zeta_act'\].*damping ratio"):
        pr = _problem({"actuator": "servo"}, {"f_act": 30.0})
        symbolic_plant(pr.plant, pr.parameters)
    with pytest.raises(ProblemError, match="actuator = 'servo'"):
        pr = _problem({}, SERVO)
        symbolic_plant(pr.plant, pr.parameters)
    with pytest.raises(ProblemError, match="needs actuator = 'servo'"):
        _problem({"actuator_parameters": "per_drive"}, {})
    with pytest.raises(ProblemError, match="integer"):
        _problem({"delay_samples": 0.5}, {})
    with pytest.raises(ProblemError, match=">= 0"):
        _problem({"delay_samples": -1}, {})


def test_matrix_plants_write_their_actuator_themselves():
    data = {"problem": {"name": "m"},
            "plant": {"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]], "outputs": ["y"], "ts": TS, "actuator": "servo"},
            "parameters": {"model": {}}}
    with pytest.raises(ProblemError, match="writes its actuator states"):
        parse_problem(data)


def test_servo_parameters_must_be_positive():
    from studio.plant import check_physical

    sp = with_actuator(quarter_car())
    with pytest.raises(ProblemError, match="f_act = -3 Hz"):
        check_physical(sp, dict(MODEL) | {"f_act": -3.0, "zeta_act": 0.7}, where="[parameters.model]")


# ------------------------------------------------------------------------------- the method with the servo

RIG_SERVO = dict(MODEL) | {"f_act": 35.0, "zeta_act": 0.7}


def _servo_model(outputs):
    from studio.structure import canonical_form

    sp = with_actuator(quarter_car(outputs=[o for o in outputs if not o.startswith("actuator_")]), outputs=outputs)
    d = discretize(sp, RIG_SERVO, TS)
    return d, canonical_form(d.A, d.B, d.C)


def test_single_output_zeros_match_scipy_and_leave_the_unit_circle():
    from studio.smc import single_output_zeros

    d, cf = _servo_model(("body_velocity", "body_acceleration"))
    import control

    zs = single_output_zeros(cf)
    for i, z in enumerate(zs):  # a second way: python-control's zeros of the plant in its own coordinates
        ref = control.ss(d.A, d.B, d.C[i : i + 1], 0, TS).zeros()
        assert np.sort(np.abs(z)) == pytest.approx(np.sort(np.abs(ref)), rel=1e-5, abs=1e-6)
    assert np.abs(zs[0]).max() > 6 and np.abs(zs[1]).max() > 2  # sampling zeros of relative degree 4 and 3


def test_no_surface_of_body_outputs_slides_stably_behind_a_servo():
    import control

    from studio.errors import DesignError
    from studio.smc import design_surface

    _, cf = _servo_model(("body_velocity", "body_acceleration"))
    with pytest.raises(DesignError, match="outside the unit circle.*sampling zeros.*actuator_velocity"):
        design_surface(cf, radius=0.3)
    # a second way: the sliding modes of sigma = s y are the zeros of that square-down; a dense scan of the
    # directions s finds none with all its zeros (z = 1 aside) inside the unit circle
    best = np.inf
    for t in np.linspace(0, np.pi, 721)[:-1]:
        c = np.array([np.cos(t), np.sin(t)]) @ cf.C
        if abs(float((c @ cf.B)[0])) < 1e-9:
            continue
        z = control.ss(cf.A, cf.B, c[None, :], 0, TS).zeros()
        z = z[np.abs(z - 1) > 1e-5]
        best = min(best, float(np.abs(z).max()))
    assert best > 1.5


def test_servo_outputs_give_a_stable_surface_and_stable_loops_over_the_box_corners():
    import dataclasses
    import itertools

    from studio.loop import closed_loop_matrix
    from studio.problem import ControllerSpec, ObserverSpec, SurfaceSpec
    from studio.smc import design_laws

    outs = ("body_velocity", "body_acceleration", "actuator_displacement", "actuator_velocity")
    d, cf = _servo_model(outs)
    spec = dataclasses.replace(ControllerSpec(), design="given", surface=SurfaceSpec(radius="auto"), Phi=(0.5,),
                               observer=ObserverSpec(radius=0.8))
    des = design_laws(d, spec)
    assert cf.r == 0 and np.abs(des.surface.eigenvalues).max() < 0.99
    sp = with_actuator(quarter_car(), outputs=outs)
    box = {"m_c": (200.0, 300.0), "f_act": (25.0, 45.0), "zeta_act": (0.5, 0.9)}
    for corner in itertools.product(*box.values()):
        q = discretize(sp, RIG_SERVO | dict(zip(box, corner)), TS)
        for kind, K in des.controllers.items():
            lam = np.linalg.eigvals(closed_loop_matrix(q.A, q.B, q.C, K))
            assert np.abs(lam).max() < 1.0, (kind, corner)


def test_a_loop_that_grows_is_refused_before_it_runs():
    import dataclasses

    from studio.errors import DesignError
    from studio.pipeline import check_loops_stable
    from studio.problem import ControllerSpec, SurfaceSpec
    from studio.smc import design_laws

    d, _ = _servo_model(("body_velocity", "body_acceleration", "actuator_velocity"))
    spec = dataclasses.replace(ControllerSpec(), kinds=("smc",), design="given", surface=SurfaceSpec(radius="auto"))
    des = design_laws(d, spec)  # the sliding motion is stable (0.79), the loop of (19) is not
    assert np.abs(des.surface.movable).max() < 0.9
    with pytest.raises(DesignError, match=r"smc at \[parameters.model\]: spectral radius 2\."):
        check_loops_stable(des.controllers, d)


def test_structured_slack_lmi_with_many_vertices_solves():
    from studio.lmi.synthesis import sof_structured_slack

    rng = np.random.default_rng(0)
    A = [0.5 * np.eye(4) + 0.05 * rng.standard_normal((4, 4)) for _ in range(60)]  # 60 x 20 > 1000 entries
    B = [rng.standard_normal((4, 1)) for _ in range(60)]
    res = sof_structured_slack(A, B, 1, radius=0.995)
    assert res["status"] == "optimal" and res["feasible"]
    K = res["K"]
    Ct = np.array([[0, 0, 0, 1.0]])
    assert max(np.abs(np.linalg.eigvals(a + b @ K @ Ct)).max() for a, b in zip(A, B)) < 0.995


@pytest.mark.parametrize("k", [0, 2])
def test_feed_forward_inverts_the_servo_and_the_delay_and_the_laws_refuse_the_delay(k):
    from studio import pipeline
    from studio.errors import StructureError
    from studio.lti import lsim as lsim_

    data = {"problem": {"name": "servo_delay"},
            "plant": {"builder": "quarter_car", "outputs": ["body_velocity", "body_acceleration"], "ts": TS,
                      "actuator": "servo", "delay_samples": k},
            "parameters": {"model": dict(RIG_SERVO)},
            "target": {"kind": "iso8608", "road_class": "C", "speed": 20.0, "length": 5.0, "seed": 1},
            "controller": {"kinds": []}}
    res = pipeline.run(parse_problem(data))
    assert res.model.n == 6 + k and min(res.metrics["ff"]["vaf"]) > 99.99
    # the drive played step by step through the undelayed servo plant, shifted by k samples, tracks as well
    d0 = discretize(with_actuator(quarter_car()), RIG_SERVO, TS)
    u = np.asarray(res.drive.u_ff)
    y, _ = lsim_(d0.A, d0.B, d0.C, None, np.vstack([np.zeros((k, 1)), u[: u.shape[0] - k]]))
    assert np.allclose(y, res.simulations["ff"].y, rtol=1e-9, atol=1e-12)
    if k:
        data["controller"] = {"kinds": ["smc"]}
        with pytest.raises(StructureError, match="delay_samples = 2.*CB = 0"):
            pipeline.run(parse_problem(data))


def test_verify_actuator_puts_a_servo_into_the_rig_only():
    from studio.problem import VerifyActuatorSpec, VerifySpec
    from studio.verify import rig_plant, verify_over_box

    sp = quarter_car()
    settings = VerifySpec(points=(), actuator=VerifyActuatorSpec(f_act=30.0, zeta_act=0.7, delay_samples=1))
    rp, over = rig_plant(sp, settings)
    assert over == {"f_act": 30.0, "zeta_act": 0.7} and rp.n == 6 and rp.delay_samples == 1
    # a plant with a servo keeps it and gets the rig's values (per drive: every drive)
    hp, hover = rig_plant(with_actuator(half_car(), per_drive=True), settings)
    assert set(hover) == {"f_act_f", "zeta_act_f", "f_act_r", "zeta_act_r"} and hp.n == 12
    # the verifier's run equals a step-by-step run of the servo plant with the drive one sample late
    u = np.random.default_rng(2).standard_normal((400, 1)) * 1e-3
    d0 = discretize(with_actuator(sp), dict(MODEL) | over, TS)
    y_ref, _ = lsim(d0.A, d0.B, d0.C, None, np.vstack([np.zeros((1, 1)), u[:-1]]))
    ver = verify_over_box(sp, {"ff": None}, u, y_ref, ts=TS, box={}, model_params=MODEL, system_params=MODEL,
                          settings=settings)
    assert ver.points[0]["f_act"] == 30.0
    assert min(ver.metrics["ff"].vaf[0]) == pytest.approx(100.0, abs=1e-9)
    ideal = verify_over_box(sp, {"ff": None}, u, y_ref, ts=TS, box={}, model_params=MODEL, system_params=MODEL,
                            settings=VerifySpec(points=()))
    assert max(ideal.metrics["ff"].vaf[0]) < 99.0  # without the rig's servo the same drive misses its response


def test_schema_of_verify_actuator():
    base = {"problem": {"name": "v"},
            "plant": {"builder": "quarter_car", "outputs": ["body_velocity", "body_acceleration"], "ts": TS},
            "parameters": {"model": dict(MODEL)}}
    pr = parse_problem(base | {"verify": {"actuator": {"f_act": 30.0, "zeta_act": 0.7}}})
    assert pr.verify.actuator.f_act == 30.0 and pr.verify.actuator.delay_samples == 0 and pr.verify.has_rig_effects
    with pytest.raises(ProblemError, match=r"missing \['zeta_act'\]"):
        parse_problem(base | {"verify": {"actuator": {"f_act": 30.0}}})
    with pytest.raises(ProblemError, match="unknown key"):
        parse_problem(base | {"verify": {"actuator": {"f_act": 30.0, "zeta_act": 0.7, "omega": 3}}})
    with pytest.raises(ProblemError, match="positive"):
        parse_problem(base | {"verify": {"actuator": {"f_act": 0.0, "zeta_act": 0.7}}})


def test_actuator_margin_against_a_dense_grid():
    import dataclasses

    from studio.loop import closed_loop_matrix
    from studio.problem import ControllerSpec, SurfaceSpec
    from studio.smc import design_laws
    from studio.verify import MARGIN_F_RTOL, actuator_margin

    sp = quarter_car()  # the paper's design, no servo in the model
    d = discretize(sp, MODEL, TS)
    des = design_laws(d, dataclasses.replace(ControllerSpec(), kinds=("smc",), design="given",
                                             surface=SurfaceSpec(radius=0.3), Phi=(0.0,)))
    K = des.controllers["smc"]
    pts = [dict(MODEL), dict(MODEL) | {"m_c": 300.0}]
    mg = actuator_margin(sp, K, pts, ts=TS, zetas=(0.5, 0.9))
    assert mg["f_min"] is not None and 1.0 < mg["f_min"] < 1000.0
    servo = with_actuator(sp)

    def stable(f):
        for z in (0.5, 0.9):
            for pt in pts:
                q = discretize(servo, pt | {"f_act": f, "zeta_act": z}, TS)
                if np.abs(np.linalg.eigvals(closed_loop_matrix(q.A, q.B, q.C, K))).max() > 1 + 1e-9:
                    return False
        return True

    grid = np.geomspace(mg["f_min"] / 3, min(3 * mg["f_min"], 1000.0), 120)
    ok = np.array([stable(f) for f in grid])
    lowest = grid[np.argmax(ok)]  # the lowest stable bandwidth of the grid; every one above it is stable
    assert ok[np.argmax(ok):].all()
    assert lowest == pytest.approx(mg["f_min"], rel=3 * MARGIN_F_RTOL + np.log(grid[1] / grid[0]))
    # the delay margin: the ideal actuator with k samples of delay, step by step
    def radius(k):
        return max(np.abs(np.linalg.eigvals(closed_loop_matrix(x.A, x.B, x.C, K))).max()
                   for x in (discretize(dataclasses.replace(sp, delay_samples=k), pt, TS) for pt in pts))

    assert all(radius(k) <= 1 + 1e-9 for k in range(mg["max_delay"] + 1))
    q = discretize(dataclasses.replace(sp, delay_samples=mg["max_delay"] + 1), pts[0], TS)
    q1 = discretize(dataclasses.replace(sp, delay_samples=mg["max_delay"] + 1), pts[1], TS)
    assert max(np.abs(np.linalg.eigvals(closed_loop_matrix(x.A, x.B, x.C, K))).max() for x in (q, q1)) > 1 + 1e-9
