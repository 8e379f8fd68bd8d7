"""Measurement: half car on a two-post rig and full car on a four-poster, designed on a model, run on a system.

Per output: VAF of feed-forward only and of the three sliding-mode laws (paper.md "VAF"), the closed-loop
spectral radius on the system and whether a unit-circle mode is defective (a growing mode) or not.
The target is the multi-track ISO 8608 road (:func:`studio.signals.iso8608_tracks`) driven through the
*system*; the feed-forward drive is designed on the *model* (:func:`studio.feedforward.feedforward`).

Parameters (typical compact passenger car, whole car lumped per axle for the half car):
sprung mass 1200 kg, pitch inertia 1800 kg m² (radius of gyration 1.22 m), roll inertia 450 kg m²
(0.61 m), CoM 1.1 m behind the front axle and 1.5 m ahead of the rear (wheelbase 2.6 m, 58 % of the
weight on the front), half tracks 0.75 m, per corner suspension 22 / 18 kN/m (front/rear; body modes
about 1.2-1.3 Hz), dampers 1700 / 1300 N s/m (about 30 % of critical), wheels 40 / 35 kg, tyres
200 kN/m (wheel hop about 12 Hz). The system differs by 8-20 % (heavier and longer body, CoM 0.1 m
further back, softer springs, worn dampers, heavier wheels, tyre pressures differing left/right).

Usage::

    .venv/bin/python benchmarks/multi_actuator.py [--rig half|full|both] [--surface auto|0.3,...]
                                                  [--phi 0.0] [--observer deadbeat|0.3] [--length 20]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studio.discretize import discretize  # noqa: E402
from studio.feedforward import feedforward  # noqa: E402
from studio.loop import closed_loop_matrix  # noqa: E402
from studio.metrics import vaf  # noqa: E402
from studio.plant import full_car, half_car  # noqa: E402
from studio.signals import iso8608_tracks  # noqa: E402
from studio.simulate import lsim, simulate  # noqa: E402
from studio.smc import build_controller, design_surface  # noqa: E402
from studio.structure import canonical_form  # noqa: E402

TS = 0.005
_CORNER = {"f": dict(c_c=22000.0, d_c=1700.0, m_w=40.0, c_w=200000.0),
           "r": dict(c_c=18000.0, d_c=1300.0, m_w=35.0, c_w=200000.0)}


def full_params():
    """(model, system) of the full car."""
    model = dict(m_c=1200.0, I_p=1800.0, I_r=450.0, a_f=1.1, a_r=1.5, t_f=0.75, t_r=0.75)
    for c in ("fl", "fr", "rl", "rr"):
        for k, v in _CORNER[c[0]].items():
            model[f"{k}{c}"] = v
    system = dict(model, m_c=1380.0, I_p=2070.0, I_r=500.0, a_f=1.2, a_r=1.4)
    for c, damper in (("fl", 0.8), ("fr", 0.9), ("rl", 0.85), ("rr", 0.9)):
        system[f"c_c{c}"] = model[f"c_c{c}"] * 0.88
        system[f"d_c{c}"] = model[f"d_c{c}"] * damper
        system[f"m_w{c}"] = model[f"m_w{c}"] * 1.1
        system[f"c_w{c}"] = model[f"c_w{c}"] * (1.1 if c[1] == "l" else 0.9)
    return model, system


def half_params():
    """(model, system) of the half car: the full car's axles lumped (two corners per axle)."""
    fm, fs = full_params()

    def lump(p):
        out = {k: p[k] for k in ("m_c", "I_p", "a_f", "a_r")}
        for ax in ("f", "r"):
            for k in ("c_c", "d_c", "m_w", "c_w"):
                out[f"{k}{ax}"] = p[f"{k}{ax}l"] + p[f"{k}{ax}r"]
        return out

    return lump(fm), lump(fs)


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


def measure(rig, *, surface="auto", phi=0.0, observer="deadbeat", length=20.0, seed=1, road_class="C",
            speed=20.0, leak=1.0):
    if rig == "half":
        sp, (pm, ps) = half_car(), half_params()
        pos = [(0.0, 0.0), (pm["a_f"] + pm["a_r"], 0.0)]
    else:
        sp, (pm, ps) = full_car(), full_params()
        L = pm["a_f"] + pm["a_r"]
        pos = [(0.0, pm["t_f"]), (0.0, -pm["t_f"]), (L, pm["t_r"]), (L, -pm["t_r"])]
    model, system = discretize(sp, pm, TS), discretize(sp, ps, TS)
    road = iso8608_tracks(road_class=road_class, speed=speed, length=length, ts=TS, seed=seed, positions=pos)
    r, _ = lsim(system.A, system.B, system.C, system.D, road)
    drive = feedforward(model, r)
    cf = canonical_form(model.A, model.B, model.C)
    surf = design_surface(cf, radius=surface if surface == "auto" else float(surface))
    Phi = phi * np.eye(model.m)
    obs = {"poles": "deadbeat"} if observer == "deadbeat" else {"radius": float(observer)}
    rows = {"ff": (vaf(simulate(system, None, drive.u_ff, r).y, r), np.nan, [])}
    for kind in ("smc", "smc_de", "smc_seo"):
        extra = obs if kind == "smc_seo" else ({"leak": leak} if kind == "smc_de" else {})
        ctrl = build_controller(kind, cf, surf, Phi, Ts=TS, **extra)
        sim = simulate(system, ctrl, drive.u_ff, r)
        Acl = closed_loop_matrix(system.A, system.B, system.C, ctrl)
        rows[kind] = (vaf(sim.y, r), sim.spectral_radius, defective_unit_modes(Acl))
    return sp, surf, rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--rig", default="both", choices=["half", "full", "both"])
    ap.add_argument("--surface", default="auto")
    ap.add_argument("--phi", type=float, default=0.0)
    ap.add_argument("--observer", default="deadbeat")
    ap.add_argument("--length", type=float, default=20.0)
    ap.add_argument("--leak", type=float, default=1.0)
    a = ap.parse_args(argv)
    for rig in (["half", "full"] if a.rig == "both" else [a.rig]):
        for surface in a.surface.split(","):
            sp, surf, rows = measure(rig, surface=surface, phi=a.phi, observer=a.observer, length=a.length,
                                     leak=a.leak)
            print(f"\n{rig} car, surface {surface} (movable radius {surf.radius if surf.radius is not None else 0:.3g},"
                  f" sliding radius {surf.sliding_radius:.4f}), Phi = {a.phi}, observer {a.observer}")
            print("  " + " ".join(f"{o[:14]:>14}" for o in sp.output_names) + "   rho(Acl)  defective")
            for kind, (v, rho, bad) in rows.items():
                print(f"{kind:>7} " + " ".join(f"{x:14.3f}" for x in v) + f"   {rho:8.5f}  {bad}")


if __name__ == "__main__":
    main()
