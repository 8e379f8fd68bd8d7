"""Simulated campaign of the second run: `studio run`, then `studio iterate` run after run, on a simulated rig
the design model does not describe, beside the drive-file iteration of the industrial tools (studio.twr).

The rig: the quarter car of problems/quarter_car_rig.toml at a parameter point (the system, the heavy specimen;
and the box's vertices with the largest and the smallest body mass), with a fast actuator in front of the drive
that the design model lacks (second order, 60 Hz, damping 0.7, sampled with the plant by exact ZOH), the
sensor noise of [verify] fed back through the law, and the stroke and velocity limits of [verify] (the
progressive spring of [verify.nonlinear] is left out: its terms are written in the plant's states, which the
actuator extends). Each run plays the folder's drive.csv with the law in the loop; its measured response goes to
`studio iterate` (the pipeline function and the report writer the command calls), whose folder is the next
run's. The baseline iterates the drive open loop through the FRF identified from a noise run on the same rig.

    python benchmarks/iterate.py --quick      # the system point, the estimator law, 3 runs, 5 baseline updates
    python benchmarks/iterate.py              # system + 2 vertices, direct and estimator laws, 10 runs, 15
                                              # baseline updates; writes benchmarks/results/iterate.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from studio import metrics
from studio import pipeline as P
from studio.acceptance import assess
from studio.discretize import DiscretePlant, zoh
from studio.io.drive import write_signal_csv
from studio.kernels import stack_loops
from studio.loop import closed_loop
from studio.problem import ObserverSpec, SurfaceSpec, load_problem
from studio.report import write_iteration, write_results
from studio.rig import rig_from_settings
from studio.twr import twr_baseline

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "quarter_car_rig.toml"
ACTUATOR_HZ, ACTUATOR_ZETA = 60.0, 0.7


def with_actuator(sp, params, ts, fa=ACTUATOR_HZ, zeta=ACTUATOR_ZETA) -> DiscretePlant:
    """The plant at ``params`` behind a second-order actuator per drive (continuous), sampled together."""
    Ac, Bc, C = sp.matrices(params)
    n, m = Bc.shape
    w = 2 * np.pi * fa
    Aa = np.kron(np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]), np.eye(m))
    Ba = np.vstack([np.zeros((m, m)), w * w * np.eye(m)])
    A = np.block([[Ac, Bc @ np.hstack([np.eye(m), np.zeros((m, m))])], [np.zeros((2 * m, n)), Aa]])
    B = np.vstack([np.zeros((n, m)), Ba])
    Ad, Bd = zoh(A, B, ts)
    return DiscretePlant(A=Ad, B=Bd, C=np.hstack([C, np.zeros((C.shape[0], 2 * m))]), D=np.zeros((C.shape[0], m)),
                         Ts=ts)


class SimulatedRig:
    """Plays a drive with a law in the loop (or open loop) on the actuator-extended plant with the rig effects."""

    def __init__(self, plant, rig, ts):
        self.plant, self.rig, self.ts, self.count = plant, rig, ts, 0

    def play(self, controller, u, r):
        stack = stack_loops([closed_loop(self.plant.A, self.plant.B, self.plant.C, controller)], params=[{}])
        noise = self.rig.noise
        if noise is not None:
            noise = dataclasses.replace(noise, seed=int(noise.seed) * 1000 + self.count)
        self.count += 1
        rig = dataclasses.replace(self.rig, noise=noise, nonlinear=None)  # the linear plant, limits and noise
        sim = rig.simulate(stack, np.asarray(u, float), np.asarray(r, float), ts=self.ts)
        return np.asarray(sim.y_measured if sim.y_measured is not None else sim.y)[0]


def campaign(problem, res, law, rig, runs, work):
    r = np.asarray(res.target.r)
    folder = work / "run1"
    write_results(res, folder)
    _, u, _, K = P.previous_run(problem, folder, law=law)
    out = []
    for k in range(1, runs + 1):
        y = rig.play(K, u, r)
        a = assess(y, r, ts=problem.ts, spec=problem.acceptance, names=problem.outputs, band=problem.verify.band)
        row = {"run": k, "vaf": metrics.vaf(y, r).tolist(), "accepted": a.passed,
               "failures": [f"{c.name}:{c.output}" for c in a.failures()]}
        if k < runs:
            resp = write_signal_csv(work / f"response{k}.csv", y, names=list(problem.outputs), ts=problem.ts)
            it = P.iterate(problem, folder, resp, law=law)
            folder = work / f"run{k + 1}"
            write_iteration(it, folder)
            u = np.asarray(it.step.u_next)
            row |= {"predicted_next": [it.predicted.get("vaf", o).value for o in problem.outputs],
                    "band": list(it.step.band), "reg": it.step.reg, "statement": it.convergence.words()}
        out.append(row)
        print(f"  {law:7s} run {k:2d}: VAF " + " / ".join(f"{v:.3f}" for v in row["vaf"])
              + ("  accepted" if a.passed else f"  not accepted ({', '.join(row['failures'])})"), flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "iterate.json"))
    args = ap.parse_args(argv)
    problem = load_problem(PROBLEM)
    # a given design, slower than the problem's certified one: behind the 60 Hz actuator the certified laws are
    # unstable (spectral radius 1.12 direct, 1.09 estimator at the system point, measured), and no learning of
    # the feed-forward fixes a loop the actuator destabilises
    problem = dataclasses.replace(problem, controller=dataclasses.replace(
        problem.controller, design="given", surface=SurfaceSpec(radius=0.85), Phi=(0.85,),
        observer=ObserverSpec(radius=0.9)))
    laws = ["smc_de"] if args.quick else ["smc", "smc_de"]
    runs = 3 if args.quick else 10
    updates = 5 if args.quick else 15
    t0 = time.perf_counter()
    res = P.run(problem)
    print(f"studio run: {time.perf_counter() - t0:.1f} s (given design: surface radius 0.85, Phi 0.85, observer "
          f"radius 0.9)")
    sp = res.symbolic
    rig_effects = rig_from_settings(problem.verify, sp)
    points = {"system": dict(problem.params_system)}
    if not args.quick:
        lo = dict(problem.params_model) | {k: v[0] for k, v in problem.box.items()}
        hi = dict(problem.params_model) | {k: v[1] for k, v in problem.box.items()}
        points |= {"vertex (all parameters low)": lo, "vertex (all parameters high)": hi}
    report = {"problem": problem.name, "actuator": {"hz": ACTUATOR_HZ, "zeta": ACTUATOR_ZETA}, "runs": runs,
              "design": "given: surface radius 0.85, Phi 0.85, observer radius 0.9", "points": {}}
    for label, pt in points.items():
        print(f"\n{label}: {pt}")
        plant = with_actuator(sp, pt, problem.ts)
        entry = {"params": pt, "laws": {}}
        for law in laws:
            with tempfile.TemporaryDirectory(prefix="iterate-campaign-") as tmp:
                entry["laws"][law] = campaign(problem, res, law, SimulatedRig(plant, rig_effects, problem.ts), runs,
                                              Path(tmp))
        # the baseline: open loop, FRF from a noise run on the same rig, regularised inverse, gain alpha
        rig = SimulatedRig(plant, rig_effects, problem.ts)
        ver = problem.verify
        peak = None if ver.u_max is None else np.minimum(-np.asarray(ver.u_min), np.asarray(ver.u_max))
        base = twr_baseline(res.system, np.asarray(res.target.r),
                            settings=dataclasses.replace(problem.baseline, iterations=updates),
                            run=lambda u, rig=rig: rig.play(None, u, np.zeros((len(u), res.system.p))),
                            peak_max=peak, rate_max=ver.rate_max)
        entry["baseline"] = {"vaf": np.asarray(base.vaf).tolist(), "band": list(base.band)}
        for i, v in enumerate(np.asarray(base.vaf)):
            print(f"  baseline update {i:2d}: VAF " + " / ".join(f"{x:.3f}" for x in v))
        report["points"][label] = entry
    report["seconds"] = time.perf_counter() - t0
    if not args.quick:
        Path(args.out).write_text(json.dumps(report, indent=2))
        print(f"\nwrote {args.out}")
    return report


if __name__ == "__main__":
    main()
