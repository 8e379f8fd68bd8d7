"""H1 FRF estimation (studio.frf, methods.md §6 step 1): checked against the exact FRF of known models,
against scipy.signal's Welch/CSD estimators, and on a bad-input table."""

import numpy as np
import pytest
from scipy import signal

from studio.errors import DimensionError, StudioError, TargetError
from studio.frf import FRF, estimate_frf, frf_of_model

TS = 0.01
N = 2**15
NPERSEG = 512


def random_stable(n, m, p, rng, radius=0.85):
    """Random real (A, B, C) with poles of modulus <= radius (so the impulse response is short)."""
    A = np.zeros((n, n))
    i = 0
    while i < n:
        if i < n - 1 and rng.random() < 0.6:
            r, th = rng.uniform(0.3, radius), rng.uniform(0.2, 2.8)
            A[i:i + 2, i:i + 2] = r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            i += 2
        else:
            A[i, i] = rng.uniform(-radius, radius)
            i += 1
    T = rng.standard_normal((n, n))
    return np.linalg.solve(T, A @ T), rng.standard_normal((n, m)), rng.standard_normal((p, n))


def simulate_loop(A, B, C, D, u):
    x = np.zeros(A.shape[0])
    y = np.empty((u.shape[0], C.shape[0]))
    for k in range(u.shape[0]):
        y[k] = C @ x + D @ u[k]
        x = A @ x + B @ u[k]
    return y


@pytest.fixture(scope="module", params=[1, 2], ids=["siso-ish m=1", "mimo m=2"])
def record(request):
    m = request.param
    rng = np.random.default_rng(10 + m)
    A, B, C = random_stable(6, m, 2, rng)
    D = np.zeros((2, m))
    u = rng.standard_normal((N, m))
    y = simulate_loop(A, B, C, D, u)
    return A, B, C, D, u, y, rng


def test_frf_of_model_matches_direct_formula_and_python_control():
    import control

    rng = np.random.default_rng(1)
    A, B, C = random_stable(5, 2, 3, rng)
    D = rng.standard_normal((3, 2))
    freqs = np.linspace(0, 0.5 / TS, 37)
    H = frf_of_model(A, B, C, D, ts=TS, freqs=freqs)
    assert H.shape == (37, 3, 2)
    for k in (0, 11, 36):
        z = np.exp(2j * np.pi * freqs[k] * TS)
        ref = C @ np.linalg.solve(z * np.eye(5) - A, B) + D
        np.testing.assert_allclose(H[k], ref, rtol=1e-12, atol=1e-12)
    sys = control.ss(A, B, C, D, TS)
    ref = np.moveaxis(sys(np.exp(2j * np.pi * freqs * TS)), -1, 0)
    np.testing.assert_allclose(H, ref, rtol=1e-10, atol=1e-10)
    # D = None is zero feedthrough
    H0 = frf_of_model(A, B, C, None, ts=TS, freqs=freqs)
    np.testing.assert_allclose(H0 + D[None], H, atol=1e-12)


def test_h1_matches_exact_frf_noise_free(record):
    """Noise-free white-noise record, 2^15 samples, 512-sample Hann segments, 50 % overlap:
    stated tolerance max |H1 - H| <= 1 % of max |H| (leakage), median <= 0.1 %; coherence >= 0.95 everywhere
    (leakage where |H| is small), median >= 0.999."""
    A, B, C, D, u, y, _ = record
    est = estimate_frf(u, y, ts=TS, nperseg=NPERSEG)
    assert isinstance(est, FRF)
    F = NPERSEG // 2 + 1
    assert est.freqs.shape == (F,) and est.H.shape == (F, 2, u.shape[1]) and est.coherence.shape == (F, 2)
    assert est.freqs[0] == 0 and np.isclose(est.freqs[-1], 0.5 / TS)
    Ht = frf_of_model(A, B, C, D, ts=TS, freqs=est.freqs)
    err = np.abs(est.H - Ht) / np.abs(Ht).max()
    assert err.max() < 1e-2, err.max()
    assert np.median(err) < 1e-3, np.median(err)
    assert est.coherence.min() > 0.95
    assert np.median(est.coherence) > 0.999
    assert not est.H.flags.writeable and not est.coherence.flags.writeable


