"""Studies beyond one machine: a grid of designs x targets x parameter points on Dask.

``studio sweep PROBLEM`` varies the design (sliding-disk radius, reaching-law Φ) and the synthetic
target (ISO 8608 seed, speed, class) of a problem file, and verifies every design on every target at
the points of the parameter box (:func:`studio.verify.verify_over_box`). One task is one
(design, target) pair: it runs the pipeline (design on the model, feed-forward for that target) and
the batched simulation over all points at once, so tasks are seconds long and Dask's per-task overhead
(~3 ms) does not matter.

Execution: ``dask.distributed`` on a local cluster by default (``n_workers`` processes, one thread
each), on an existing scheduler with ``scheduler="tcp://host:8786"``, or serially without Dask
(``scheduler="serial"``). Every path calls the same task function, and the rows are sorted the same
way, so the table does not depend on where it was computed (tests/test_sweep.py checks a two-worker
cluster against the serial path).

Output: one CSV table (one row per design x target x controller x point) and a summary figure
(worst VAF per output over targets and points, per design and controller).
"""

from __future__ import annotations

import csv
import itertools
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import EXIT_OK, OutputError, ProblemError
from .figures import plot_sweep
from .problem import CONTROLLER_KINDS, SurfaceSpec, VerifySpec, load_problem

if TYPE_CHECKING:
    import argparse

    from .problem import Problem

__all__ = ["SweepSpec", "varied_problem", "sweep_tasks", "run_task", "run_sweep", "write_table", "write_parquet",
           "read_table",

           "add_parser"]


@dataclass(frozen=True)
class SweepSpec:
    """The grid of a sweep. Empty tuples mean "the problem file's value".

    radius : sliding-disk radii of the surface design; phi : reaching-law values (same for every input)
    seeds, speeds, road_classes : synthetic ISO 8608 targets; length : target length in s (None: file's)
    points : kinds of box points ('vertices', 'grid', 'random'); samples : random points; grid : values
    per parameter; point_seed : seed of the random points; kinds : controllers (empty: the file's)
    """

    radius: tuple = ()
    phi: tuple = ()
    seeds: tuple = ()
    speeds: tuple = ()
    road_classes: tuple = ()
    length: float | None = None
    points: tuple = ("vertices",)
    samples: int = VerifySpec.samples  # the defaults of the problem file's [verify], defined there only
    grid: int = VerifySpec.grid
    point_seed: int = VerifySpec.seed
    kinds: tuple = ()

    def designs(self, problem: Problem) -> list[dict]:
        surf = problem.controller.surface
        radii = self.radius or ((surf.radius,) if surf is not None and surf.radius is not None else (None,))
        phis = self.phi or ((None,))
        return [{"radius": r, "phi": ph} for r, ph in itertools.product(radii, phis)]

    def targets(self, problem: Problem) -> list[dict]:
        tgt = problem.target
        synthetic = tgt is not None and tgt.kind == "iso8608"
        if not synthetic and (self.seeds or self.speeds or self.road_classes or self.length is not None):
            raise ProblemError("sweeping targets needs a synthetic target ([target] kind = 'iso8608')")
        seeds = self.seeds or ((tgt.seed,) if synthetic else (None,))
        speeds = self.speeds or ((tgt.speed,) if synthetic else (None,))
        classes = self.road_classes or ((tgt.road_class,) if synthetic else (None,))
        return [{"seed": s, "speed": v, "road_class": c} for c, v, s in itertools.product(classes, speeds, seeds)]


