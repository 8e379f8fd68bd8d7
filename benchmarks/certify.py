"""Benchmark of the certificate stage: wall time, cvxpy compile vs Clarabel solve time per SDP, old vs new.

    .venv/bin/python benchmarks/certify.py               # 3 runs of every job, old and new side by side
    .venv/bin/python benchmarks/certify.py --runs 1      # quicker
    .venv/bin/python benchmarks/certify.py --baseline REV   # compare with another revision (default below)
    .venv/bin/python benchmarks/certify.py --quick       # smoke test: the ``quick`` job once, new code only, no file

Jobs (quarter car, ``problems/quarter_car_paper.toml``):

* ``certify``: ``studio certify`` of the three laws (rate and gamma of each), as ``certify_problem`` does it;
* ``synthesize``: ``studio certify --synthesize`` (plus the hand-picked and the LMI-synthesised designs);
* ``one controller``: ``certify_controller`` of one design (the synthesised estimator law) on a cover of
  32 and of 48 nodes;
* ``law_<kind>``: the synthesis of one law as ``studio run`` would use it (``synthesize_design``: LMI
  proposals, screening, the best two certified; old: the same steps in a row);
* ``parallel``: the three laws in 1 and in 2 worker processes, and two independent SDPs in two threads
  against the same two in a row (does Clarabel release the GIL?).

Each job runs in a fresh interpreter (so compile caches start empty, as in the CLI), alternating old and new
to share the machine's load. "Old" is the package at ``--baseline`` (exported with ``git archive`` into a
temporary folder), "new" the working tree. Every SDP is recorded by wrapping ``studio.lmi._solve.solve``:
cvxpy's compile time (first canonicalisation or parameter substitution) and Clarabel's own solve time.
Reported: median wall time and the spread (min-max) over the runs, solves, fresh compiles, compile and
solve seconds, and the certified figures of both (which may only improve). Written to
``benchmarks/results/certify.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "certify.json"
BASELINE = "a4a601e"
"""The revision before the speed-up of the certificate searches (parent of the change)."""
PROBLEM = ROOT / "problems" / "quarter_car_paper.toml"
SYN_S = [[1.2344362207653194, 0.05691803999532307]]  # the synthesised estimator design (smc_de, Phi = 0.85)


# ----------------------------------------------------------------------------------------------- worker


def _record_solves(path: Path):
    """Wrap the ``solve`` of studio.lmi so that each SDP is appended to ``path`` as a JSON line (also from
    forked worker processes, which inherit the wrapper)."""
    import studio.lmi._solve as S
    import studio.lmi.analysis as A
    import studio.lmi.synthesis as Y

    real = S.solve

    def solve(problem):
        cache = getattr(problem, "_cache", None)
        fresh = getattr(cache, "param_prog", None) is None
        rec = real(problem)
        stats = getattr(problem, "_solver_stats", None)
        line = {"compile": rec.compile_time, "solve": rec.solve_time, "total": rec.total_time,
                "fresh": bool(fresh), "iters": getattr(stats, "num_iters", None), "status": rec.status,
                "pid": os.getpid()}
        with open(path, "a") as fh:
            fh.write(json.dumps(line) + "\n")
        return rec

    A.solve = Y.solve = S.solve = solve
    real_pre = getattr(A, "precompile", None)
    if real_pre is not None:  # new code: shapes compiled ahead of the workers count as SDP compiles too
        import studio.lmi.certify as C

        def precompile(mset, **kw):
            t0 = time.perf_counter()
            done = real_pre(mset, **kw)
            if done:
                dt = time.perf_counter() - t0
                with open(path, "a") as fh:
                    fh.write(json.dumps({"compile": dt, "solve": 0.0, "total": dt, "fresh": True, "iters": None,
                                         "status": "precompile", "pid": os.getpid()}) + "\n")
            return done

        A.precompile = C.precompile = precompile


def _read_log(path: Path) -> list:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.exists() else []


def _entry_figures(e):
    return {"strict": e.get("strict"), "rate": e.get("rate"), "complement_rate": e.get("complement_rate"),
            "gamma": e.get("gamma")}


def _figures(cert):
    out = {}
    for kind, e in cert["controllers"].items():
        out[kind] = _entry_figures(e)
        for name, d in (e.get("designs") or {}).items():
            if isinstance(d, dict) and "controller" in d:
                out[f"{kind}/{name}"] = _entry_figures(d)
    return out


def _sdp_summary(log):
    pre = [r for r in log if r["status"] == "precompile"]
    log = [r for r in log if r["status"] != "precompile"]
    n = len(log)
    return {
        "n_solves": n,
        "n_fresh_compiles": sum(1 for r in log if r["fresh"]) + len(pre),
        "compile_s": sum(r["compile"] for r in log) + sum(r["compile"] for r in pre),
        "fresh_compile_s": sum(r["compile"] for r in log if r["fresh"]) + sum(r["compile"] for r in pre),
        "solve_s": sum(r["solve"] for r in log),
        "sdp_wall_s": sum(r["total"] for r in log),
        "n_small": sum(1 for r in log if (r["iters"] or 0) and r["solve"] < 0.05),
        "mean_solve_s": (sum(r["solve"] for r in log) / n) if n else 0.0,
        "mean_iterations": (sum(r["iters"] or 0 for r in log) / n) if n else 0.0,
    }


def worker(job: str) -> dict:
    """Run one job in this interpreter and return its measurements (works on the old and the new code)."""
    t_import = time.perf_counter()
    import numpy as np

    import studio.lmi.certify as C
    import studio.lmi.synthesis as Y
    from studio import pipeline as P
    from studio.problem import load_problem

    if hasattr(P, "plant_of"):  # the orchestration layer reads the problem (this code)
        plant_of, plants_of, design_of, box_of = P.plant_of, P.plants_of, P.design_of, P.box_of

        def certify_problem(pr, **kw):
            cert = P.certify(pr, **kw)  # a Certificate record (a dict on older revisions)
            return cert.document() if hasattr(cert, "document") else cert
    else:  # the baseline revision
        plant_of, plants_of, design_of, box_of = P.symbolic_plant, P.model_plants, P.make_design, C.box_of_problem
        certify_problem = C.certify_problem

    log_path = Path(tempfile.mkdtemp(prefix="studio-sdp-")) / "sdp.jsonl"
    _record_solves(log_path)
    t0 = time.perf_counter()
    out = {"import_s": t0 - t_import}
    new = hasattr(Y, "add_designs")
    pr = load_problem(PROBLEM)
    if job == "certify":
        cert = certify_problem(pr)
        out["figures"] = _figures(cert)
    elif job == "synthesize":
        cert = certify_problem(pr, synthesize=True)
        out["figures"] = _figures(cert)
    elif job.startswith("one"):
        from studio.smc import build_controller, surface_from_S

        sp = plant_of(pr)
        model, _ = plants_of(pr, sp)
        des = design_of(pr, model)
        box = box_of(pr, sp)
        surf = surface_from_S(des.canonical, SYN_S, model.C, model.B)
        K = build_controller("smc_de", des.canonical, surf, np.diag([0.85]), Ts=pr.ts)
        counts = [2, 2, 2, 2, 2] if job == "one32" else [2, 2, 2, 3, 2]
        nodes = int(np.prod(counts))
        t0 = time.perf_counter()
        e = C.certify_controller(sp, pr.ts, box, K, counts=counts, max_nodes=nodes)  # no refinement beyond
        out["figures"] = {f"smc_de synthesised, {nodes} nodes": _entry_figures(e)}
    elif job == "quick":
        # smoke test: the direct law of the file's design on the 32-node cover, rate to 1e-2, no gamma
        sp = plant_of(pr)
        model, _ = plants_of(pr, sp)
        counts = [2] * len(box_of(pr, sp).names)
        t0 = time.perf_counter()
        e = C.certify_controller(sp, pr.ts, box_of(pr, sp), design_of(pr, model).controllers["smc"], counts=counts,
                                 max_nodes=int(np.prod(counts)), rate_tol=1e-2, find_gamma=False)
        out["figures"] = {"smc": _entry_figures(e)}
    elif job.startswith("law_"):
        # one law designed by synthesis: proposals, screening, the best two certified (old: in a row)
        from studio.discretize import discretize

        kind = job[len("law_"):]
        sp = plant_of(pr)
        box = box_of(pr, sp)
        nominal = discretize(sp, dict(pr.params_model), pr.ts)
        t0 = time.perf_counter()
        if new:
            e = Y.synthesize_design(sp, pr.ts, box, kind, nominal=nominal)["entry"]
        else:
            cand = Y.candidate_designs(sp, pr.ts, box, kind, nominal=nominal)
            es = [C.certify_controller(sp, pr.ts, box, c["controller"]) for c in cand["candidates"][:2]]
            e = max(es, key=Y._margin_key)
        out["figures"] = {f"{kind} synthesised": _entry_figures(e)}
    elif job.startswith("workers"):
        cert = certify_problem(pr, workers=int(job[len("workers"):]))
        out["figures"] = _figures(cert)
    elif job == "threads":
        out.update(_gil_probe(pr, plant_of, plants_of, design_of, box_of))
    else:
        raise SystemExit(f"unknown job {job!r}")
    out["wall_s"] = time.perf_counter() - t0
    log = _read_log(log_path)
    out["sdp"] = _sdp_summary(log)
    out["sdp"]["processes"] = len({r["pid"] for r in log})
    out["sdps"] = log
    return out


def _gil_probe(pr, plant_of, plants_of, design_of, box_of) -> dict:
    """Two independent compiled SDPs (the 32-node estimator cover at gamma = 0.6), in a row and in two threads."""
    import threading

    from studio.cover import cover_box
    from studio.lmi import analysis
    from studio.loop import closed_loop_matrix

    sp = plant_of(pr)
    model, _ = plants_of(pr, sp)
    des = design_of(pr, model)
    box = box_of(pr, sp)
    ms = cover_box(sp, pr.ts, box.scaled(0.6), des.controllers["smc_de"], closed_loop=closed_loop_matrix).matrix_set()
    probs = [analysis._CompiledStructured("pdlf", ms.size, ms.n, ms.U.shape[1], ms.V.shape[0]) for _ in range(2)]
    for p in probs:
        p.run(ms, 1.0)  # compile
    t0 = time.perf_counter()
    for p in probs:
        p.run(ms, 1.0)
    serial = time.perf_counter() - t0
    threads = [threading.Thread(target=p.run, args=(ms, 1.0)) for p in probs]
    t0 = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return {"two_solves_in_a_row_s": serial, "two_solves_in_two_threads_s": time.perf_counter() - t0}


# ----------------------------------------------------------------------------------------------- driver


def _export(rev: str) -> Path | None:
    """The package at ``rev`` in a temporary folder (None if git cannot provide it)."""
    tmp = Path(tempfile.mkdtemp(prefix="studio-baseline-"))
    try:
        data = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "studio"], check=True,
                              capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    archive = tmp / "src.tar"
    archive.write_bytes(data)
    with tarfile.open(archive) as tf:
        tf.extractall(tmp, filter="data")
    return tmp


def _run(job: str, src: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", job], cwd=str(ROOT), env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"job {job} failed ({src}):\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process_s"] = time.perf_counter() - t0
    return out


def _stats(runs, key):
    vals = [r[key] for r in runs]
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals), "runs": vals}


def _row(label, runs):
    if not runs:
        return f"  {label:5s} (not run)"
    w = _stats(runs, "wall_s")
    p = _stats(runs, "process_s")
    s = runs[-1]["sdp"]
    return (f"  {label:5s} wall {w['median']:6.2f} s [{w['min']:.2f}-{w['max']:.2f}]  process {p['median']:6.2f} s  "
            f"SDPs {s['n_solves']:3d} (fresh compiles {s['n_fresh_compiles']}, compile {s['compile_s']:5.2f} s, "
            f"Clarabel {s['solve_s']:6.2f} s = {s['mean_solve_s']:.3f} s/SDP, {s['mean_iterations']:.0f} it/SDP)")


def _fig(v):
    if v is None:
        return "-"
    return f"{v:.6f}" if isinstance(v, float) else str(v)


def _compare(old, new):
    """Per law: rate (smaller is better), complement rate, gamma (larger is better); 'better/equal/WORSE'."""
    lines = []
    if not old or not new:
        return lines
    fo, fn = old[-1].get("figures", {}), new[-1].get("figures", {})
    for law in fn:
        o, n = fo.get(law, {}), fn[law]
        verdict = []
        for key, sign in (("rate", -1), ("complement_rate", -1), ("gamma", 1)):
            a, b = o.get(key), n.get(key)
            if a is None and b is None:
                continue
            if a is None:
                verdict.append(f"{key}: new proof")
            elif b is None:
                verdict.append(f"{key}: WORSE (lost)")
            else:
                d = (b - a) * sign
                verdict.append(f"{key}: {'better' if d > 1e-12 else 'equal' if d > -1e-12 else 'WORSE'}")
        lines.append(f"    {law:28s} rate {_fig(o.get('rate')):>9s} -> {_fig(n.get('rate')):>9s}  "
                     f"compl. {_fig(o.get('complement_rate')):>9s} -> {_fig(n.get('complement_rate')):>9s}  "
                     f"gamma {_fig(o.get('gamma')):>9s} -> {_fig(n.get('gamma')):>9s}  ({', '.join(verdict)})")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--jobs", nargs="+", default=["certify", "synthesize", "one32", "one48", "law_smc", "law_smc_de",
                                                  "law_smc_seo", "parallel"])
    ap.add_argument("--new-only", action="store_true", help="skip the baseline (quick checks)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: the quick job (the direct law on 32 nodes, rate to 1e-2, no gamma) once on "
                         "the working tree; writes no file")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.jobs, args.new_only = 1, ["quick"], True
    if args.worker:
        print(json.dumps(worker(args.worker)))
        return
    old_src = None if args.new_only else _export(args.baseline)
    new_src = ROOT
    report = {"baseline": args.baseline, "runs": args.runs, "machine": {"cpus": os.cpu_count()}, "jobs": {}}
    titles = {"certify": "studio certify (three laws)", "synthesize": "studio certify --synthesize",
              "one32": "one controller, 32 nodes", "one48": "one controller, 48 nodes",
              **{f"law_{k}": f"synthesis of one law ({k}): proposals, screening, best of two certified"
                 for k in ("smc", "smc_de", "smc_seo")}}
    for job in args.jobs:
        if job == "parallel":
            continue
        runs = {"old": [], "new": []}
        for _ in range(args.runs):
            for label, src in (("old", old_src), ("new", new_src)):
                if src is not None:
                    runs[label].append(_run(job, src))
        o, n = runs["old"], runs["new"]
        print(f"\n{titles.get(job, job)}")
        print(_row("old", o))
        print(_row("new", n))
        if o and n:
            print(f"  speed-up (median wall) {_stats(o, 'wall_s')['median'] / _stats(n, 'wall_s')['median']:.2f}x")
        for line in _compare(o, n):
            print(line)
        if n and not o:
            for law, f in n[-1].get("figures", {}).items():
                print(f"    {law:28s} rate {_fig(f.get('rate')):>9s}  compl. {_fig(f.get('complement_rate')):>9s}  "
                      f"gamma {_fig(f.get('gamma')):>9s}")
        report["jobs"][job] = {
            "title": titles.get(job, job),
            **{label: {"wall_s": _stats(r, "wall_s"), "process_s": _stats(r, "process_s"), "sdp": r[-1]["sdp"],
                       "figures": r[-1].get("figures"), "sdps": r[-1]["sdps"]} for label, r in runs.items() if r},
        }
    if "parallel" in args.jobs:
        runs = {"workers1": [], "workers2": [], "threads": []}
        for _ in range(args.runs):
            for job in runs:
                runs[job].append(_run(job, new_src))
        w1, w2 = _stats(runs["workers1"], "wall_s"), _stats(runs["workers2"], "wall_s")
        ser = _stats(runs["threads"], "two_solves_in_a_row_s")
        thr = _stats(runs["threads"], "two_solves_in_two_threads_s")
        print("\nparallel (new): three laws in worker processes; two SDPs in threads")
        print(f"  1 process   {w1['median']:6.2f} s [{w1['min']:.2f}-{w1['max']:.2f}]")
        print(f"  2 processes {w2['median']:6.2f} s [{w2['min']:.2f}-{w2['max']:.2f}]  "
              f"speed-up {w1['median'] / w2['median']:.2f}x")
        print(f"  two SDPs in a row {ser['median']:.3f} s, in two threads {thr['median']:.3f} s "
              f"(ratio {ser['median'] / thr['median']:.2f}x)")
        report["jobs"]["parallel"] = {"workers1_wall_s": w1, "workers2_wall_s": w2, "sdps_in_a_row_s": ser,
                                      "sdps_in_threads_s": thr}
    if args.quick:
        return
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=1))
    print(f"\nwrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