def test_h1_unbiased_and_coherence_drops_with_output_noise(record):
    """Output noise at 30 % of each output's RMS: H1 stays within 8 % of peak |H| (variance only, no bias),
    and the coherence drops; its exact value per bin is S/(S+N), checked against the true spectra."""
    A, B, C, D, u, y, rng = record
    noise = 0.3 * y.std(axis=0) * rng.standard_normal(y.shape)
    clean = estimate_frf(u, y, ts=TS, nperseg=NPERSEG)
    noisy = estimate_frf(u, y + noise, ts=TS, nperseg=NPERSEG)
    Ht = frf_of_model(A, B, C, D, ts=TS, freqs=noisy.freqs)
    assert (np.abs(noisy.H - Ht) / np.abs(Ht).max()).max() < 0.08
    assert np.all(noisy.coherence.mean(axis=0) < clean.coherence.mean(axis=0) - 0.05)
    # unit white inputs: S_yy,i(f) = sum_j |H_ij|^2 + var(noise_i), all in the same (two-sided) units
    S = np.sum(np.abs(Ht) ** 2, axis=2)
    expected = S / (S + noise.var(axis=0))
    assert np.median(np.abs(noisy.coherence - expected)) < 0.03


def test_siso_h1_and_coherence_equal_scipy():
    rng = np.random.default_rng(3)
    A, B, C = random_stable(4, 1, 1, rng)
    u = rng.standard_normal((8192, 1))
    y = simulate_loop(A, B, C, np.zeros((1, 1)), u) + 0.2 * rng.standard_normal((8192, 1))
    est = estimate_frf(u, y, ts=TS, nperseg=256, detrend=False)
    f, Puy = signal.csd(u[:, 0], y[:, 0], fs=1 / TS, nperseg=256, detrend=False)
    _, Puu = signal.welch(u[:, 0], fs=1 / TS, nperseg=256, detrend=False)
    _, coh = signal.coherence(u[:, 0], y[:, 0], fs=1 / TS, nperseg=256, detrend=False)
    np.testing.assert_allclose(est.freqs, f)
    np.testing.assert_allclose(est.H[:, 0, 0], Puy / Puu, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(est.coherence[:, 0], coh, rtol=1e-10, atol=1e-12)


def test_default_segment_and_mean_removal():
    rng = np.random.default_rng(4)
    A, B, C = random_stable(4, 1, 2, rng)
    u = rng.standard_normal((4000, 1))
    y = simulate_loop(A, B, C, np.zeros((2, 1)), u)
    est = estimate_frf(u + 3.0, y - 5.0, ts=TS)  # sensor offsets are removed by default
    ref = estimate_frf(u, y, ts=TS, nperseg=est.freqs.size * 2 - 2)
    np.testing.assert_allclose(est.H, ref.H, atol=0.05 * np.abs(ref.H).max())
    assert est.freqs.size == 129  # 4000 / 8 = 500 -> 256-sample segments


@pytest.mark.parametrize(
    "case, exc, match",
    [
        ("u 1-D", DimensionError, r"reshape\(-1, 1\)"),
        ("length mismatch", DimensionError, "samples but y has"),
        ("NaN in y", TargetError, "NaN"),
        ("ts <= 0", TargetError, "positive sampling time"),
        ("too short", TargetError, "fewer than one segment"),
        ("overlap 1", TargetError, "overlap"),
        ("bad window", TargetError, "window"),
        ("window length", DimensionError, "window"),
        ("dependent inputs", TargetError, "linearly dependent"),
        ("constant input", TargetError, "constant"),
        ("complex", TargetError, "real numbers"),
    ],
)
def test_bad_input(case, exc, match):
    rng = np.random.default_rng(5)
    u = rng.standard_normal((1024, 2))
    y = rng.standard_normal((1024, 2))
    kw = dict(ts=TS, nperseg=128)
    if case == "u 1-D":
        u = u[:, 0]
    elif case == "length mismatch":
        y = y[:-1]
    elif case == "NaN in y":
        y[7, 1] = np.nan
    elif case == "ts <= 0":
        kw["ts"] = 0.0
    elif case == "too short":
        kw["nperseg"] = 2048
    elif case == "overlap 1":
        kw["overlap"] = 1.0
    elif case == "bad window":
        kw["window"] = "no-such-window"
    elif case == "window length":
        kw["window"] = np.ones(100)
    elif case == "dependent inputs":
        u[:, 1] = 2 * u[:, 0]
    elif case == "constant input":
        u[:] = 1.0
    elif case == "complex":
        u = u + 1j
    with pytest.raises(exc, match=match) as info:
        estimate_frf(u, y, **kw)
    assert isinstance(info.value, StudioError)


def test_frf_of_model_bad_shapes():
    with pytest.raises(DimensionError, match="B"):
        frf_of_model(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), None, ts=TS, freqs=[1.0])
    with pytest.raises(DimensionError, match="D"):
        frf_of_model(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.ones((2, 2)), ts=TS, freqs=[1.0])
    with pytest.raises(TargetError, match="sampling time"):
        frf_of_model(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), None, ts=-1, freqs=[1.0])
