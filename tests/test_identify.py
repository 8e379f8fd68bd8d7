"""Subspace identification (studio.identify, paper.md step 1).

Noise-free records of random stable MIMO systems must give the true transfer function (compared on a
frequency grid and by Markov parameters, since the realisation is unique only up to similarity) to 1e-6
of its peak, with the true order found by the gap rule; PO-MOESP is cross-checked against the N4SID
state-sequence route and against an analytic first-order case; with 5 % sensor noise the free-run VAF
on a separate validation record is at least 99 %.
"""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from studio.errors import DimensionError, StructureError, StudioError, TargetError
from studio.figures import plot_validation
from studio.frf import frf_of_model
from studio.identify import (
    IdentificationError,
    fit_initial_state,
    identify,
    select_order,
    to_discrete_plant,
    validate,
)
from studio.io.identification import load_model, plant_fragment, save_model
from studio.lti import lsim
from studio.metrics import vaf

TS = 0.01
FREQS = np.linspace(0.0, 0.5 / TS, 301)


def random_stable(n, m, p, rng, radius=0.85):
    """Random real (A, B, C) with poles of modulus in [0.3, radius] (well excited by white noise)."""
    A = np.zeros((n, n))
    i = 0
    while i < n:
        if i < n - 1 and rng.random() < 0.6:
            r, th = rng.uniform(0.3, radius), rng.uniform(0.2, 2.8)
            A[i:i + 2, i:i + 2] = r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            i += 2
        else:
            A[i, i] = rng.choice([-1, 1]) * rng.uniform(0.3, radius)
            i += 1
    T = rng.standard_normal((n, n))
    return np.linalg.solve(T, A @ T), rng.standard_normal((n, m)), rng.standard_normal((p, n))


def simulate_loop(A, B, C, D, u, x0=None):
    x = np.zeros(A.shape[0]) if x0 is None else np.array(x0, dtype=float)
    y = np.empty((u.shape[0], C.shape[0]))
    for k in range(u.shape[0]):
        y[k] = C @ x + D @ u[k]
        x = A @ x + B @ u[k]
    return y


def markov(A, B, C, D, k):
    out = [D]
    M = B
    for _ in range(k):
        out.append(C @ M)
        M = A @ M
    return np.array(out)


def rel_frf_error(model, A, B, C, D):
    Ht = frf_of_model(A, B, C, D, ts=TS, freqs=FREQS)
    return np.abs(model.frf(FREQS) - Ht).max() / np.abs(Ht).max()


# (n, m, p, with D, seed): SISO, SIMO, square MIMO, non-square MIMO with feedthrough
CASES = [(3, 1, 1, False, 1), (4, 1, 2, False, 2), (6, 2, 2, False, 3), (5, 2, 3, True, 4)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"n{c[0]}m{c[1]}p{c[2]}{'D' if c[3] else ''}")
def noise_free(request):
    n, m, p, with_d, seed = request.param
    rng = np.random.default_rng(seed)
    A, B, C = random_stable(n, m, p, rng)
    D = rng.standard_normal((p, m)) if with_d else np.zeros((p, m))
    u = rng.standard_normal((2000, m))
    y = simulate_loop(A, B, C, D, u)
    return dict(A=A, B=B, C=C, D=D, u=u, y=y, n=n, rng=rng)


def test_noise_free_transfer_function_order_and_markov(noise_free):
    c = noise_free
    mod = identify(c["u"], c["y"], ts=TS, horizon=8)
    assert mod.order == c["n"] and mod.order_selected == "gap"
    assert rel_frf_error(mod, c["A"], c["B"], c["C"], c["D"]) < 1e-6
    h_true = markov(c["A"], c["B"], c["C"], c["D"], 30)
    h_est = markov(mod.A, mod.B, mod.C, mod.D, 30)
    assert np.abs(h_est - h_true).max() < 1e-6 * np.abs(h_true).max()
    # the similarity-invariant poles agree too
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(mod.A)),
                               np.sort_complex(np.linalg.eigvals(c["A"])), atol=1e-8)
    assert np.all(mod.fit_vaf > 100 - 1e-8)
    # D: kept where the system has one, exactly zero (and recorded) where it has none
    if np.any(c["D"]):
        assert mod.feedthrough == "estimated"
        np.testing.assert_allclose(mod.D, c["D"], atol=1e-8)
        with pytest.raises(StructureError, match="feedthrough"):
            to_discrete_plant(mod)
    else:
        assert mod.feedthrough == "zero" and not np.any(mod.D)
        assert np.all(mod.d_ratio < 1e-8)
        plant = to_discrete_plant(mod)
        assert plant.method == "identified" and plant.n == c["n"]


