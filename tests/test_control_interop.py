"""python-control interop: DiscretePlant <-> control.StateSpace/TransferFunction and Controller -> StateSpace,
checked against the matrices, by simulation (control.forced_response vs the package's lsim and a step loop) and,
for transfer functions, against the transfer function evaluated from its own polynomials."""

from dataclasses import dataclass

import control
import numpy as np
import pytest

from studio.discretize import DiscretePlant
from studio.errors import DesignError, DimensionError, ProblemError
from studio.loop import closed_loop
from studio.problem import ControllerSpec, SurfaceSpec
from studio.simulate import lsim
from studio.smc import Controller, build_controller, design_laws, surface_from_S
from studio.structure import canonical_form


def _forced(sys, w):
    T = np.arange(w.shape[0]) * sys.dt
    r = control.forced_response(sys, T, w.T, squeeze=False)
    return np.asarray(r.outputs).reshape(sys.noutputs, -1).T


def _controllers(model):
    cf = canonical_form(model.A, model.B, model.C)
    surf = surface_from_S(cf, [[0.123, 0.00058]], model.C, model.B)
    return {k: build_controller(k, cf, surf, np.array([[0.4]]), Ts=model.Ts) for k in ("smc", "smc_de", "smc_seo")}


# ---------------------------------------------------------------------------------------------- DiscretePlant


def test_plant_to_control(quarter_car_plants):
    model, _ = quarter_car_plants
    sys = model.to_control()
    assert isinstance(sys, control.StateSpace) and sys.dt == model.Ts
    for k in "ABCD":
        assert np.array_equal(getattr(sys, k), getattr(model, k))
    assert tuple(sys.state_labels) == model.state_names
    assert tuple(sys.input_labels) == model.input_names and tuple(sys.output_labels) == model.output_names
    u = np.random.default_rng(0).standard_normal((400, model.m)) * 1e-2
    y_ctrl = _forced(sys, u)
    y_pkg, _ = lsim(model.A, model.B, model.C, model.D, u)
    assert np.max(np.abs(y_ctrl - y_pkg)) <= 1e-12 * np.max(np.abs(y_pkg))


def test_plant_round_trip(quarter_car_plants):
    model, _ = quarter_car_plants
    back = DiscretePlant.from_control(model.to_control())
    for k in "ABCD":
        assert np.array_equal(getattr(back, k), getattr(model, k))
    assert back.Ts == model.Ts and back.method == "control"
    assert (back.state_names, back.input_names, back.output_names) == (
        model.state_names, model.input_names, model.output_names)


def test_generated_names_give_defaults():
    sys = control.ss([[0.5, 0.1], [0.0, 0.2]], [[1.0], [0.5]], [[1.0, 0.0]], [[0.0]], 0.01)
    plant = DiscretePlant.from_control(sys, method="identified")
    assert plant.state_names == ("x0", "x1") and plant.input_names == ("u0",) and plant.output_names == ("y0",)
    assert plant.method == "identified" and not plant.A.flags.writeable
    named = control.ss(sys.A, sys.B, sys.C, sys.D, 0.01, states=["pos", "vel"], inputs=["F"], outputs=["acc"])
    p2 = DiscretePlant.from_control(named)
    assert p2.state_names == ("pos", "vel") and p2.input_names == ("F",) and p2.output_names == ("acc",)


def _tf_value(num, den, z):
    return np.polyval(num, z) / np.polyval(den, z)


def _ss_value(plant, z):
    return plant.C @ np.linalg.solve(z * np.eye(plant.n) - plant.A, plant.B) + plant.D


def test_siso_transfer_function():
    num, den, dt = [0.3, 0.1, -0.05], [1.0, -0.9, 0.2], 0.01
    plant = DiscretePlant.from_control(control.tf(num, den, dt))
    assert plant.Ts == dt and plant.n == 2 and plant.state_names == ("x0", "x1")
    # the transfer function from its own polynomials on the unit circle
    for w in np.linspace(0.05, 3.0, 7):
        z = np.exp(1j * w)
        assert abs(_ss_value(plant, z)[0, 0] - _tf_value(num, den, z)) <= 1e-12
    # and in time: the difference equation den(q) y = num(q) u, against the package's simulator
    u = np.random.default_rng(1).standard_normal(300)
    y = np.zeros_like(u)
    for k in range(len(u)):
        past_u = sum(num[i] * u[k - i] for i in range(3) if k - i >= 0)
        y[k] = past_u - sum(den[i] * y[k - i] for i in (1, 2) if k - i >= 0)
    y_pkg, _ = lsim(plant.A, plant.B, plant.C, plant.D, u[:, None])
    assert np.max(np.abs(y_pkg[:, 0] - y)) <= 1e-12 * np.max(np.abs(y))


