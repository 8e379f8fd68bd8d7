"""studio.cores: the idle cores (from /proc/stat, not the lagging load average) and the parallel map of
independent work in forked processes, checked against the same calls made in order."""

from __future__ import annotations

import os
from types import MappingProxyType

import numpy as np
import pytest

from studio import cores as lc


def _work(x, scale, table):
    if x < 0:
        raise ValueError(f"negative {x}")
    return float(np.sum(np.arange(x) * scale)) + table["offset"]


def test_available_workers_counts_idle_cores(monkeypatch):
    """The idle share of CPU time decides (not the lagging load average): all idle gives every core, one
    core's worth busy gives one fewer, fully busy gives 1; without /proc/stat the load average is used."""
    cores = len(os.sched_getaffinity(0))
    for idle, want in ((1.0, cores), (1 - 1 / cores, max(1, cores - 1)), (0.0, 1)):
        monkeypatch.setattr(lc, "_idle_fraction", lambda idle=idle: idle)
        assert lc.available_workers() == want
    monkeypatch.setattr(lc, "_idle_fraction", lambda: None)
    monkeypatch.setattr(os, "getloadavg", lambda: (cores + 5.0, 0.0, 0.0))
    assert lc.available_workers() == 1
    monkeypatch.undo()
    frac = lc._idle_fraction(0.05)
    assert frac is None or 0.0 <= frac <= 1.0


def test_parallel_calls_equal_the_calls_in_order():
    """Two forked workers give the results of the serial calls, in the jobs' order; arguments that cannot be
    pickled (a read-only mapping) travel by inheritance; a job's exception is raised in the caller; nothing of
    the call is left behind."""
    table = MappingProxyType({"offset": 0.5})
    jobs = [(_work, dict(x=x, scale=s, table=table)) for x, s in ((10, 1.0), (2000, 0.5), (3, 2.0), (0, 1.0))]
    serial = [fn(**kw) for fn, kw in jobs]
    assert lc.parallel_calls(jobs, workers=2) == serial == lc.parallel_calls(jobs, workers=1)
    with pytest.raises(ValueError, match="negative -1"):
        lc.parallel_calls(jobs + [(_work, dict(x=-1, scale=1.0, table=table))], workers=2)
    assert lc._JOBS == [] and lc.parallel_calls([], workers=2) == []
