"""Measurement: half car on a two-post rig and full car on a four-poster, designed on a model, run on a system.

Starts from ``problems/half_car_two_post.toml`` and ``problems/full_car_four_poster.toml`` and varies what the
comments of those files justify: sampling time, outputs, surface radius, Φ, observer radius, estimator leak.
Each variant is one :func:`studio.pipeline.run` (target driven through the *system*, feed-forward and laws
designed on the *model*). Printed per law: VAF per output (paper.md "VAF"), whether (19) beats the feed-forward
on every output, the closed-loop spectral radius on the system and whether a unit-circle mode is defective
(a growing mode). Parameter values: see the problem files (compact car, 1200 kg sprung mass; the specimen is
loaded, with softer springs, worn dampers, heavier wheels and tyre pressures differing left/right).

Usage::

    .venv/bin/python benchmarks/multi_actuator.py                       # both problem files as they are
    .venv/bin/python benchmarks/multi_actuator.py --rig full --ts 0.005 --surface auto,0.5,0.9,0.95
    .venv/bin/python benchmarks/multi_actuator.py --rig full --phi 0,0.3 --observer 0.2,0.5 --leak 1,0.95
    .venv/bin/python benchmarks/multi_actuator.py --rig full --outputs heave_velocity,heave_acceleration,...
    .venv/bin/python benchmarks/multi_actuator.py --study               # the variants behind the comments
    .venv/bin/python benchmarks/multi_actuator.py --quick               # smoke test: both rigs on a 2 s target

Figures measured with ``--study`` (ISO 8608 class C, 20 m/s, 20 s, seed 1; worst output, estimator (21)-(22) /
observer (23)-(24); "(19) > ff": the direct law beats the feed-forward on every output):

- full car as the file (Ts = 2.5 ms, radius 0.95, Φ = 0.3, leak 0.95, observer 0.5): 99.938 / 99.900 %,
  (19) > ff; spectral radius on the system 0.99977 (estimator), 1 (observer: the four z = 1 zeros, not defective).
- the same at Ts = 5 ms: 99.56 / 99.04 %; the best found at 5 ms (radius 0.95, Φ = 0, observer 0.2):
  99.65 / 99.35 %, limited by the roll and pitch accelerations (the sigma loop rings at 26-39 Hz on the system).
  With the surface of the parent commit's ``auto`` (Nelder–Mead over 12 gains, stopped at movable radius 0.93,
  the suspensions' exp(-Ts c/d) not set aside; Φ = 0.85, observer 0.7, leak 1): 64.8 / 31.6 % on the wheel
  velocity and (19) unstable (spectral radius 1.026).
- full car at 2.5 ms, surface radius: dead-beat 99.69 / 99.38 %, 0.5: 99.74 / 99.49 %, 0.9: 99.90 / 99.86 %,
  0.95: 99.94 / 99.90 %; (19) beats the feed-forward on the wheel velocity only at 0.95 (88.0, 88.7, 94.5, 96.4 %).
- Φ = 0 instead of 0.3: 99.97 / 99.94 %; leak 1 instead of 0.95: 99.95 / 99.90 % (spectral radius 1).
- all four wheel velocities with the body outputs: spectral radius 2.4-6.9 on the system; a suspension
  deflection instead of the wheel velocity: 9.9-11.3.
- half car as the file (Ts = 5 ms, dead-beat surface, Φ = 0.85, leak 0.95, observer 0.7): 99.72 / 99.56 %,
  (19) > ff; with Φ = 0: 99.29 / 99.15 %.

The study takes about 4 minutes.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studio import pipeline  # noqa: E402
from studio.errors import StudioError  # noqa: E402
from studio.loop import closed_loop_matrix  # noqa: E402
from studio.problem import SurfaceSpec, load_problem  # noqa: E402

FILES = {"half": ROOT / "problems" / "half_car_two_post.toml", "full": ROOT / "problems" / "full_car_four_poster.toml"}
BODY = ("heave_velocity", "heave_acceleration", "pitch_rate", "pitch_acceleration", "roll_rate", "roll_acceleration")
CORNERS = ("fl", "fr", "rl", "rr")


def defective_unit_modes(Acl, tol=1e-7):
    """Unit-circle eigenvalues whose algebraic multiplicity exceeds the geometric one (growing modes)."""
    lam = np.linalg.eigvals(Acl)
    out = []
    for z in np.unique(np.round(lam[np.abs(np.abs(lam) - 1) < tol], 6)):
        alg = int(np.sum(np.abs(lam - z) < 1e-5))
        geo = Acl.shape[0] - np.linalg.matrix_rank(Acl - z * np.eye(Acl.shape[0]), tol=1e-8)
        if alg > geo:
            out.append((complex(z), alg, geo))
    return out


def variant(problem, *, ts=None, outputs=None, surface=None, phi=None, observer=None, leak=None):
    """The problem with some of its settings replaced (dataclasses.replace on the typed sections)."""
    plant, ctrl = problem.plant, problem.controller
    if ts is not None or outputs is not None:
        plant = dataclasses.replace(plant, ts=plant.ts if ts is None else float(ts),
                                    outputs=plant.outputs if outputs is None else tuple(outputs))
    kw = {}
    if surface is not None:
        kw["surface"] = SurfaceSpec(radius="auto" if surface == "auto" else float(surface))
    if phi is not None:
        kw["Phi"] = tuple(float(x) for x in np.broadcast_to(np.asarray(phi, float), (len(plant_inputs(problem)),)))
    if observer is not None:
        kw["observer"] = dataclasses.replace(ctrl.observer, radius=float(observer), poles=None, L=None)
    if leak is not None:
        kw["estimator_leak"] = float(leak)
    return dataclasses.replace(problem, plant=plant, controller=dataclasses.replace(ctrl, **kw))


def plant_inputs(problem):
    return pipeline.plant_of(problem).input_names


def measure(problem):
    """``(output names, rows)``: per law the VAF vector, 'beats ff', spectral radius, defective unit modes."""
    res = pipeline.run(problem)
    ff = np.asarray(res.metrics["ff"]["vaf"])
    rows = {}
    for kind, met in res.metrics.items():
        v = np.asarray(met["vaf"])
        ctrl = res.design.controllers.get(kind) if res.design is not None else None
        Acl = closed_loop_matrix(res.system.A, res.system.B, res.system.C, ctrl)
        rows[kind] = (v, bool(np.all(v > ff)) if kind == "smc" else None, met["spectral_radius"],
                      defective_unit_modes(Acl))
    return res, rows


def show(title, res, rows):
    names = res.symbolic.output_names
    surf = res.design.surface if res.design is not None else None
    rad = np.max(np.abs(surf.movable), initial=0.0) if surf is not None else 0.0
    extra = "" if surf is None else (
        f" (surface {surf.how}, movable radius {rad:.3g}, near-fixed {surf.near_fixed.size})")
    print(f"\n{title}{extra}")
    print("        " + " ".join(f"{o[:14]:>14}" for o in names) + "      min   rho(Acl)  defective")
    for kind, (v, beats, rho, bad) in rows.items():
        tag = "" if beats is None else (" >ff" if beats else " <ff")
        print(f"{kind:>7} " + " ".join(f"{x:14.3f}" for x in v) + f" {np.min(v):8.3f}{tag:4} {rho:9.6f}  {bad}")


def _split(text, conv=str):
    return [conv(x) for x in text.split(",") if x]


STUDY = [
    # (rig, label, overrides)
    ("full", "full car as the file (Ts = 2.5 ms)", {}),
    ("full", "full car at Ts = 5 ms", {"ts": 0.005}),
    ("full", "full car at Ts = 5 ms, dead-beat surface", {"ts": 0.005, "surface": "auto"}),
    ("full", "full car at Ts = 5 ms, best found: radius 0.95, Phi 0, observer 0.2", {"ts": 0.005, "phi": 0.0,
                                                                                   "observer": 0.2}),
    ("full", "full car, dead-beat surface", {"surface": "auto"}),
    ("full", "full car, radius 0.5", {"surface": 0.5}),
    ("full", "full car, radius 0.9", {"surface": 0.9}),
    ("full", "full car, Phi 0 (dead-beat reaching)", {"phi": 0.0}),
    ("full", "full car, leak 1 (the paper's estimator)", {"leak": 1.0}),
    ("full", "full car, all four wheel velocities", {"outputs": BODY + tuple(f"wheel_velocity_{c}" for c in CORNERS)}),
    ("full", "full car, suspension deflection instead of the wheel velocity",
     {"outputs": BODY + ("suspension_deflection_fl",), "surface": "auto"}),
    ("half", "half car as the file (Ts = 5 ms)", {}),
    ("half", "half car, Phi 0", {"phi": 0.0}),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", default="both", choices=["half", "full", "both"])
    ap.add_argument("--ts", help="sampling times, e.g. 0.005,0.0025 (default: the file's)")
    ap.add_argument("--surface", help="surface radii or auto, e.g. auto,0.5,0.95")
    ap.add_argument("--phi", help="Phi (one value for every post), e.g. 0,0.3")
    ap.add_argument("--observer", help="observer radii, e.g. 0.2,0.5")
    ap.add_argument("--leak", help="estimator leaks, e.g. 1,0.95")
    ap.add_argument("--outputs", help="comma-separated output names (default: the file's)")
    ap.add_argument("--study", action="store_true", help="the variants behind the problem files' comments")
    ap.add_argument("--quick", action="store_true", help="smoke test: the problem files as they are, on a 2 s target")
    a = ap.parse_args(argv)
    if a.study:
        for rig, label, over in STUDY:
            try:
                res, rows = measure(variant(load_problem(FILES[rig]), **over))
            except StudioError as exc:
                print(f"\n{label}: {exc}")
                continue
            show(label, res, rows)
        return
    grid = {
        "ts": _split(a.ts, float) if a.ts else [None],
        "surface": _split(a.surface) if a.surface else [None],
        "phi": _split(a.phi, float) if a.phi else [None],
        "observer": _split(a.observer, float) if a.observer else [None],
        "leak": _split(a.leak, float) if a.leak else [None],
    }
    outputs = _split(a.outputs) if a.outputs else None
    for rig in (["half", "full"] if a.rig == "both" else [a.rig]):
        base = load_problem(FILES[rig])
        if a.quick:
            base = dataclasses.replace(base, target=dataclasses.replace(base.target, length=2.0))
        for ts in grid["ts"]:
            for surface in grid["surface"]:
                for phi in grid["phi"]:
                    for obs in grid["observer"]:
                        for leak in grid["leak"]:
                            over = dict(ts=ts, outputs=outputs, surface=surface, phi=phi, observer=obs, leak=leak)
                            label = f"{rig} car " + ", ".join(f"{k} {v}" for k, v in over.items()
                                                               if v is not None and k != "outputs")
                            try:
                                res, rows = measure(variant(base, **over))
                            except StudioError as exc:
                                print(f"\n{label}: {exc}")
                                continue
                            show(label, res, rows)


if __name__ == "__main__":
    main()
