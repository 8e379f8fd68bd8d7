"""Regenerate ``two_mass_shaker_target.csv``, the table-displacement target of two_mass_shaker_nmp.toml.

The target stands in for a shaker test specification: a random table displacement, band-limited to
2–30 Hz (random phases, flat amplitude in the band, seed 7), RMS 1 mm, 20 s at Ts = 5 ms (4000 samples),
with a 1 s raised-cosine fade-in and fade-out, and 0.25 s of rest before and after: the quiet lead-in is
the room the non-causal drive needs for its pre-actuation (17 samples for the zero at z = -3.95).

Run ``python problems/make_shaker_target.py`` from the repository root; the file is rewritten identically
(fixed seed, fixed number format).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TS = 0.005
LENGTH = 20.0
BAND = (2.0, 30.0)
RMS = 1e-3
FADE = 1.0
REST = 0.25
SEED = 7


def shaker_target() -> np.ndarray:
    n = int(round(LENGTH / TS))
    rest = int(round(REST / TS))
    n -= 2 * rest
    rng = np.random.default_rng(SEED)
    f = np.fft.rfftfreq(n, TS)
    spec = np.where((f >= BAND[0]) & (f <= BAND[1]), np.exp(2j * np.pi * rng.random(f.size)), 0.0)
    x = np.fft.irfft(spec, n)
    k = int(round(FADE / TS))
    w = np.ones(n)
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(k) / k)
    w[:k] = ramp
    w[n - k :] = ramp[::-1]
    x = x * w
    x = np.concatenate([np.zeros(rest), x, np.zeros(rest)])
    return RMS * x / np.sqrt(np.mean(x**2)) + 0.0  # + 0.0: no "-0" in the file


def main() -> None:
    r = shaker_target()
    t = np.arange(r.size) * TS
    lines = ["t,table_displacement"] + [f"{a:.3f},{b:.9e}" for a, b in zip(t, r)]
    (HERE / "two_mass_shaker_target.csv").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