def varied_problem(problem: Problem, design: dict, target: dict, spec: SweepSpec) -> Problem:
    """The problem with one design and one target of the sweep (``dataclasses.replace`` on its sections)."""
    ctrl = problem.controller
    if spec.kinds:
        ctrl = replace(ctrl, kinds=tuple(spec.kinds))
    if design["radius"] is not None:
        ctrl = replace(ctrl, surface=SurfaceSpec(radius=float(design["radius"])))
    if design["phi"] is not None:
        m = len(ctrl.Phi) if ctrl.Phi is not None else 1
        ctrl = replace(ctrl, Phi=(float(design["phi"]),) * m)
    tgt = problem.target
    if tgt is not None and tgt.kind == "iso8608":
        changes = {k: target[k] for k in ("seed", "speed", "road_class") if target[k] is not None}
        if spec.length is not None:
            changes["length"] = float(spec.length)
        tgt = replace(tgt, **changes)
    ver = replace(problem.verify, points=tuple(spec.points), samples=int(spec.samples), grid=int(spec.grid),
                  seed=int(spec.point_seed))
    return replace(problem, controller=ctrl, target=tgt, verify=ver)


def sweep_tasks(problem: Problem, spec: SweepSpec) -> list[dict]:
    """The task list: one dict per (design, target) with the varied problem a worker runs."""
    tasks = []
    for (di, design), (ti, target) in itertools.product(enumerate(spec.designs(problem)),
                                                        enumerate(spec.targets(problem))):
        try:  # the varied problem is checked by the schema's own rules (studio.problem, __post_init__)
            varied = varied_problem(problem, design, target, spec)
        except ProblemError as exc:
            given = {k: v for k, v in {**design, **target}.items() if v is not None}
            raise ProblemError(f"the sweep's problem with {given} is refused: {exc}") from None
        tasks.append({"design_id": di, "target_id": ti, "design": design, "target": target, "problem": varied})
    return tasks


def run_task(task: Mapping[str, Any]) -> list[dict]:
    """Design, feed-forward and box verification for one (design, target); returns the table rows."""
    from .pipeline import run, verify_box

    problem = task["problem"]
    res = run(problem)
    ver = verify_box(problem, res, spectra="all")  # the table has the band RMS error of every point
    rows = []
    outs = list(problem.outputs)
    surf = res.design.surface if res.design is not None else None
    for kind, mt in ver.metrics.items():
        for i, (pt, lab) in enumerate(zip(ver.points, ver.labels)):
            row = {
                "design_id": task["design_id"], "radius": task["design"]["radius"], "phi": task["design"]["phi"],
                "movable_sliding_radius": float(np.max(np.abs(surf.movable))) if surf is not None and surf.movable.size
                else None,
                "target_id": task["target_id"], "road_class": task["target"]["road_class"],
                "speed": task["target"]["speed"], "seed": task["target"]["seed"],
                "kind": kind, "point_id": i, "point": lab,
            }
            row.update({f"param_{k}": float(v) for k, v in sorted(pt.items())})
            row["spectral_radius"] = float(ver.spectral_radius[kind][i])
            bad = bool(ver.unstable(kind)[i])
            row["unstable"] = int(bad)  # 1: the loop grows at this point, no VAF (an empty cell in the table)
            for j, o in enumerate(outs):
                row[f"vaf_{o}"] = None if bad else float(mt.vaf[i, j])
                row[f"rms_error_{o}"] = float(mt.rms_error[i, j])
                row[f"relative_rms_error_{o}"] = float(mt.relative_rms_error[i, j])
                row[f"band_rms_error_{o}"] = float(mt.band_rms_error[i, j])
            row["drive_peak"] = float(np.max(mt.drive_peak[i]))
            row["drive_stroke"] = float(np.max(mt.drive_stroke[i]))
            row["drive_velocity_peak"] = float(np.max(mt.drive_velocity_peak[i]))
            rows.append(row)
    return rows


def _sort_key(row):
    return (row["design_id"], row["target_id"], row["kind"], row["point_id"])


#: most worker processes of the local cluster
MAX_WORKERS = 256
#: seconds to wait for an existing dask scheduler to answer
SCHEDULER_TIMEOUT = 10