def test_mimo_transfer_function():
    num = [[[1.0, 0.2]], [[0.5]]]
    den = [[[1.0, -0.5]], [[1.0, -0.3, 0.1]]]
    plant = DiscretePlant.from_control(control.tf(num, den, 0.005))
    assert (plant.p, plant.m) == (2, 1)
    for w in (0.1, 1.0, 2.5):
        z = np.exp(1j * w)
        H = _ss_value(plant, z)
        assert abs(H[0, 0] - _tf_value(num[0][0], den[0][0], z)) <= 1e-10
        assert abs(H[1, 0] - _tf_value(num[1][0], den[1][0], z)) <= 1e-10


@pytest.mark.parametrize(
    "sys, match",
    [
        (control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), "continuous-time"),
        (control.tf([1.0], [1.0, 2.0]), "continuous-time"),
        (control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True), "no sampling time"),
        (np.eye(2), "expects a control.StateSpace or control.TransferFunction, got ndarray"),
        (control.tf([1.0, 0.0, 0.0], [1.0, 0.5], 0.01), "proper"),
    ],
)
def test_from_control_refuses(sys, match):
    with pytest.raises(ProblemError, match=match):
        DiscretePlant.from_control(sys)


# ------------------------------------------------------------------------------------------------- Controller


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
def test_controller_to_control(quarter_car_plants, kind):
    model, _ = quarter_car_plants
    c = _controllers(model)[kind]
    sys = c.to_control(output_names=model.output_names, input_names=model.input_names)
    assert sys.dt == c.Ts and sys.nstates == c.nc and sys.name == kind
    for a, b in zip("ABCD", (c.Ak, c.Bk, c.Ck, c.Dk)):
        assert np.array_equal(getattr(sys, a).reshape(b.shape), b)
    assert tuple(sys.input_labels) == ("e_body_velocity", "e_body_acceleration")
    assert tuple(sys.output_labels) == ("u_fb_x_0",)
    assert tuple(sys.state_labels) == tuple(f"xc{i}" for i in range(c.nc))
    e = np.random.default_rng(2).standard_normal((500, 2)) * [1e-2, 1.0]
    u_ctrl = _forced(sys, e)
    u_pkg, _ = lsim(c.Ak, c.Bk, c.Ck, c.Dk, e)
    x = np.zeros(c.nc)
    u_loop = []
    for k in range(len(e)):
        u_loop.append(c.Ck @ x + c.Dk @ e[k])
        x = c.Ak @ x + c.Bk @ e[k]
    scale = np.max(np.abs(u_pkg))
    assert np.max(np.abs(u_ctrl - u_pkg)) <= 1e-12 * scale
    assert np.max(np.abs(u_ctrl - np.array(u_loop))) <= 1e-12 * scale


def test_controller_default_names_and_checks(quarter_car_plants):
    model, _ = quarter_car_plants
    c = _controllers(model)["smc_de"]
    sys = c.to_control()
    assert tuple(sys.input_labels) == ("e_y0", "e_y1") and tuple(sys.output_labels) == ("u_fb_u0",)
    with pytest.raises(DimensionError, match="p = 2 errors"):
        c.to_control(output_names=["only_one"])
    with pytest.raises(DimensionError, match="p = 2 errors"):
        c.named(["only_one"], ["x_0"])
    with pytest.raises(DesignError, match="no anti-windup input"):
        c.to_control(anti_windup=True)


@dataclass(frozen=True)
class WithAntiWindup(Controller):
    Baw: np.ndarray | None = None


def test_controller_with_antiwindup_input():
    rng = np.random.default_rng(3)
    nc, p, m = 3, 2, 2
    A = rng.standard_normal((nc, nc))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    c = WithAntiWindup(kind="aw", Ak=A, Bk=rng.standard_normal((nc, p)), Ck=rng.standard_normal((m, nc)),
                       Dk=rng.standard_normal((m, p)), Ts=0.01, S=np.eye(m, p), Phi=np.zeros((m, m)),
                       Baw=rng.standard_normal((nc, m)))
    plain = c.to_control(output_names=["a", "b"], input_names=["F", "G"])
    assert tuple(plain.input_labels) == ("e_a", "e_b") and np.array_equal(plain.B, c.Bk)
    sys = c.to_control(output_names=["a", "b"], input_names=["F", "G"], anti_windup=True)
    assert tuple(sys.input_labels) == ("e_a", "e_b", "du_F", "du_G")
    N = 300
    e, du = rng.standard_normal((N, p)), rng.standard_normal((N, m))
    u_ctrl = _forced(sys, np.hstack([e, du]))
    x = np.zeros(nc)
    u_ref = []
    for k in range(N):
        u_ref.append(c.Ck @ x + c.Dk @ e[k])
        x = c.Ak @ x + c.Bk @ e[k] + c.Baw @ du[k]
    u_ref = np.array(u_ref)
    assert np.max(np.abs(u_ctrl - u_ref)) <= 1e-12 * np.max(np.abs(u_ref))


# ------------------------------------------------------------------------------------- the loop in python-control


