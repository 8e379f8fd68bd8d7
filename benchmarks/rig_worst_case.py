"""Worst case over the parameter box of the three sliding-mode laws on a simulated rig, before and after
anti-windup and the noise (bandwidth) design.

    .venv/bin/python benchmarks/rig_worst_case.py [--rig file|noise3|tight] [--no-certify] [--problem PATH]
    .venv/bin/python benchmarks/rig_worst_case.py --quick   # smoke test (seconds; see --help)

(about 1.5 minutes per rig on two cores; certificates are computed once and cached across rigs).

Rigs: the problem file's ``[verify]`` (problems/quarter_car_rig.toml: 0.1 % sensor noise, +-7.5 cm stroke,
2 m/s actuator velocity, progressive spring), the same with 0.3 % noise, and a tight actuator (+-6 cm,
1.5 m/s). Designs per law (surface S, reaching law Φ, observer gain L, estimator leak λ):

* ``hand-picked``: the paper's S = [0.123, 0.00058], Φ = 0, dead-beat L (the commanded drive fed back);
* ``file``: the problem file's design (surface radius 0.3, Φ = 0, dead-beat L);
* ``LMI``: the synthesised proposal of :func:`studio.lmi.synthesis.candidate_designs` that screens best
  (smallest spectral radius at the cover nodes, the synthesis' own ranking);
* ``+aw``: the same law fed the drive actually applied (:func:`studio.smc.with_anti_windup`);
* ``+bw``: Φ, λ and the observer radius chosen from the noise and the target by
  :func:`studio.noise.design_bandwidth` on the design's surface (with anti-windup);
* ``LMI picked``: :func:`studio.verify.pick_design` over the 12 best-screened LMI proposals with anti-windup;
* ``designed``: :func:`studio.noise.design_bandwidth` over surfaces of radius 0.3, 0.5, 0.7 and 0.85 x Φ x
  (λ or observer radius), with anti-windup: the prediction's choice;
* ``picked``: :func:`studio.verify.pick_design` over all the anti-windup candidates above (and the
  designer's shortlist): the best worst case over the box among the certified ones with the nominal floor.

``pick_design`` certifies lazily, best first (:func:`studio.lmi.certify.certify_controller`; a rate < 1 for
the full loop, or for the motion relative to the z = 1 offset line, counts).

Per law: the worst VAF over the box (velocity / acceleration, percent, the verifier's measured outputs),
the largest closed-loop spectral radius, the number of box points where a limit acted, and the
nominal (ideal system: the system point without rig effects) acceleration VAF. ``ok`` marks the issue's goal:
>= 99.5 % on both outputs in the worst case, no growing mode, nominal no worse than the file's design by
more than 0.05 points.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from studio import metrics
from studio.box import box_points
from studio.discretize import discretize
from studio.lmi.certify import certify_controller
from studio.lmi.synthesis import PHIS, SURFACE_DISKS, candidate_designs
from studio.noise import bandwidth_candidates, design_bandwidth
from studio.paper import HAND_PICKED
from studio.pipeline import acceleration_outputs, box_of, design_of, drive_of, plant_of, plants_of, target_of
from studio.problem import load_problem
from studio.simulate import simulate
from studio.smc import build_controller, design_surface, surface_from_S, with_anti_windup
from studio.verify import pick_design, worst_case_evaluator

KINDS = ("smc", "smc_de", "smc_seo")
GOAL = 99.5
SURFACE_RADII = (0.3, 0.5, 0.7, 0.85)
LMI_TOP = 12  # LMI proposals per law evaluated over the box (best screened first)


def rigs(verify):
    noise = np.asarray(verify.noise, dtype=float)
    return {
        "file": ("the problem file's rig (0.1 % noise, +-7.5 cm, 2 m/s)", verify),
        "noise3": ("0.3 % sensor noise", dataclasses.replace(verify, noise=tuple(3 * noise))),
        "tight": ("tight actuator (+-6 cm, 1.5 m/s)", dataclasses.replace(verify, u_min=(-0.06,), u_max=(0.06,),
                                                                          rate_max=(1.5,))),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", default=str(Path(__file__).resolve().parents[1] / "problems" / "quarter_car_rig.toml"))
    ap.add_argument("--rig", choices=("file", "noise3", "tight"), action="append")
    ap.add_argument("--no-certify", action="store_true", help="pick by the worst case without certificates")
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: the file's rig, law smc, 2 s target, 4 random points (4 vertices for the "
                         "bandwidth design), 2 LMI proposals of one surface disk and one Phi, 2 surface radii, "
                         "no certificates")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    problem = load_problem(args.problem)
    kinds, lmi_top, radii, lmi_opts = KINDS, LMI_TOP, SURFACE_RADII, {}
    if args.quick:
        args.rig, args.no_certify = ["file"], True
        kinds, lmi_top, radii = ("smc",), 2, SURFACE_RADII[::2]
        lmi_opts = {"surface_disks": SURFACE_DISKS[:1], "phis": PHIS[:1]}
        problem = dataclasses.replace(problem, target=dataclasses.replace(problem.target, length=2.0),
                                      verify=dataclasses.replace(problem.verify, points=("random",), samples=4))
    sp = plant_of(problem)
    model, system = plants_of(problem, sp)
    design = design_of(problem, model)
    target = target_of(problem, system)
    drive = drive_of(problem, model, target.r)
    r, u_ff, ts = np.asarray(target.r), np.asarray(drive.u_ff), problem.ts
    cf, box = design.canonical, box_of(problem, sp)
    pts = [problem.params_model, problem.params_system] + box_points(problem.box, problem.params_model,
                                                                      kind="vertices")[:4 if args.quick else None]
    plants = [discretize(sp, pt, ts) for pt in pts]

    def nominal(K):
        return metrics.vaf(simulate(system, K, u_ff, r).y, r)

    base_nominal = {k: nominal(design.controllers[k]) for k in kinds}
    floor = {k: base_nominal[k] - 0.05 for k in kinds}
    cert_cache: dict = {}

    def certified(name, K):
        key = (K.kind, K.Ak.tobytes(), K.Bk.tobytes(), K.Ck.tobytes(), K.Dk.tobytes())
        if key not in cert_cache:
            t = time.perf_counter()
            e = certify_controller(sp, ts, box, K, find_gamma=False)
            ok = e.get("rate") is not None or e.get("complement_rate") is not None
            cert_cache[key] = ok
            print(f"    certified {name}: {'yes' if ok else 'no'} (rate {e.get('rate')}, off z=1 "
                  f"{e.get('complement_rate')}; {time.perf_counter() - t:.1f} s)")
        return cert_cache[key]

    hand_surf = surface_from_S(cf, [list(row) for row in HAND_PICKED["S"]], model.C, model.B)
    base = {
        "hand-picked": {k: build_controller(k, cf, hand_surf, np.diag(HAND_PICKED["Phi"]), Ts=ts) for k in kinds},
        "file": dict(design.controllers),
    }
    lmi = {}
    for k in kinds:
        c = candidate_designs(sp, ts, box, k, nominal=model, **lmi_opts)["candidates"]
        lmi[k] = [d["controller"] for d in c[:lmi_top]]
    base["LMI"] = {k: dataclasses.replace(lmi[k][0], Baw=None) for k in kinds}
    print(f"set-up {time.perf_counter() - t0:.1f} s; nominal (ideal system) VAF of the file's design: "
          + ", ".join(f"{k} {v[0]:.5f}/{v[1]:.3f}" for k, v in base_nominal.items()))
    for key in args.rig or ("file", "noise3", "tight"):
        title, st = rigs(problem.verify)[key]
        t1 = time.perf_counter()
        print(f"\n== {title}: noise std {tuple(float(x) for x in st.noise)}, stroke [{st.u_min[0]}, {st.u_max[0]}], "
              f"rate {st.rate_max[0]} ==")
        evaluate = worst_case_evaluator(sp, u_ff, r, ts=ts, box=problem.box, model_params=problem.params_model,
                                        system_params=problem.params_system, settings=st,
                                        wk_channels=acceleration_outputs(sp))

        def bandwidth(kind, surf, st=st):
            ctrls, labels = bandwidth_candidates(kind, cf, surf, Ts=ts, leaks=(1.0, 0.999))
            return design_bandwidth(ctrls, plants, u_ff, r, noise_std=st.noise, u_min=st.u_min, u_max=st.u_max,
                                    rate_max=st.rate_max, labels=labels)

        def short(lab):
            return ", ".join(f"{a}={b:.3g}" if isinstance(b, float) else f"{a}={b}" for a, b in lab.items()
                             if a not in ("kind", "surface"))

        rows: dict = {name: {} for name in ("hand-picked", "hand-picked +aw", "hand-picked +aw +bw", "file",
                                            "file +aw", "file +aw +bw", "LMI", "LMI +aw", "LMI picked",
                                            "designed", "picked")}
        notes = []
        for k in kinds:
            cands = {}  # every candidate of this law, evaluated over the box in one call
            for name in ("hand-picked", "file", "LMI"):
                cands[name] = base[name][k]
                cands[name + " +aw"] = with_anti_windup(base[name][k])
            for name, surf in (("hand-picked", hand_surf), ("file", design.surface)):
                bd = bandwidth(k, surf)
                cands[name + " +aw +bw"] = bd.controller
                notes.append(f"{name} +aw +bw, {k}: {short(bd.labels[bd.index])}")
            lmi_names = []
            for i, K in enumerate(lmi[k]):
                cands[f"LMI#{i}"] = with_anti_windup(K)
                lmi_names.append(f"LMI#{i}")
            surfaces = [design_surface(cf, radius=rad) for rad in radii]
            bd = bandwidth(k, surfaces)
            cands["designed"] = bd.controller
            notes.append(f"designed, {k}: {short(bd.labels[bd.index])} ({bd.rule})")
            shortlist = {f"designed#{i} ({short(bd.labels[i])})": bd.candidates[i] for i in bd.shortlist(3)}
            cands.update(shortlist)
            worst = evaluate(cands)

            def cached(ctrls, worst=worst):
                return {n: worst[n] for n in ctrls}

            cert = None if args.no_certify else certified
            lmi_pick = pick_design({n: cands[n] for n in lmi_names}, cached, certified=cert, nominal=nominal,
                                   nominal_floor=floor[k], goal=GOAL)
            pool = [n for n in cands if n.endswith("+aw") or n.endswith("+bw") or n.startswith("designed")]
            pick = pick_design({n: cands[n] for n in pool + lmi_names}, cached, certified=cert, nominal=nominal,
                               nominal_floor=floor[k], goal=GOAL)
            for name in rows:
                src = {"LMI picked": lmi_pick.name, "picked": pick.name}.get(name, name)
                rows[name][k] = None if src is None else (cands[src], worst[src], src)
            notes.append(f"LMI picked, {k}: {lmi_pick.name}; picked, {k}: {pick.name} ({pick.rule})")
        head = f"{'design':<20}" + "".join(f"| {k:<40}" for k in kinds)
        print(head + "\n" + f"{'':<20}" + "| worst VAF vel/acc  rho_max lim nom.acc  ok " * len(kinds))
        for name, per in rows.items():
            line = f"{name:<20}"
            for k in kinds:
                if per[k] is None:
                    line += f"| {'(no candidate qualified)':<40}"
                    continue
                K, w, _ = per[k]
                nom = nominal(K)
                rho = w["spectral_radius"]
                ok = min(w["vaf"]) >= GOAL and rho <= 1 + 1e-9 and bool(np.all(nom >= floor[k]))
                line += (f"| {w['vaf'][0]:7.3f}/{w['vaf'][1]:7.3f} {rho:7.4f} {w['points_limited']:3d} {nom[1]:7.3f}"
                         f"  {'yes' if ok else 'no':<3}  ")
            print(line)
        for n in notes:
            print("  " + n)
        print(f"  ({time.perf_counter() - t1:.0f} s)")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
