"""Leaf module: how many cores this process may use now, a parallel map over them for independent work
(the certificates of several laws, the figures of a run), and the one BLAS thread per process that all of it
assumes (:func:`limit_blas_threads`, applied by ``import studio``).

Written on the standard library (``os``, ``/proc/stat``, :mod:`concurrent.futures` with forked processes): the
work items are module-level functions of values this process already holds, so forked workers inherit the
imports and the compiled problems instead of pickling or re-importing them.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor

__all__ = ["BLAS_THREAD_VARIABLES", "available_workers", "can_fork", "limit_blas_threads", "parallel_calls"]


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""The environment variables by which a user chooses the BLAS thread count; any of them set (to anything) is that
user's choice, and :func:`limit_blas_threads` leaves the BLAS as it is."""


def limit_blas_threads() -> int | None:
    """One thread for every BLAS/LAPACK library loaded in this process (NumPy's and SciPy's OpenBLAS), unless one
    of :data:`BLAS_THREAD_VARIABLES` is set; returns the limit applied (None: the user's choice kept).

    The package's matrices are small and dense (12 x 12 loops, cover nodes, ZOH of 10 states), where a threaded
    BLAS only wakes idle threads and competes with the forked workers of :func:`parallel_calls` and with other
    jobs for the cores: ``studio certify problems/quarter_car_paper.toml`` took 22 s with the default thread
    count against 12.8 s with one (issue 18, paired runs). Applied at run time with threadpoolctl, so it holds
    whether or not NumPy was imported before ``studio``; forked workers inherit the limit with the library's
    memory. Set OPENBLAS_NUM_THREADS (or OMP_NUM_THREADS) to choose another count, or call
    ``threadpoolctl.threadpool_limits(n)`` after ``import studio``.
    """
    if any(v in os.environ for v in BLAS_THREAD_VARIABLES):
        return None
    import numpy  # noqa: F401  (loads NumPy's OpenBLAS)
    import scipy.linalg  # noqa: F401  (loads SciPy's own copy)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    return 1


def available_workers() -> int:
    """Cores this process may use that are idle now: the cores of its affinity mask times the idle fraction
    of the machine's CPU time over the last 0.1 s (``/proc/stat``), rounded, at least 1; without
    ``/proc/stat`` the cores less the 1-minute load average.

    Two workers only pay off on idle cores: on the shared 2-core machine at a load average of about 3, two
    worker processes took 10.4 s for the three quarter-car laws against 9.7 s for one (benchmarks/certify.py,
    job ``parallel``): they only compete with each other and with the other jobs. The load average is not
    used first because it lags by a minute: a second ``studio certify`` right after the first would see the
    first one's load and run on one core.
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    idle = _idle_fraction()
    if idle is not None:
        return max(1, min(cores, int(cores * idle + 0.5)))
    try:
        busy = os.getloadavg()[0]
    except (AttributeError, OSError):
        busy = 0.0
    return max(1, min(cores, int(cores - busy + 0.5)))


def _cpu_times() -> tuple[float, float] | None:
    """``(idle, total)`` jiffies of all CPUs from ``/proc/stat`` (idle includes iowait); None elsewhere."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 5:
        return None
    vals = [float(v) for v in fields[1:]]
    return vals[3] + (vals[4] if len(vals) > 4 else 0.0), sum(vals[:8])


def _idle_fraction(interval: float = 0.1) -> float | None:
    """Idle share of the machine's CPU time over ``interval`` seconds (0..1); None without ``/proc/stat``."""
    a = _cpu_times()
    if a is None:
        return None
    time.sleep(interval)
    b = _cpu_times()
    if b is None or b[1] <= a[1]:
        return None
    return min(1.0, max(0.0, (b[0] - a[0]) / (b[1] - a[1])))


def can_fork() -> bool:
    """Whether this process may start forked workers: fork exists here and this is no daemonic worker (a
    Dask or pool worker may not have children)."""
    return "fork" in multiprocessing.get_all_start_methods() and not multiprocessing.current_process().daemon


_JOBS: list = []
"""The jobs of the running :func:`parallel_calls`, set before the workers fork (they inherit them: nothing but the
index and the result is pickled, so the arguments may be any value, e.g. read-only mappings)."""


def _call(i):
    fn, kwargs = _JOBS[i]
    return fn(**kwargs)


def parallel_calls(jobs: Sequence[tuple[Callable, Mapping]], *, workers: int | None = None) -> list:
    """``[fn(**kwargs) for fn, kwargs in jobs]``, in forked processes on the idle cores (``workers``; None:
    :func:`available_workers`) where there are two or more, else here in order. The results must be picklable;
    an exception of a job is raised here."""
    jobs = list(jobs)
    n = min(len(jobs), available_workers() if workers is None else int(workers))
    if n <= 1 or not can_fork() or _JOBS:  # _JOBS set: inside a worker of another call, no nested pools
        return [fn(**kw) for fn, kw in jobs]
    _JOBS[:] = jobs
    try:
        with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork")) as pool:
            futures = [pool.submit(_call, i) for i in range(len(jobs))]
            return [f.result() for f in futures]
    finally:
        _JOBS.clear()