def _design(model, anti_windup):
    spec = ControllerSpec(Phi=(0.4,), surface=SurfaceSpec(S=((0.123, 0.00058),)), anti_windup=anti_windup,
                          design="given")
    return design_laws(model, spec)


def test_design_names_the_laws(quarter_car_plants):
    """The laws of a design carry the model's names: to_control() has the plant's signals, and the
    anti-windup inputs only when asked."""
    model, _ = quarter_car_plants
    ctrls = _design(model, anti_windup=True).controllers
    for c in ctrls.values():
        K = c.to_control()
        assert tuple(K.input_labels) == tuple(f"e_{o}" for o in model.output_names) == (
            "e_body_velocity", "e_body_acceleration")
        assert tuple(K.output_labels) == tuple(f"u_fb_{u}" for u in model.input_names) == ("u_fb_x_0",)
        assert K.ninputs == model.p and K.noutputs == model.m
        K_aw = c.to_control(anti_windup=True)
        assert tuple(K_aw.input_labels) == tuple(K.input_labels) + ("du_x_0",)
        if c.nc:
            assert np.array_equal(K_aw.B[:, model.p:], c.Baw)
    assert np.any(ctrls["smc_de"].Baw != 0)
    with pytest.raises(DesignError, match="no anti-windup input"):
        _design(model, anti_windup=False).controllers["smc_de"].to_control(anti_windup=True)


def _step(A, B, C, N):
    """Step response of x[k+1] = A x + B w, y = C x (w = 1 from k = 0, x[0] = 0), the plain recursion."""
    x, out = np.zeros(A.shape[0]), []
    for _ in range(N):
        out.append(C @ x)
        x = A @ x + B
    return np.array(out)


def _eig_distance(a, b):
    """Largest distance from an eigenvalue of a to the nearest of b (both ways)."""
    a, b = np.sort_complex(np.asarray(a)), np.sort_complex(np.asarray(b))
    d = np.abs(a[:, None] - b[None, :])
    return max(d.min(axis=1).max(), d.min(axis=0).max())


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
def test_feedback_one_liner_is_studios_loop(quarter_car_plants, kind):
    """control.feedback(G, K, sign=+1) is studio.loop.closed_loop from u_ff to y (r = 0): the same
    eigenvalues and step response; the loop with the reference, built by names with interconnect, is its
    r -> y part."""
    model, _ = quarter_car_plants
    c = _design(model, anti_windup=True).controllers[kind]
    G, K = model.to_control(), c.to_control()
    loop = control.feedback(G, K, sign=+1)
    cl = closed_loop(model.A, model.B, model.C, c)
    n, m, p = model.n, model.m, model.p
    lam_ctrl, lam_pkg = np.linalg.eigvals(loop.A), np.linalg.eigvals(cl.A)
    assert lam_ctrl.size == lam_pkg.size == n + c.nc
    # the dead-beat observer's eigenvalue 0 is a Jordan block: rounding moves it by ~ sqrt(eps)
    assert _eig_distance(lam_ctrl, lam_pkg) <= 1e-6
    assert np.max(np.abs(loop.A - cl.A)) <= 1e-12 * np.max(np.abs(cl.A))  # same states [x; xc]
    N = 400
    T = np.arange(N) * model.Ts
    y_ctrl = np.asarray(control.step_response(loop, T, squeeze=False).outputs)[:, 0, :].T
    y_pkg = _step(cl.A, cl.B[:, 0], cl.C[:p], N)
    scale = np.max(np.abs(y_pkg), axis=0)
    assert np.all(scale > 0)
    assert np.max(np.abs(y_ctrl - y_pkg) / scale) <= 1e-9
    # the reference: e_y = y - r by name, u = u_ff + u_fb
    err = [control.summing_junction(inputs=[o, f"-r_{o}"], output=f"e_{o}") for o in model.output_names]
    drv = [control.summing_junction(inputs=[f"u_ff_{u}", f"u_fb_{u}"], output=u) for u in model.input_names]
    w_names = [f"u_ff_{u}" for u in model.input_names] + [f"r_{o}" for o in model.output_names]
    full = control.interconnect([G, K, *err, *drv], dt=model.Ts,
                                inplist=w_names,
                                outlist=list(model.output_names))
    assert _eig_distance(np.linalg.eigvals(full.A), lam_pkg) <= 1e-6
    assert np.max(np.abs(full.A - cl.A)) <= 1e-12 * np.max(np.abs(cl.A))
    for j in range(m + p):  # w = [u_ff; r], the inputs of closed_loop
        y_w = np.asarray(control.step_response(full, T, input=j, squeeze=False).outputs)[:, 0, :].T
        y_w_pkg = _step(cl.A, cl.B[:, j], cl.C[:p], N)
        assert np.max(np.abs(y_w - y_w_pkg) / np.max(np.abs(y_w_pkg), axis=0)) <= 1e-9
