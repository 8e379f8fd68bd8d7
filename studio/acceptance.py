"""Acceptance criteria of a replication run: the figures a test lab judges a measured response by.

Per output of a response ``y`` against its target ``r`` (both ``(N, p)``, sampled every ``ts`` s), each
judged against the tolerances of ``[acceptance]`` (:class:`studio.problem.AcceptanceSpec`):

``vaf``
    The paper's VAF (:func:`studio.metrics.vaf`, the package's one), at least ``vaf_min`` percent.
``rms_error``
    ``rms(y - r) / rms(r)`` (offsets count here, unlike VAF), at most ``rms_error_max``.
``psd_db``
    The spectral match of MIL-STD-810H method 525.2 (time waveform replication): the Welch PSDs of response
    and target (:func:`studio.comfort.welch_psd`, the package's one) summed into one-third-octave bands
    (base-10 centres ``10^(k/10)`` Hz, edges ``fc 10^(+-1/20)``, IEC 61260) whose centres lie in the
    evaluation band; the worst ``|10 log10(P_y / P_r)|`` over the bands, at most ``psd_tolerance_db``
    (±3 dB). Bands holding no frequency bin of the estimate, or whose target power lies more than
    ``psd_floor_db`` below the strongest band, are not judged (their number is reported).
``window_error``
    The largest running RMS of ``y - r`` over ``window`` seconds, relative to ``rms(r)``: a missed shock
    that hides in the whole-record RMS shows here. At most ``window_error_max``.
``damage``
    The pseudo-damage ratio ``D(y) / D(r)`` with ``D(x) = sum_i n_i S_i^k`` over the rainflow cycles of
    ``x`` (ASTM E1049-85 counting by the ``rainflow`` package; ``S_i`` the cycle range, ``n_i`` 1 or 1/2,
    ``k`` the Basquin exponent, default 5; the S-N constant cancels in the ratio), within ``damage_ratio``.

:func:`assess` computes them; it takes arrays and the typed spec (the orchestration in
:mod:`studio.pipeline` reads the files).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike

from . import metrics
from .comfort import default_band, welch_psd
from .errors import DimensionError, TargetError
from .problem import AcceptanceSpec

__all__ = ["CRITERIA", "Criterion", "Assessment", "assess", "third_octave_bands", "pseudo_damage",
           "running_rms"]

#: the criteria, in the order they are shown
CRITERIA = ("vaf", "rms_error", "psd_db", "window_error", "damage")
_WORDS = {"vaf": "VAF [%]", "rms_error": "RMS error / RMS target", "psd_db": "worst 1/3-octave PSD ratio [dB]",
          "window_error": "peak windowed RMS error / RMS target", "damage": "pseudo-damage ratio"}


@dataclass(frozen=True)
class Criterion:
    """One criterion on one output: its value, the tolerance in words, and whether it passes."""

    name: str
    output: str
    value: float
    limit: str
    passed: bool
    detail: Mapping

    def as_dict(self) -> dict:
        v = self.value
        return {"name": self.name, "output": self.output, "value": v if math.isfinite(v) else None,
                "limit": self.limit, "passed": bool(self.passed), **dict(self.detail)}


@dataclass(frozen=True)
class Assessment:
    """Every criterion on every output (``criteria`` in the order output by output, :data:`CRITERIA`)."""

    outputs: tuple
    criteria: tuple
    spec: AcceptanceSpec
    band: tuple

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.criteria)

    def get(self, name: str, output: str) -> Criterion:
        return next(c for c in self.criteria if c.name == name and c.output == output)

    def failures(self) -> list:
        return [c for c in self.criteria if not c.passed]

    def as_dict(self) -> dict:
        return {"passed": self.passed, "band": list(self.band),
                "basquin_exponent": self.spec.basquin_exponent,
                "outputs": {o: {c.name: c.as_dict() for c in self.criteria if c.output == o} for o in self.outputs}}

    def table(self) -> str:
        """The console table: one row per criterion, one column per output, the tolerance and PASS/FAIL."""
        head = ["criterion", *self.outputs, "tolerance", ""]
        rows = [head]
        for name in CRITERIA:
            cs = [self.get(name, o) for o in self.outputs]
            cells = [_WORDS[name]]
            for c in cs:
                cells.append(_fmt(name, c.value) + ("" if c.passed else " !"))
            cells += [cs[0].limit, "pass" if all(c.passed for c in cs) else "FAIL"]
            rows.append(cells)
        widths = [max(len(r[j]) for r in rows) for j in range(len(head))]
        lines = ["  ".join(c.ljust(w) if j in (0, len(head) - 2, len(head) - 1) else c.rjust(w)
                           for j, (c, w) in enumerate(zip(r, widths))).rstrip() for r in rows]
        lines.insert(1, "-" * max(len(x) for x in lines))
        skipped = max(c.detail.get("bands_without_bins", 0) for c in self.criteria if c.name == "psd_db")
        lines.append(("accepted: every criterion passes on every output" if self.passed else
                      f"NOT accepted: {len(self.failures())} criterion/output pair(s) fail (marked !)")
                     + (f"; {skipped} one-third-octave band(s) at the low end hold no bin of the spectrum of this "
                        f"record and are not judged" if skipped else "")
                     + f"; PSD over {self.band[0]:g}-{self.band[1]:g} Hz in one-third-octave bands, pseudo-damage "
                       f"with Basquin exponent {self.spec.basquin_exponent:g} (rainflow, ASTM E1049-85)")
        return "\n".join(lines)


def _fmt(name, v) -> str:
    if not math.isfinite(v):
        return "n/a" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if name == "vaf":
        return f"{v:.3f}"
    if name == "psd_db":
        return f"{v:.2f}"
    return f"{v:.4f}"


def third_octave_bands(band: Sequence[float]) -> np.ndarray:
    """``(K, 3)`` rows ``[lower edge, centre, upper edge]`` Hz of the base-10 one-third-octave bands
    (IEC 61260: ``fc = 10^(k/10)``, edges ``fc 10^(-+1/20)``) whose centres lie in ``band``."""
    lo, hi = float(band[0]), float(band[1])
    k0 = math.ceil(10 * math.log10(max(lo, 1e-6)) - 1e-9)
    k1 = math.floor(10 * math.log10(hi) + 1e-9)
    fc = 10.0 ** (np.arange(k0, k1 + 1) / 10.0)
    return np.column_stack([fc * 10 ** -0.05, fc, fc * 10 ** 0.05])


def running_rms(x: ArrayLike, n: int) -> np.ndarray:
    """RMS of ``x`` (N, c) over every window of ``n`` consecutive samples, ``(N - n + 1, c)``."""
    x = np.asarray(x, float)
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x**2]), axis=0)
    return np.sqrt(np.maximum(c[n:] - c[:-n], 0.0) / n)


def pseudo_damage(x: ArrayLike, exponent: float) -> float:
    """``sum_i n_i S_i^k`` over the rainflow cycles of the series ``x`` (ASTM E1049-85, ``rainflow``)."""
    import rainflow

    return float(sum(count * rng**exponent for rng, count in rainflow.count_cycles(np.asarray(x, float))))


def assess(y: ArrayLike, r: ArrayLike, *, ts: float, spec: AcceptanceSpec, names: Sequence[str],
           band: Sequence[float] | None = None) -> Assessment:
    """The acceptance criteria of the response ``y`` against the target ``r`` (module docstring).

    Parameters
    ----------
    y, r : (N, p) arrays, finite, the same shape
    ts : float, sampling time in s
    spec : AcceptanceSpec, the tolerances
    names : p output names
    band : (lo, hi) Hz, the evaluation band when ``spec.band`` is None (default :func:`studio.comfort.default_band`)

    Raises
    ------
    DimensionError  shapes differ
    TargetError     NaN/inf, or a record too short for the window or the band's lowest one-third octave
    """
    y = np.asarray(y, float)
    r = np.asarray(r, float)
    names = tuple(names)
    if y.ndim != 2 or y.shape != r.shape or y.shape[1] != len(names):
        raise DimensionError(f"response {y.shape} and target {r.shape} must both be (N, {len(names)}) for the "
                             f"outputs {list(names)}")
    if not (np.isfinite(y).all() and np.isfinite(r).all()):
        raise TargetError("the response or the target holds NaN/inf; clean it before assessing the run")
    N = y.shape[0]
    nwin = int(round(spec.window / ts))
    if nwin < 1 or nwin > N:
        raise TargetError(f"[acceptance].window = {spec.window:g} s is {nwin} samples; the record has {N}: "
                          f"give a window between ts and the record's length")
    band = tuple(spec.band) if spec.band is not None else (tuple(band) if band is not None else default_band(ts))
    bands = third_octave_bands(band)
    if bands.shape[0] == 0:
        raise TargetError(f"the evaluation band {band[0]:g}-{band[1]:g} Hz holds no one-third-octave centre; "
                          f"widen [acceptance].band")
    # Welch segments resolving the lowest band (>= 2 bins across it), at most two thirds of the record (two
    # segments overlapping by half, at least: a 20 s record at 200 Hz resolves the 0.5 Hz band with one bin)
    width = bands[0, 2] - bands[0, 0]
    want = 2 ** math.ceil(math.log2(max(16.0, 2.0 / (width * ts))))
    nper = int(min(want, 2 ** int(math.floor(math.log2(max(2 * N // 3, 16))))))
    if nper > N:
        raise TargetError(f"the record has {N} samples, too short for a spectrum; at least {nper} are needed")
    f, Py = welch_psd(y, ts, nperseg=nper)
    _, Pr = welch_psd(r, ts, nperseg=nper)
    df = f[1] - f[0]
    vaf = metrics.vaf(y, r)
    rms_r = metrics.rms(r)
    rel = metrics.rms_error(y, r) / np.where(rms_r > 0, rms_r, np.inf)
    win = running_rms(y - r, nwin).max(axis=0) / np.where(rms_r > 0, rms_r, np.inf)
    lo_d, hi_d = spec.damage_ratio
    out = []
    for j, name in enumerate(names):
        # one-third-octave band powers of response and target
        pw_y, pw_r, centres = [], [], []
        empty = 0
        for lo, fc, hi in bands:
            sel = (f >= lo) & (f < hi)
            if not sel.any():
                empty += 1
                continue
            pw_y.append(Py[sel, j].sum() * df)
            pw_r.append(Pr[sel, j].sum() * df)
            centres.append(fc)
        pw_y, pw_r, centres = np.array(pw_y), np.array(pw_r), np.array(centres)
        judged = pw_r >= pw_r.max() * 10 ** (spec.psd_floor_db / 10) if pw_r.size else pw_r.astype(bool)
        with np.errstate(divide="ignore", invalid="ignore"):
            db = 10 * np.log10(pw_y / pw_r)
        if judged.any():
            k = int(np.argmax(np.where(judged, np.abs(db), -np.inf)))
            worst, at = float(abs(db[k])), float(centres[k])
        else:
            worst, at = float("nan"), None
        Dy = pseudo_damage(y[:, j], spec.basquin_exponent)
        Dr = pseudo_damage(r[:, j], spec.basquin_exponent)
        ratio = Dy / Dr if Dr > 0 else float("inf")
        crit = [
            Criterion("vaf", name, float(vaf[j]), f">= {spec.vaf_min:g}", bool(vaf[j] >= spec.vaf_min),
                      MappingProxyType({})),
            Criterion("rms_error", name, float(rel[j]), f"<= {spec.rms_error_max:g}",
                      bool(rel[j] <= spec.rms_error_max), MappingProxyType({})),
            Criterion("psd_db", name, worst, f"<= {spec.psd_tolerance_db:g} dB",
                      bool(math.isfinite(worst) and worst <= spec.psd_tolerance_db),
                      MappingProxyType({"worst_band_hz": at, "signed_db_at_worst": None if at is None else
                                        float(db[k]), "bands_judged": int(judged.sum()),
                                        "bands_below_floor": int((~judged).sum()),
                                        "bands_without_bins": int(empty)})),
            Criterion("window_error", name, float(win[j]), f"<= {spec.window_error_max:g}",
                      bool(win[j] <= spec.window_error_max), MappingProxyType({"window_s": nwin * ts})),
            Criterion("damage", name, float(ratio), f"in [{lo_d:g}, {hi_d:g}]", bool(lo_d <= ratio <= hi_d),
                      MappingProxyType({"damage_response": Dy, "damage_target": Dr})),
        ]
        out += crit
    return Assessment(outputs=names, criteria=tuple(out), spec=spec, band=(float(band[0]), float(band[1])))
