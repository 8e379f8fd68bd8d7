"""ISO 2631-1 W_k weighting and the tracking / drive metrics (studio.comfort)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from studio import metrics
from studio.comfort import (
    WK_TABLE,
    apply_wk,
    band_rms,
    error_psd,
    tracking_metrics,
    welch_psd,
    wk_response,
    wk_rms,
)
from studio.errors import DimensionError, ProblemError

#: The table's factors have three significant digits; the analogue definition reproduces them to
#: 0.28 % at worst (80 Hz). Tolerance stated: 0.3 % relative (0.026 dB).
WK_RTOL = 3e-3


def test_wk_gains_match_the_iso_2631_table():
    f = np.array([row[0] for row in WK_TABLE])
    table = np.array([row[1] for row in WK_TABLE])
    gain = np.abs(wk_response(f))
    rel = np.abs(gain - table) / table
    assert rel.max() < WK_RTOL, (f[rel.argmax()], rel.max())
    assert len(WK_TABLE) == 37 and f[0] == 0.1 and f[-1] == 400.0
    assert wk_response([0.0])[0] == 0


def test_wk_in_the_frequency_domain_equals_a_discretised_filter():
    """Second way: the analogue W_k discretised by the bilinear transform at 4 kHz (far above its
    100 Hz band limit, so warping is negligible) and run as second-order sections on the same noise record
    gives the same weighted RMS."""
    fs = 4000.0
    rng = np.random.default_rng(0)
    x = rng.standard_normal(fs.__int__() * 20)
    # build the analogue transfer function as products of the stage polynomials (in s)
    w = lambda f: 2 * np.pi * f  # noqa: E731
    w1, w2, w3, w4, w5, w6 = (w(f) for f in (0.4, 100.0, 12.5, 12.5, 2.37, 3.35))
    num = np.polymul(np.polymul([1.0, 0, 0], [w2**2]), np.polymul([1 / w3, 1.0], [1 / w5**2, 1 / (0.91 * w5), 1.0]))
    num = num * (w5 / w6) ** 2
    den = np.polymul(np.polymul([1.0, np.sqrt(2) * w1, w1**2], [1.0, np.sqrt(2) * w2, w2**2]),
                     np.polymul([1 / w4**2, 1 / (0.63 * w4), 1.0], [1 / w6**2, 1 / (0.91 * w6), 1.0]))
    _, h = scipy.signal.freqs(num, den, worN=2 * np.pi * np.array([1.0, 5.0, 40.0]))
    np.testing.assert_allclose(h, wk_response([1.0, 5.0, 40.0]), rtol=1e-12)
    z, p, k = scipy.signal.tf2zpk(num, den)
    sos = scipy.signal.zpk2sos(*scipy.signal.bilinear_zpk(z, p, k, fs=fs))
    y_iir = scipy.signal.sosfilt(sos, x)
    y_fft = apply_wk(x[:, None], 1.0 / fs)[:, 0]
    skip = int(5 * fs)  # the 0.4 Hz high pass settles
    assert np.std(y_iir[skip:]) == pytest.approx(np.std(y_fft[skip:]), rel=2e-3)


def test_weighted_rms_of_a_sine():
    ts = 0.005
    t = np.arange(int(60 / ts)) * ts
    for f0 in (1.0, 5.0, 16.0):
        a = np.sin(2 * np.pi * f0 * t)[:, None] * 2.0
        expected = np.abs(wk_response([f0]))[0] * 2.0 / np.sqrt(2)
        assert wk_rms(a, ts)[0] == pytest.approx(expected, rel=5e-3)
    batch = np.stack([np.sin(2 * np.pi * 5.0 * t)[:, None]] * 3)
    assert wk_rms(batch, ts).shape == (3, 1)


def test_band_rms_and_error_psd():
    ts = 0.005
    t = np.arange(int(100 / ts)) * ts
    inside = np.sin(2 * np.pi * 10.0 * t)
    outside = 3.0 * np.sin(2 * np.pi * 90.0 * t)
    x = (inside + outside)[:, None]
    assert band_rms(x, ts, band=(2.0, 40.0))[0] == pytest.approx(1 / np.sqrt(2), rel=1e-2)
    r = np.column_stack([inside, 2 * inside])
    y = 1.1 * r
    spec = error_psd(y, r, ts, band=(2.0, 40.0))
    np.testing.assert_allclose(spec["relative_band_error"], [0.1, 0.1], rtol=1e-6)
    np.testing.assert_allclose(spec["psd_error_db"], [-20.0, -20.0], rtol=1e-6)  # error 0.1 of the target
    assert error_psd(r, r, ts, band=(2.0, 40.0))["psd_error_db"] == pytest.approx([-300, -300])  # the floor
    with pytest.raises(ProblemError, match="band"):
        error_psd(y, r, ts, band=(40.0, 2.0))


def test_tracking_metrics_single_and_batch():
    ts = 0.005
    rng = np.random.default_rng(1)
    N = 4000
    r = scipy.signal.lfilter([1.0], [1.0, -0.95], rng.standard_normal((N, 2)), axis=0)
    Y = np.stack([r + s * 0.05 * rng.standard_normal((N, 2)) for s in range(1, 4)])
    U = np.stack([np.cumsum(rng.standard_normal((N, 1)), axis=0) * 1e-3 for _ in range(3)])
    mb = tracking_metrics(Y, r, U, ts, wk_channels=[1])
    assert mb.vaf.shape == (3, 2) and mb.drive_stroke.shape == (3, 1)
    for s in range(3):
        ms = tracking_metrics(Y[s], r, U[s], ts, wk_channels=[1])
        np.testing.assert_allclose(ms.vaf, metrics.vaf(Y[s], r), rtol=1e-12)  # the paper's VAF
        np.testing.assert_allclose(ms.rms_error, metrics.rms_error(Y[s], r), rtol=1e-12)
        for name in ("vaf", "rms_error", "peak_error", "relative_rms_error", "band_rms_error", "psd_error_db",
                     "drive_rms", "drive_peak", "drive_stroke", "drive_velocity_peak"):
            np.testing.assert_allclose(getattr(mb, name)[s], getattr(ms, name), rtol=1e-10, err_msg=name)
        np.testing.assert_allclose(mb.wk_rms_response[s, 1], ms.wk_rms_response[1], rtol=1e-10)
        assert np.isnan(ms.wk_rms_target[0]) and ms.wk_rms_target[1] > 0
        assert ms.drive_stroke[0] == pytest.approx(U[s].max() - U[s].min())
        assert ms.drive_velocity_peak[0] == pytest.approx(np.abs(np.diff(U[s][:, 0])).max() / ts)
        assert ms.relative_rms_error[0] == pytest.approx(ms.rms_error[0] / np.sqrt(np.mean(r[:, 0] ** 2)))
    assert np.all(np.diff(mb.vaf[:, 0]) < 0)  # more error, less VAF
    assert mb.as_dict()["band"] == list(mb.band)
    with pytest.raises(DimensionError, match="u has shape"):
        tracking_metrics(Y, r, U[:, :10], ts)


def test_psd_error_db_is_the_error_relative_to_the_target_and_ranks_trackers():
    """``psd_error_db`` is the error's band power over the target's (dB): a better tracker reads lower, also when
    its small error lies where the target has no power (the mean |dB| of response over target it replaces read
    such a tracker worse than one with 30 times its error), and it equals the ratio of the band-limited RMS
    computed a second way (brick-wall FFT filter in time)."""
    ts = 0.005
    rng = np.random.default_rng(7)
    N = 40_000
    r = scipy.signal.lfilter(*scipy.signal.butter(4, 3.0, fs=1 / ts), rng.standard_normal((N, 1)), axis=0)
    hf = scipy.signal.lfilter(*scipy.signal.butter(4, 20.0, "high", fs=1 / ts), rng.standard_normal((N, 1)), axis=0)
    good = r + 0.01 * np.std(r) * hf / np.std(hf)  # 1 % error, all of it where the target has no power
    bad = 0.7 * r + 0.3 * np.roll(r, 25, axis=0)  # a third of the target wrong, in the target's own band
    band = (0.5, 50.0)
    db = {k: error_psd(y, r, ts, band=band)["psd_error_db"][0] for k, y in (("good", good), ("bad", bad))}
    assert db["good"] < db["bad"] - 20
    assert metrics.vaf(good, r)[0] > metrics.vaf(bad, r)[0]
    f = np.fft.rfftfreq(N, ts)
    keep = (f >= band[0]) & (f <= band[1])

    def band_limited_rms(x):
        return np.sqrt(np.mean(np.fft.irfft(np.fft.rfft(x[:, 0]) * keep, N) ** 2))

    for k, y in (("good", good), ("bad", bad)):
        second = 20 * np.log10(band_limited_rms(y - r) / band_limited_rms(r))
        assert db[k] == pytest.approx(second, abs=0.3), k
    # the measure it replaces ranked them the other way
    P = {k: welch_psd(y, ts)[1][:, 0] for k, y in (("good", good), ("bad", bad), ("r", r))}
    fw = welch_psd(r, ts)[0]
    inb = (fw >= band[0]) & (fw <= band[1])
    old = {k: np.mean(np.abs(10 * np.log10(P[k][inb] / P["r"][inb]))) for k in ("good", "bad")}
    assert old["good"] > old["bad"]


@pytest.mark.parametrize("nperseg", [None, 256, 301])
def test_welch_equals_scipy_and_response_spectrum_from_linearity(nperseg):
    """The batched Welch estimate equals scipy.signal.welch (Hann, 50 % overlap, constant detrend, density) for
    one run and for each run of a batch, with even and odd segment lengths; the response's PSD formed from the
    error's and the target's segment transforms equals the Welch PSD of the response itself."""
    ts = 0.005
    rng = np.random.default_rng(3)
    N = 3000
    r = scipy.signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal((N, 3)), axis=0) + 2.0
    Y = r[None] * (1 + 0.1 * rng.standard_normal((5, 1, 3))) + 0.05 * rng.standard_normal((5, N, 3))
    f, P = welch_psd(Y, ts, nperseg=nperseg)
    nper = nperseg or 2 * (P.shape[1] - 1)  # the default segment length is a power of two
    assert P.shape == (5, nper // 2 + 1, 3)
    for s in range(Y.shape[0]):
        fs, Ps = scipy.signal.welch(Y[s], fs=1 / ts, window="hann", nperseg=nper, noverlap=nper // 2,
                                    detrend="constant", axis=0)
        np.testing.assert_allclose(f, fs, rtol=1e-12)
        np.testing.assert_allclose(P[s], Ps, rtol=1e-10, atol=1e-14 * Ps.max())
    spec = error_psd(Y, r, ts, band=(2.0, 40.0), nperseg=nperseg)
    np.testing.assert_allclose(spec["P_response"], P, rtol=1e-9, atol=1e-12 * P.max())
    np.testing.assert_allclose(spec["P_error"], welch_psd(Y - r, ts, nperseg=nperseg)[1], rtol=1e-10)
    single = error_psd(Y[2], r, ts, band=(2.0, 40.0), nperseg=nperseg)
    for key in ("band_rms_error", "relative_band_error", "psd_error_db"):
        np.testing.assert_allclose(spec[key][2], single[key], rtol=1e-10)
    with pytest.raises(ProblemError, match="nperseg"):
        welch_psd(Y, ts, nperseg=N + 1)


def test_wk_padding_does_not_move_the_weighted_rms():
    """The weighted RMS with the settling-time padding equals the one with four times the record's length of
    zeros (a second, much longer circular transform), for a record shorter and one longer than the settling
    time of the 0.4 Hz high pass."""
    ts = 0.005
    rng = np.random.default_rng(5)
    for N in (1000, 30000):
        x = np.cumsum(rng.standard_normal((N, 2)), axis=0) * 0.01 + rng.standard_normal((N, 2))
        n4 = 1 << int(np.ceil(np.log2(4 * N)))
        X = np.fft.rfft(x, n=n4, axis=0) * wk_response(np.fft.rfftfreq(n4, ts))[:, None]
        ref = np.sqrt(np.mean(np.fft.irfft(X, n=n4, axis=0)[:N] ** 2, axis=0))
        np.testing.assert_allclose(wk_rms(x, ts), ref, rtol=1e-8)
        np.testing.assert_allclose(np.sqrt(np.mean(apply_wk(x, ts) ** 2, axis=0)), ref, rtol=1e-8)