def run_sweep(problem: Problem, spec: SweepSpec, *, scheduler: str | None = None, n_workers: int = 2,
              progress: bool = True) -> list[dict]:
    """Run every task and gather the rows (sorted by design, target, controller, point).

    ``scheduler``: None -> a new ``LocalCluster(n_workers, threads_per_worker=1)``; ``"serial"`` -> no
    Dask; anything else -> the address of a running ``dask.distributed`` scheduler.
    """
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ProblemError(f"the local cluster needs at least one worker, got {n_workers!r}; use --workers 1 or more "
                           f"(or --scheduler serial)")
    tasks = sweep_tasks(problem, spec)
    if scheduler == "serial":
        rows = []
        for i, t in enumerate(tasks):
            if progress:
                print(f"  ... task {i + 1} of {len(tasks)}", file=sys.stderr, flush=True)
            rows += run_task(t)
        return sorted(rows, key=_sort_key)
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import progress as dask_progress
    except ImportError as exc:  # pragma: no cover - dask is a dependency
        raise ProblemError("studio sweep needs dask[distributed]; install it with "
                           "pip install 'dask[distributed]'") from exc
    cluster = None
    env = {k: os.environ.get(k, "1") for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    env["STUDIO_THREADS"] = os.environ.get("STUDIO_THREADS", "1")
    if scheduler is None:
        cluster = LocalCluster(n_workers=int(n_workers), threads_per_worker=1, processes=True,
                               dashboard_address=None, worker_dashboard_address=None, env=env)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise OutputError(f"the dask scheduler at {scheduler!r} does not answer within {SCHEDULER_TIMEOUT} s "
                              f"({type(exc).__name__}: {str(exc)[:120]}); start it (`dask scheduler`), check the "
                              f"address, or use --scheduler serial") from None
    try:
        futures = client.map(run_task, tasks, pure=False)
        if progress:
            dask_progress(futures)
            print()
        results = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows = [r for rs in results for r in rs]
    return sorted(rows, key=_sort_key)


def write_table(rows: Sequence[dict], path: str | Path) -> Path:
    """CSV with a header; floats written with full precision (``repr``), None as empty."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0]) if rows else []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else (repr(r[k]) if isinstance(r[k], float) else r[k]))
                        for k in keys})
    return path


def write_parquet(rows: Sequence[dict], path: str | Path) -> Path | None:
    """The same table as Parquet (columnar, typed: what pandas/polars/Arrow users load in one call) when
    pyarrow is installed (the ``parquet`` extra); None without it."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    keys = list(rows[0]) if rows else []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    table = pa.table({k: [r.get(k) for r in rows] for k in keys})
    path = Path(path)
    pq.write_table(table, path)
    return path


def read_table(path: str | Path) -> list[dict]:
    """Rows of a table written by :func:`write_table` (numbers parsed back to int/float)."""
    def conv(v):
        if v == "":
            return None
        for typ in (int, float):
            try:
                return typ(v)
            except ValueError:
                pass
        return v

    with Path(path).open(newline="") as fh:
        return [{k: conv(v) for k, v in row.items()} for row in csv.DictReader(fh)]


# -------------------------------------------------------------------------------------------------- CLI
def _cmd_sweep(args) -> int:
    problem = load_problem(args.problem)  # validates the file before any work is sent out
    spec = SweepSpec(radius=tuple(args.radius or ()), phi=tuple(args.phi or ()), seeds=tuple(args.seeds or ()),
                     speeds=tuple(args.speeds or ()), road_classes=tuple(args.road_classes or ()),
                     length=args.length, points=tuple(args.points), samples=args.samples, grid=args.grid,
                     point_seed=args.point_seed, kinds=tuple(args.kinds or ()))
    from .io.outdir import OutputFolder

    if args.workers < 1 and args.scheduler is None:
        raise ProblemError(f"the local cluster needs at least one worker, got --workers {args.workers}; use 1 or more "
                           f"(or --scheduler serial)")
    if args.workers > MAX_WORKERS and args.scheduler is None:
        shown = f"{args.workers:,}" if args.workers < 10**9 else f"of {len(str(args.workers))} digits"
        raise ProblemError(f"--workers {shown} would start as many processes on this machine; at most {MAX_WORKERS} "
                           f"are allowed (a cluster of many machines: --scheduler tcp://host:8786)")
    out = Path(args.out) if args.out else Path("out") / f"{problem.name}_sweep"
    folder = OutputFolder(out, inputs=problem.input_files, force=args.force, command="sweep")
    ntasks = len(sweep_tasks(problem, spec))
    where = "serially" if args.scheduler == "serial" else (
        f"on the scheduler {args.scheduler}" if args.scheduler else f"on a local cluster of {args.workers} workers")
    print(f"sweep of {problem.name}: {ntasks} tasks (designs x targets) {where}")
    with folder as tmp:  # locked from here
        rows = run_sweep(problem, spec, scheduler=args.scheduler, n_workers=args.workers,
                         progress=not (args.no_progress or args.quiet))
        write_table(rows, tmp / "sweep.csv")
        parquet = write_parquet(rows, tmp / "sweep.parquet")
        plot_sweep(rows, tmp / "sweep_summary.png", outputs=list(problem.outputs))
    tables = f"{out / 'sweep.csv'}" + (f" and {out / 'sweep.parquet'}" if parquet is not None else
                                       " (install pyarrow, e.g. pip install 'studio[parquet]', for Parquet too)")
    print(f"{len(rows)} rows -> {tables}; summary figure -> {out / 'sweep_summary.png'}")
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, *, epilog: str | None = None) -> None:
    """Register ``studio sweep`` on an argparse sub-parser collection (used by :mod:`studio.cli`, which gives
    the ``epilog`` with the exit codes)."""
    p = sub.add_parser("sweep", help="grid of designs x targets x box points on Dask; one CSV table + a figure",
                       epilog=epilog)
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--out", help="output folder (default out/<problem name>_sweep)")
    p.add_argument("--scheduler", help="address of a running dask.distributed scheduler (tcp://host:8786), or "
                                       "'serial' for no Dask (default: a new local cluster)")
    p.add_argument("--workers", type=int, default=2, help="workers of the local cluster (default 2)")
    p.add_argument("--radius", type=float, nargs="+", help="sliding-disk radii to design for")
    p.add_argument("--phi", type=float, nargs="+", help="reaching-law values Phi (0 = dead-beat)")
    p.add_argument("--kinds", nargs="+", choices=list(CONTROLLER_KINDS), help="controllers (default: the file's)")
    p.add_argument("--seeds", type=int, nargs="+", help="ISO 8608 road seeds (targets)")
    p.add_argument("--speeds", type=float, nargs="+", help="vehicle speeds in m/s (targets)")
    p.add_argument("--road-classes", nargs="+", help="ISO 8608 road classes A..H (targets)")
    p.add_argument("--length", type=float, help="target length in s (default: the file's)")
    p.add_argument("--points", nargs="+", default=["vertices"], choices=["vertices", "grid", "random"],
                   help="points of the box (default: vertices); model and system points are always included")
    p.add_argument("--samples", type=int, default=SweepSpec.samples,
                   help=f"random points with --points random (default {SweepSpec.samples}, as [verify] samples)")
    p.add_argument("--grid", type=int, default=SweepSpec.grid,
                   help=f"grid values per parameter with --points grid (default {SweepSpec.grid}, as [verify] grid)")
    p.add_argument("--point-seed", type=int, default=SweepSpec.point_seed,
                   help=f"seed of the random points (default {SweepSpec.point_seed}, as [verify] seed)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true",
                   help="replace --out even if it holds files studio did not write (they are deleted with it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no status lines")
    p.set_defaults(func=_cmd_sweep)
