"""Regenerate the sample measured road target of the quarter car: problems/quarter_car_road.csv and .rsp.

What a lab would bring from a test drive: body velocity and body acceleration of the car on a road. Here
an ISO 8608 class C road at 20 m/s (seed 7, 20 s at Ts = 5 ms, 1 s fades) under the paper's "system"
(paper.md Table 1), with 0.2 % sensor noise on each channel, stands in for the measurement. The CSV
(header ``t,body_velocity,body_acceleration``, one comment line with the units) and the MTS RPC III file
(``.rsp``, float32 samples, channels named as the outputs) hold the same record; use either as
``studio run problems/quarter_car_paper.toml --target problems/quarter_car_road.csv``.

Run ``python problems/make_quarter_car_road.py`` from the repository root; the files are rewritten with
the same samples (fixed seeds, fixed number format; the .rsp header's DATE is the time of writing).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from studio.discretize import discretize  # noqa: E402
from studio.io.rpc3 import write_rpc3  # noqa: E402
from studio.lti import lsim  # noqa: E402
from studio.paper import PAPER_OUTPUTS, TABLE1_SYSTEM  # noqa: E402
from studio.plant import quarter_car  # noqa: E402
from studio.signals import iso8608_road  # noqa: E402

SYSTEM = dict(TABLE1_SYSTEM)  # paper.md Table 1
TS = 0.005
OUTPUTS = PAPER_OUTPUTS
UNITS = ("m/s", "m/s^2")
NOISE = 0.002  # fraction of each channel's RMS


def make_road():
    """``(t, r)``: the measured target, (N,) and (N, 2)."""
    system = discretize(quarter_car(outputs=OUTPUTS), SYSTEM, TS)
    road = iso8608_road(road_class="C", speed=20.0, length=20.0, ts=TS, seed=7, taper=1.0)
    r, _ = lsim(system.A, system.B, system.C, system.D, road[:, None])
    rng = np.random.default_rng(70)
    r = r + rng.standard_normal(r.shape) * NOISE * np.sqrt(np.mean(r**2, axis=0))
    return np.arange(r.shape[0]) * TS, r


def main():
    t, r = make_road()
    lines = ["# sample measured target: body velocity [m/s] and body acceleration [m/s^2] (make_quarter_car_road.py)",
             "t," + ",".join(OUTPUTS)]
    lines += [f"{tk:.3f}," + ",".join(f"{v:.9e}" for v in row) for tk, row in zip(t, r)]
    (HERE / "quarter_car_road.csv").write_text("\n".join(lines) + "\n")
    write_rpc3(HERE / "quarter_car_road.rsp", r, names=list(OUTPUTS), units=list(UNITS), ts=TS)


if __name__ == "__main__":
    main()