def test_moesp_and_n4sid_agree(noise_free):
    """Second implementation on the same data: the N4SID state-sequence route shares only the LQ step."""
    c = noise_free
    a = identify(c["u"], c["y"], ts=TS, horizon=8, method="moesp")
    b = identify(c["u"], c["y"], ts=TS, horizon=8, method="n4sid")
    assert b.order == a.order == c["n"]
    Ha, Hb = a.frf(FREQS), b.frf(FREQS)
    assert np.abs(Ha - Hb).max() < 1e-6 * np.abs(Ha).max()
    assert rel_frf_error(b, c["A"], c["B"], c["C"], c["D"]) < 1e-6


def test_analytic_first_order():
    """y[k+1] = a y[k] + b u[k]: the identified pole is a and H(1) = b / (1 - a)."""
    a, b = 0.8, 0.5
    rng = np.random.default_rng(0)
    u = rng.standard_normal((600, 1))
    y = simulate_loop(np.array([[a]]), np.array([[b]]), np.eye(1), np.zeros((1, 1)), u)
    for method in ("moesp", "n4sid"):
        mod = identify(u, y, ts=TS, horizon=5, method=method)
        assert mod.order == 1
        assert abs(mod.A[0, 0] - a) < 1e-10
        assert abs(mod.C[0, 0] * mod.B[0, 0] - b) < 1e-10
        assert abs(mod.frf([0.0])[0, 0, 0] - b / (1 - a)) < 1e-9


@pytest.mark.parametrize("seed, n, m, p", [(11, 4, 1, 2), (12, 4, 2, 2), (13, 5, 2, 3)])
def test_noisy_validation_vaf_at_least_99(seed, n, m, p):
    """White sensor noise at 5 % of each output's RMS on both records (VAF ceiling 99.75 %): the gap rule
    still finds the true order, and free-run VAF on the separate validation record is >= 99 %."""
    rng = np.random.default_rng(seed)
    A, B, C = random_stable(n, m, p, rng)
    D = np.zeros((p, m))
    N = 4000
    u, uv = rng.standard_normal((N, m)), rng.standard_normal((N, m))
    y, yv = simulate_loop(A, B, C, D, u), simulate_loop(A, B, C, D, uv)
    level = 0.05
    y = y + level * y.std(axis=0) * rng.standard_normal(y.shape)
    yv_noisy = yv + level * yv.std(axis=0) * rng.standard_normal(yv.shape)
    mod = identify(u, y, ts=TS, horizon=10)
    assert mod.order == n
    assert mod.feedthrough == "zero"
    val = validate(mod, uv, yv_noisy)
    assert np.all(val.vaf >= 99.0), val.vaf
    np.testing.assert_array_equal(val.vaf, vaf(val.y, val.yhat))  # measured first: var(measured) divides
    assert np.all(val.vaf <= 100 * (1 - level**2 / (1 + level**2)) + 0.1)  # cannot beat the noise
    # against the noise-free validation output the model is better still
    assert np.all(vaf(yv, lsim(mod.A, mod.B, mod.C, mod.D, uv)[0]) >= 99.9)
    assert rel_frf_error(mod, A, B, C, D) < 0.02
    # the H1 estimate of the validation record lies on the model where coherence is high
    good = val.frf.coherence.min(axis=1) > 0.95
    err = np.abs(val.frf.H - val.H_model)[good].max() / np.abs(val.H_model).max()
    assert err < 0.1


def test_order_override_and_select_order_rule():
    rng = np.random.default_rng(5)
    A, B, C = random_stable(4, 1, 2, rng)
    u = rng.standard_normal((1500, 1))
    y = simulate_loop(A, B, C, np.zeros((2, 1)), u)
    mod = identify(u, y, ts=TS, order=2, horizon=6)
    assert mod.order == 2 and mod.order_selected == "given"
    # gap rule: last ratio >= gap, rounding floor at 1e-12 sigma_1
    assert select_order([335, 200, 61, 2.5, 0.165, 0.161, 0.155]) == 4  # largest ratio would say 3
    assert select_order([10, 9, 1e-15, 1e-17, 1e-30]) == 2
    assert select_order([5, 2.0, 1.9, 1.8]) == 1  # no ratio >= 3: the largest one
    assert select_order([100, 10, 1, 0.1], max_order=2) == 2
    with pytest.raises(IdentificationError):
        select_order([1.0])


