"""Multi-track ISO 8608 roads: class PSD per track, exact fractional delay, isotropic left/right coherence."""

import numpy as np
import pytest
import scipy.integrate as si
import scipy.signal as ss

from studio.errors import TargetError
from studio.signals import ISO8608_CLASSES, fractional_delay, iso8608_road, iso8608_tracks, isotropic_coherence

TS, V = 0.005, 20.0


@pytest.mark.parametrize("taper", [0.0, 1.0])
def test_single_drive_is_iso8608_road(taper):
    kw = dict(road_class="D", speed=15.0, length=12.0, ts=TS, seed=7, taper=taper)
    one = iso8608_tracks(positions=[(0.0, 0.0)], **kw)
    assert one.shape == (2400, 1) and np.array_equal(one[:, 0], iso8608_road(**kw))
    # the first track of a four-poster is that road too
    four = iso8608_tracks(positions=[(0, 0.7), (0, -0.7), (2.5, 0.7), (2.5, -0.7)], **kw)
    assert np.array_equal(four[:, 0], iso8608_road(**kw))


def test_fractional_delay_of_a_sinusoid_is_exact():
    N, k, d = 1000, 37, 3.37
    n = np.arange(N)
    x = np.cos(2 * np.pi * k * n / N + 0.4)
    y = fractional_delay(x, d)
    assert np.max(np.abs(y - np.cos(2 * np.pi * k * (n - d) / N + 0.4))) < 1e-12
    assert np.allclose(fractional_delay(x, 5.0), np.roll(x, 5), atol=1e-12)


def test_rear_track_is_the_front_road_delayed_by_wheelbase_over_speed():
    """Second way: the front record (taper 0) is a sum of its DFT harmonics; evaluated at t - L/v directly."""
    N, L = 512, 2.63  # L / (v ts) = 26.3 samples: not an integer
    kw = dict(road_class="C", speed=V, length=N * TS, ts=TS, seed=2, taper=0.0)
    tr = iso8608_tracks(positions=[(0.0, 0.0), (L, 0.0)], **kw)
    front = tr[:, 0]
    X = np.fft.rfft(front)
    t = np.arange(N) * TS - L / V
    f = np.fft.rfftfreq(N, TS)
    direct = (X[0].real + 2 * np.sum(np.abs(X[1:, None]) * np.cos(2 * np.pi * f[1:, None] * t[None, :]
                                                                     + np.angle(X[1:, None])), axis=0)) / N
    assert np.max(np.abs(tr[:, 1] - direct)) < 1e-12 * np.max(np.abs(front))
    # a rounded sample count would be visibly wrong
    assert np.max(np.abs(tr[:, 1] - np.roll(front, 26))) > 1e-3 * np.max(np.abs(front))
    tapered = iso8608_tracks(positions=[(0.0, 0.0), (L, 0.0)], **dict(kw, taper=0.5))
    assert np.all(tapered[0] == 0) and np.all(tapered[-1] == 0)


def test_isotropic_coherence_equals_the_integral_of_the_isotropic_spectrum():
    """ρ(n) = ∫ S2(√(n²+m²)) cos(2π m B) dm / ∫ S2(√(n²+m²)) dm with S2 ∝ κ^-(w+1), by quadrature."""
    B = 1.5
    for w in (2.0, 2.5):
        for n in (0.02, 0.1, 0.3):
            def s2(m, n=n, w=w):
                return (n * n + m * m) ** (-(w + 1) / 2)
            den = si.quad(s2, 0, np.inf)[0]
            num = si.quad(s2, 0, np.inf, weight="cos", wvar=2 * np.pi * B)[0]
            assert isotropic_coherence(np.array([n]), B, waviness=w)[0] == pytest.approx(num / den, rel=1e-6)
    assert isotropic_coherence(np.array([0.0, 0.5]), 0.0)[1] == 1.0


def test_every_track_has_the_class_psd():
    pos = [(0.0, 0.75), (0.0, -0.75), (2.6, 0.75), (2.6, -0.75)]
    z = iso8608_tracks(road_class="C", speed=V, length=400.0, ts=TS, seed=3, positions=pos, taper=0.0)
    nn = np.linspace(0.011, 2.83, 200001)
    var_expected = np.trapezoid(ISO8608_CLASSES["C"] * (nn / 0.1) ** -2, nn)
    for j in range(4):
        f, P = ss.welch(z[:, j], fs=1 / TS, nperseg=2**14)
        n = f / V
        band = (n > 0.05) & (n < 2.0)
        ratio = np.exp(np.mean(np.log(P[band] * V / (ISO8608_CLASSES["C"] * (n[band] / 0.1) ** -2))))
        assert 0.85 < ratio < 1.15, (j, ratio)
        assert np.var(z[:, j]) == pytest.approx(var_expected, rel=0.1)


def test_left_right_coherence_follows_the_isotropic_model():
    """Welch coherence of left/right against ρ² (+ the estimator's bias (1-ρ²)²/K), within its scatter
    var ≈ 2ρ²(1-ρ²)²/K per bin (Bendat & Piersol), averaged over bands of bins; front-left vs rear-left has
    coherence 1 and the phase of a pure delay."""
    B, L = 1.5, 2.6
    pos = [(0.0, B / 2), (0.0, -B / 2), (L, B / 2)]
    z = iso8608_tracks(road_class="C", speed=V, length=2000.0, ts=TS, seed=5, positions=pos, taper=0.0)
    nper = 2**12
    f, g2 = ss.coherence(z[:, 0], z[:, 1], fs=1 / TS, nperseg=nper, noverlap=0)
    K = z.shape[0] // nper
    n = f / V
    rho2 = isotropic_coherence(n, B) ** 2
    expect = rho2 + (1 - rho2) ** 2 / K
    for lo, hi in ((0.02, 0.05), (0.05, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 1.0)):
        band = (n >= lo) & (n < hi)
        se = np.sqrt(np.mean(2 * rho2[band] * (1 - rho2[band]) ** 2 / K + 1 / K**2) / band.sum())
        assert abs(np.mean(g2[band]) - np.mean(expect[band])) < 5 * se + 2e-3, (lo, hi)
    # the model is not trivially met: an independent right track has coherence ~ 1/K, far from ρ² at low n
    band = (n >= 0.02) & (n < 0.05)
    assert np.mean(rho2[band]) > 0.8
    # scipy: Pxy = conj(X) Y, so a delay τ of the second record has the phase -2π f τ
    f, Pxy = ss.csd(z[:, 0], z[:, 2], fs=1 / TS, nperseg=nper, noverlap=0)
    _, g = ss.coherence(z[:, 0], z[:, 2], fs=1 / TS, nperseg=nper, noverlap=0)
    band = (f / V > 0.02) & (f / V < 2.0)
    assert np.min(g[band]) > 0.9
    phase_err = np.angle(Pxy[band] * np.exp(2j * np.pi * f[band] * L / V))
    assert np.max(np.abs(phase_err)) < 0.05


@pytest.mark.parametrize("positions", [[], [(0.0,)], [[0, 1, 2]], "front", [(0.0, np.nan)]])
def test_bad_positions_are_refused(positions):
    with pytest.raises(TargetError, match="positions"):
        iso8608_tracks(road_class="C", speed=V, length=5.0, ts=TS, seed=0, positions=positions)
