"""Plant builders, expression parsing, ZOH and the ISO 8608 target, each checked a second way."""

import numpy as np
import pytest
import scipy.signal as ss
from conftest import MODEL, TS

from studio.discretize import zoh
from studio.plant import parse_expression, plant_from_matrices, quarter_car
from studio.signals import ISO8608_CLASSES, iso8608_road


def test_quarter_car_matrices_match_paper():
    sp = quarter_car()
    Ac, Bc, C = sp.matrices(MODEL)
    m_c, m_w, c_c, c_w, d_c = (MODEL[k] for k in ("m_c", "m_w", "c_c", "c_w", "d_c"))
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-c_c / m_c, c_c / m_c, -d_c / m_c, d_c / m_c],
                  [c_w * 0 + c_c / m_w, -(c_c + c_w) / m_w, d_c / m_w, -d_c / m_w]])
    assert np.allclose(Ac, A) and np.allclose(Bc.ravel(), [0, 0, 0, c_w / m_w])
    assert np.allclose(C, np.vstack([[0, 0, 1, 0], A[2]]))


def test_zoh_matches_scipy_cont2discrete():
    Ac, Bc, C = quarter_car().matrices(MODEL)
    Ad, Bd = zoh(Ac, Bc, TS)
    Ad2, Bd2, *_ = ss.cont2discrete((Ac, Bc, C, np.zeros((2, 1))), TS, method="zoh")
    assert np.allclose(Ad, Ad2, rtol=1e-12, atol=1e-14) and np.allclose(Bd, Bd2, rtol=1e-12, atol=1e-14)


def test_parameter_jacobian_matches_finite_differences():
    sp = quarter_car()
    th = sp.theta(MODEL)
    dA = np.array(sp.jac_fun(th)[0])
    h = 1e-4
    fd = np.zeros_like(dA)
    for i in range(len(th)):
        e = np.zeros_like(th)
        e[i] = h * th[i]
        Ap = np.array(sp.A_fun(th + e)).ravel(order="F")
        Am = np.array(sp.A_fun(th - e)).ravel(order="F")
        fd[:, i] = (Ap - Am) / (2 * h * th[i])
    assert np.allclose(dA, fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("text,value", [("-(c_c + c_w)/m_w", -(9000 + 20000) / 33), ("2**3 - 1", 7.0),
                                        ("sqrt(c_w/m_w)", np.sqrt(20000 / 33)), ("-pi", -np.pi), (3, 3.0)])
def test_expressions(text, value):
    import casadi as ca

    syms = {k: ca.SX.sym(k) for k in MODEL}
    f = ca.Function("f", [ca.vertcat(*syms.values())], [parse_expression(text, syms)])
    assert float(f(list(MODEL.values()))) == pytest.approx(value, rel=1e-14)


def test_matrix_plant_equals_builder():
    sp = plant_from_matrices(
        name="qc", param_names=list(MODEL),
        A=[[0, 0, 1, 0], [0, 0, 0, 1], ["-c_c/m_c", "c_c/m_c", "-d_c/m_c", "d_c/m_c"],
           ["c_c/m_w", "-(c_c + c_w)/m_w", "d_c/m_w", "-d_c/m_w"]],
        B=[[0], [0], [0], ["c_w/m_w"]], C=[[0, 0, 1, 0], ["-c_c/m_c", "c_c/m_c", "-d_c/m_c", "d_c/m_c"]],
        output_names=["v", "a"],
    )
    for M1, M2 in zip(sp.matrices(MODEL), quarter_car().matrices(MODEL)):
        assert np.array_equal(M1, M2)


def test_iso8608_road_has_the_class_psd():
    """Second way: the Welch PSD of the generated road, mapped back to spatial frequency, matches the class."""
    ts, v = 0.005, 20.0
    z = iso8608_road(road_class="C", speed=v, length=400.0, ts=ts, seed=3, taper=0.0)
    f, P = ss.welch(z, fs=1 / ts, nperseg=2**14)
    n = f / v
    band = (n > 0.05) & (n < 2.0)
    Gd = P[band] * v  # temporal one-sided PSD -> spatial
    expected = ISO8608_CLASSES["C"] * (n[band] / 0.1) ** -2
    ratio = np.exp(np.mean(np.log(Gd / expected)))
    assert 0.85 < ratio < 1.15
    # and the variance equals the integral of the PSD over the band
    nn = np.linspace(0.011, 2.83, 200001)
    var_expected = np.trapezoid(ISO8608_CLASSES["C"] * (nn / 0.1) ** -2, nn)
    assert np.var(z) == pytest.approx(var_expected, rel=0.05)