def test_initial_state_fit_recovers_x0():
    """The least-squares x0 of a noise-free record is the true one (the model simulated by the recursion
    written out above, not by the simulator the fit uses)."""
    rng = np.random.default_rng(6)
    A, B, C = random_stable(5, 2, 3, rng, radius=0.95)
    D = rng.standard_normal((3, 2))
    u = rng.standard_normal((3000, 2))
    x0 = rng.standard_normal(5)
    y = simulate_loop(A, B, C, D, u, x0)
    np.testing.assert_allclose(fit_initial_state(A, B, C, D, u, y), x0, atol=1e-9)


def test_feedthrough_options():
    rng = np.random.default_rng(7)
    A, B, C = random_stable(3, 1, 2, rng)
    u = rng.standard_normal((1500, 1))
    y = simulate_loop(A, B, C, np.zeros((2, 1)), u)
    est = identify(u, y, ts=TS, horizon=6, feedthrough="estimate")
    assert est.feedthrough == "estimated" and np.abs(est.D).max() < 1e-9
    zero = identify(u, y, ts=TS, horizon=6, feedthrough="zero")
    assert zero.feedthrough == "zero" and not np.any(zero.D)
    # a real feedthrough is not zeroed by "auto"; imposing D = 0 then costs fit
    D = np.array([[0.0], [0.5]])
    yd = simulate_loop(A, B, C, D, u)
    auto = identify(u, yd, ts=TS, horizon=6)
    assert auto.feedthrough == "estimated" and auto.d_ratio[1] > 0.01 and auto.d_ratio[0] < 1e-9
    np.testing.assert_allclose(auto.D, D, atol=1e-9)
    forced = identify(u, yd, ts=TS, horizon=6, order=3, feedthrough="zero")
    assert forced.fit_vaf[1] < 95.0  # measured 93.0 % against 100 %


def test_save_load_fragment_and_figure(tmp_path):
    rng = np.random.default_rng(8)
    A, B, C = random_stable(4, 1, 2, rng)
    u = rng.standard_normal((2000, 1))
    y = simulate_loop(A, B, C, np.zeros((2, 1)), u)
    mod = identify(u, y, ts=TS, horizon=8, input_names=["x_0"], output_names=["v", "a"])
    path = tmp_path / "model.npz"
    save_model(mod, path)
    with np.load(path) as z:
        assert {"A", "B", "C", "D", "Ts"} <= set(z.files)
        assert float(z["Ts"]) == TS
    back = load_model(path)
    np.testing.assert_array_equal(back.A, mod.A)
    assert back.output_names == ("v", "a") and back.feedthrough == "zero"
    frag = tomllib.loads(plant_fragment(mod, record="rec.csv"))
    np.testing.assert_allclose(np.array(frag["plant"]["discrete"]["A"]), mod.A, rtol=1e-15)
    assert frag["plant"]["outputs"] == ["v", "a"] and frag["plant"]["ts"] == TS
    val = validate(mod, u, y)
    png = tmp_path / "validation.png"
    plot_validation(val, png, true_model=(A, B, C, None), title="test", output_units=["m/s", "m/s^2"],
                    input_units=["m"])
    assert png.stat().st_size > 10_000
    import struct

    w, h = struct.unpack(">II", png.read_bytes()[16:24])
    assert 1 / 3 <= w / h <= 3, (w, h)  # a page-sized shape, not a strip


def test_write_identification_folder(tmp_path):
    """The studio identify folder: the figure only when a plotter is passed (figures sit above files), the
    JSON's VAF the model's and the validation's, the model file loading back bit for bit."""
    import json

    from studio.io.identification import write_identification

    rng = np.random.default_rng(10)
    A, B, C = random_stable(3, 1, 2, rng)
    u = rng.standard_normal((1500, 1))
    y = simulate_loop(A, B, C, np.zeros((2, 1)), u)
    mod = identify(u, y, ts=TS, horizon=6)
    val = validate(mod, u, y)
    bare = write_identification(mod, val, tmp_path / "bare")
    assert bare["files"] == ["model.npz", "plant.toml", "identification.json"]
    assert not (tmp_path / "bare" / "validation.png").exists()
    full = write_identification(mod, val, tmp_path / "full", plot=plot_validation, true_model=(A, B, C, None))
    assert full["files"] == ["model.npz", "plant.toml", "validation.png", "identification.json"]
    assert (tmp_path / "full" / "validation.png").stat().st_size > 10_000
    on_disk = json.loads((tmp_path / "full" / "identification.json").read_text())
    assert on_disk["fit_vaf"] == mod.fit_vaf.tolist() and on_disk["validation_vaf"] == val.vaf.tolist()
    assert max(on_disk["frf_error_vs_true"]) < 1e-6
    np.testing.assert_array_equal(load_model(tmp_path / "full" / "model.npz").B, mod.B)


