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
