"""Regenerate the noise-run records of the quarter-car *system* used by quarter_car_identified.toml.

A lab would measure these: the rig drives the base displacement under the tyre with broadband noise
and records body velocity and body acceleration. Here the "system" of paper.md Table 1
(m_c = 300 kg, m_w = 30 kg, c_c = 7000 N/m, c_w = 22000 N/m, d_c = 1100 N s/m), sampled with exact
zero-order hold at Ts = 5 ms, stands in for the specimen:

* drive: white Gaussian base displacement, RMS 2 mm, held constant over each 5 ms step (a digital rig);
* sensor noise: white Gaussian, 2 % of each output's RMS, added to both outputs;
* quarter_car_record.csv: 60 s (12 000 samples, seed 61) for identification;
  quarter_car_validation.csv: 30 s (6 000 samples, seed 62) for validation.

Run ``python problems/make_quarter_car_record.py`` from the repository root; the files are rewritten
identically (fixed seeds, fixed number format).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from studio.discretize import discretize  # noqa: E402
from studio.lti import lsim  # noqa: E402
from studio.paper import PAPER_OUTPUTS, TABLE1_SYSTEM  # noqa: E402
from studio.plant import quarter_car  # noqa: E402

SYSTEM = dict(TABLE1_SYSTEM)  # paper.md Table 1
TS = 0.005
OUTPUTS = PAPER_OUTPUTS
DRIVE_RMS = 0.002  # m
NOISE = 0.02  # fraction of each output's RMS
RECORDS = {"quarter_car_record.csv": (60.0, 61), "quarter_car_validation.csv": (30.0, 62)}


def make_record(length, seed):
    """``(t, u, y)`` of one noise run: ``u`` (N, 1) base displacement, ``y`` (N, 2) measured outputs."""
    plant = discretize(quarter_car(outputs=OUTPUTS), SYSTEM, TS)
    rng = np.random.default_rng(seed)
    N = int(round(length / TS))
    u = DRIVE_RMS * rng.standard_normal((N, 1))
    y, _ = lsim(plant.A, plant.B, plant.C, plant.D, u)
    y = y + NOISE * y.std(axis=0) * rng.standard_normal(y.shape)
    return np.arange(N) * TS, u, y


def write_csv(path, t, u, y):
    header = "t,x_0," + ",".join(OUTPUTS)
    data = np.column_stack([t, u, y])
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt=["%.3f", "%.8e", "%.8e", "%.8e"])


def main():
    for name, (length, seed) in RECORDS.items():
        t, u, y = make_record(length, seed)
        write_csv(HERE / name, t, u, y)
        print(f"wrote {HERE / name} ({t.size} samples, {(HERE / name).stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