def test_algorithm_module_imports_nothing_above_it():
    """identify.py is the algorithm: no import (module- or function-level) of files, figures or orchestration."""
    import ast

    import studio.identify

    tree = ast.parse(Path(studio.identify.__file__).read_text())
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    above = ("studio.io", "studio.figures", "studio.pipeline", "studio.report", "studio.html", "studio.cli",
             "matplotlib")
    assert not [m for m in names if m and m.startswith(above)], names
    assert "studio.lti" in names and "studio.metrics" in names  # the one simulator, the one VAF


@pytest.mark.parametrize(
    "case, exc, match",
    [
        ("u 1-D", DimensionError, r"reshape\(-1, 1\)"),
        ("length mismatch", DimensionError, "samples but y has"),
        ("NaN", TargetError, "NaN"),
        ("ts", TargetError, "positive sampling time"),
        ("too short", IdentificationError, "too few"),
        ("order too high", IdentificationError, "horizon"),
        ("method", IdentificationError, "method"),
        ("feedthrough", IdentificationError, "feedthrough"),
        ("order type", IdentificationError, "positive integer"),
        ("constant output", TargetError, "constant"),
        ("names", DimensionError, "names"),
    ],
)
def test_bad_input(case, exc, match):
    rng = np.random.default_rng(9)
    u = rng.standard_normal((500, 1))
    y = rng.standard_normal((500, 2))
    kw = dict(ts=TS, horizon=5)
    if case == "u 1-D":
        u = u[:, 0]
    elif case == "length mismatch":
        y = y[:-3]
    elif case == "NaN":
        u[10, 0] = np.nan
    elif case == "ts":
        kw["ts"] = -0.1
    elif case == "too short":
        kw["horizon"] = 40
    elif case == "order too high":
        kw["order"] = 20
    elif case == "method":
        kw["method"] = "arx"
    elif case == "feedthrough":
        kw["feedthrough"] = "maybe"
    elif case == "order type":
        kw["order"] = 2.5
    elif case == "constant output":
        y[:, 1] = 0.0
    elif case == "names":
        kw["output_names"] = ["only_one"]
    with pytest.raises(exc, match=match) as info:
        identify(u, y, **kw)
    assert isinstance(info.value, StudioError)


def test_blocking_zero_imposed_exactly():
    """A SIMO system with H(1) = 0 (as velocity/acceleration outputs of a base-driven rig), 2 % sensor noise:
    with blocking_zeros=[1] the model has H(1) = 0 to rounding and z = 1 as an invariant zero of the
    non-square system; without it both outputs' zeros near 1 are off by O(noise) and differ."""
    from studio.structure import rosenbrock_singular_values

    rng = np.random.default_rng(21)
    A, B, C0 = random_stable(4, 1, 2, rng)
    g = np.linalg.solve(np.eye(4) - A, B)[:, 0]
    C = C0 - np.outer(C0 @ g, g) / (g @ g)  # C (I - A)^-1 B = 0
    D = np.zeros((2, 1))
    u = rng.standard_normal((3000, 1))
    y = simulate_loop(A, B, C, D, u)
    y = y + 0.02 * y.std(axis=0) * rng.standard_normal(y.shape)
    free = identify(u, y, ts=TS, horizon=10, order=4)
    held = identify(u, y, ts=TS, horizon=10, order=4, blocking_zeros=[1.0])
    scale = np.abs(held.frf(FREQS)).max()
    assert np.abs(held.frf([0.0])).max() < 1e-12 * scale
    assert np.abs(free.frf([0.0])).max() > 1e-6 * scale
    # the Rosenbrock matrix [[A - I, B], [C, 0]] loses rank at z = 1 (definition of an invariant zero)
    sv_held = rosenbrock_singular_values(held.A, held.B, held.C, None, 1.0)
    sv_free = rosenbrock_singular_values(free.A, free.B, free.C, None, 1.0)
    assert sv_held[-1] < 1e-12 * sv_held[0] and sv_free[-1] > 1e-8 * sv_free[0]
    assert held.blocking_zeros == (1.0 + 0j,)
    assert rel_frf_error(held, A, B, C, D) < 0.02
    with pytest.raises(IdentificationError, match="moesp"):
        identify(u, y, ts=TS, horizon=10, blocking_zeros=[1.0], method="n4sid")
    with pytest.raises(IdentificationError, match="list of numbers"):
        identify(u, y, ts=TS, horizon=10, blocking_zeros=["one"])
