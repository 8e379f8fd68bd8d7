"""Cost of design and certificate against the size of the parameter box and of the plant.

    .venv/bin/python benchmarks/scale.py            # the full table, written to benchmarks/results/scale.json
    .venv/bin/python benchmarks/scale.py --quick    # two small cases (seconds), printed only
    .venv/bin/python benchmarks/scale.py --states 8 --params 5   # one row of the table

Plants: the quarter car (4 states, ``problems/quarter_car_paper.toml``), the half car on a two-post rig (8 states,
``problems/half_car_two_post.toml``) and the full car on a four-poster (14 states,
``problems/full_car_four_poster.toml``), each with the file's own laws. The box: the first k parameters of
:data:`ORDER` (payload first: masses and inertias, then springs and dampers), each +-10 % about its model value,
the others fixed. Per case, in a fresh interpreter under an address-space limit (``--memory``, 8 GB):

* ``design``: the LMI proposals of the estimator-free law ``smc`` (``studio.lmi.synthesis.candidate_designs``:
  the synthesis LMIs on the design vertices, the screening by the node radii);
* ``certify``: ``studio.lmi.certify.certify_controller`` of the file's ``smc`` law (decay rate, no gamma search),
  the certificate then re-checked by the solver-free checker is not part of the timing.

Reported per case: the lift (affine ratios or multi-affine coordinates) and its size, the cover's nodes, the
certified rate (or why none), wall seconds of each phase and the peak resident memory of the process
(``resource.getrusage``, which includes Clarabel's and CasADi's allocations). A box out of reach ends as the
DesignError it raises (exit 3 of ``studio``), recorded as such. The machine's load average is stored with the
results: the seconds depend on it, the memory does not.

``benchmarks/results/scale.json`` holds the rows of this revision (``rows``) and, under ``before``, those of the
revision before the multi-affine cover (``--package`` pointed at a checkout of it, ``--out`` elsewhere, the rows
copied in): the half car with 3 or 5 parameters in the box ran out of 8 GB there (35 and 39 ratios of the lift) and
takes 26 s / 192 MB and 152 s / 308 MB here (8 and 32 nodes), on a machine at load average ~10.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "scale.json"
PLANTS = {
    4: ROOT / "problems" / "quarter_car_paper.toml",
    8: ROOT / "problems" / "half_car_two_post.toml",
    14: ROOT / "problems" / "full_car_four_poster.toml",
}
ORDER = {
    4: ["m_c", "c_c", "d_c", "m_w", "c_w"],
    8: ["m_c", "I_p", "c_cf", "d_cf", "m_wf", "c_cr", "d_cr", "m_wr"],
    14: ["m_c", "I_p", "I_r", "c_cfl", "d_cfl", "m_wfl", "c_crl", "d_crl"],
}
SPREAD = 0.10


def _case(states: int, k: int) -> dict:
    """One case, in this process (called in a child by :func:`run_case`)."""
    import resource

    from studio import pipeline
    from studio.errors import StudioError
    from studio.lmi.certify import certify_controller
    from studio.lmi.synthesis import candidate_designs
    from studio.problem import parse_problem

    path = PLANTS[states]
    data = tomllib.loads(path.read_text())
    model = data["parameters"]["model"]
    names = ORDER[states][:k]
    data["parameters"]["system"] = dict(model)  # the box must contain the system; only the box matters here
    data["parameters"]["box"] = {nm: [model[nm] * (1 - SPREAD), model[nm] * (1 + SPREAD)] for nm in names}
    pr = parse_problem(data, path=path)
    out: dict = {"states": states, "params": k, "box": names}
    t0 = time.perf_counter()
    try:
        sp = pipeline.plant_of(pr)
        nominal = pipeline.plants_of(pr, sp)[0]
        K = pipeline.design_of(pr, nominal).controllers["smc"]
        box = pipeline.box_of(pr, sp)
        from studio.cover import affine_lift

        lift = affine_lift(sp, box, pr.ts)
        out["lift"] = {"kind": "multi-affine" if getattr(lift, "multi_affine", False) else "affine",
                       "coordinates": lift.box.d,
                       "terms": int(lift.Xk.shape[0])}
        t1 = time.perf_counter()
        props = candidate_designs(sp, pr.ts, box, "smc", nominal=nominal)
        out["design"] = {"seconds": time.perf_counter() - t1, "proposals": len(props["candidates"]),
                         "synthesis_lmis": len(props["lmi"])}
        t2 = time.perf_counter()
        e = certify_controller(sp, pr.ts, box, K, find_gamma=False)
        out["certify"] = {"seconds": time.perf_counter() - t2, "nodes": (e.get("nodes") or {}).get("count"),
                          "rate": e.get("rate"), "complement_rate": e.get("complement_rate"),
                          "why_no_rate": e.get("why_no_rate"),
                          "sdp_solves": e.get("timing", {}).get("sdp", {}).get("n_solves")}
        out["outcome"] = "certified" if (e.get("rate") or e.get("complement_rate")) else "not certified"
    except StudioError as exc:
        out["outcome"] = f"{type(exc).__name__}: {exc}"
    except MemoryError:
        out["outcome"] = "MemoryError (address-space limit reached)"
    out["seconds"] = time.perf_counter() - t0
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def run_case(states: int, k: int, *, memory: float, timeout: float, package: Path = ROOT) -> dict:
    """Run :func:`_case` in a fresh interpreter with an address-space limit of ``memory`` bytes, importing studio
    from ``package`` (a checkout: this one, or another revision for a before/after table)."""
    env = dict(os.environ, PYTHONPATH=str(package), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    code = ("import json, resource, sys; "
            f"resource.setrlimit(resource.RLIMIT_AS, ({int(memory)}, {int(memory)})); "
            f"sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); import scale; "
            f"import studio; assert studio.__file__.startswith({str(package)!r}), studio.__file__; "
            f"print(json.dumps(scale._case({states}, {k})))")
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout,
                           cwd=str(package))  # "-c" puts the working folder first on sys.path
    except subprocess.TimeoutExpired:
        return {"states": states, "params": k, "outcome": f"timeout after {timeout:g} s",
                "seconds": time.perf_counter() - t0}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr or "").strip().splitlines()[-1:] or ["no output"]
        return {"states": states, "params": k, "outcome": f"exit {p.returncode}: {tail[0][:300]}",
                "seconds": time.perf_counter() - t0}
    return json.loads(lines[-1])


def _row(r: dict) -> str:
    cert = r.get("certify") or {}
    rate = cert.get("rate") or cert.get("complement_rate")
    lift = r.get("lift") or {}
    return (f"{r['states']:>6} {r['params']:>6}  {lift.get('kind', '-'):>12} {lift.get('coordinates', '-'):>4} "
            f"{cert.get('nodes') or '-':>6}  {(r.get('design') or {}).get('seconds', float('nan')):8.1f} "
            f"{cert.get('seconds', float('nan')):8.1f} {r.get('peak_rss_mb', float('nan')):8.0f}  "
            f"{'-' if rate is None else f'{rate:.6f}':>9}  {r['outcome'][:60]}")


HEADER = (f"{'states':>6} {'params':>6}  {'lift':>12} {'dim':>4} {'nodes':>6}  {'design s':>8} {'cert. s':>8} "
          f"{'peak MB':>8}  {'rate':>9}  outcome")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="two small cases, not written")
    ap.add_argument("--states", type=int, nargs="*", default=None, choices=sorted(PLANTS))
    ap.add_argument("--params", type=int, nargs="*", default=None)
    ap.add_argument("--memory", type=float, default=8e9, help="address-space limit per case (bytes)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per case")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--package", type=Path, default=ROOT,
                    help="checkout whose studio is measured (default this one; another for the 'before' column)")
    args = ap.parse_args(argv)
    if args.quick:
        cases = [(4, 1), (4, 2)]
    else:
        states = args.states or sorted(PLANTS)
        cases = [(s, k) for s in states for k in (args.params or range(1, 9)) if k <= len(ORDER[s])]
    print(HEADER, flush=True)
    rows = []
    for s, k in cases:
        r = run_case(s, k, memory=args.memory, timeout=args.timeout, package=args.package)
        rows.append(r)
        print(_row(r), flush=True)
    if not args.quick:
        doc = {"package": str(args.package), "spread": SPREAD, "memory_limit": args.memory,
               "load_average": os.getloadavg(),
               "cpus": os.cpu_count(), "rows": rows}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if args.out.exists() and (args.states or args.params):
            old = json.loads(args.out.read_text())
            keep = [r for r in old.get("rows", []) if (r["states"], r["params"]) not in set(cases)]
            doc["rows"] = sorted(keep + rows, key=lambda r: (r["states"], r["params"]))
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
