"""studio.cores: the idle cores (from /proc/stat, not the lagging load average), the parallel map of
independent work in forked processes, checked against the same calls made in order, and the one BLAS thread
that ``import studio`` sets (read back with threadpoolctl in fresh interpreters)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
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


ROOT = Path(__file__).resolve().parents[1]

_BLAS_THREADS = """
import json, sys
first = sys.argv[1]
if first == "numpy":
    import numpy, scipy.linalg
import studio
from studio.cores import parallel_calls
from threadpoolctl import threadpool_info

def counts():
    return sorted([d["filepath"].rsplit("/", 1)[-1], d["num_threads"]] for d in threadpool_info()
                  if d["user_api"] == "blas")

print(json.dumps({"main": counts(), "workers": parallel_calls([(counts, {}), (counts, {})], workers=2)}))
"""

_NUMPY_ONLY = """
import json, numpy, scipy.linalg
from threadpoolctl import threadpool_info
print(json.dumps(sorted([d["filepath"].rsplit("/", 1)[-1], d["num_threads"]] for d in threadpool_info()
                        if d["user_api"] == "blas")))
"""


def _fresh(code: str, *args: str, **env: str):
    """Run ``code`` in a new interpreter without any BLAS thread variable (plus ``env``); its JSON line."""
    base = {k: v for k, v in os.environ.items() if k not in lc.BLAS_THREAD_VARIABLES}
    base["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [base.get("PYTHONPATH")])])
    out = subprocess.run([sys.executable, "-c", code, *args], env={**base, **env}, capture_output=True, text=True,
                         timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("first", ["studio", "numpy"])
def test_import_studio_limits_blas_to_one_thread(first):
    """With no BLAS thread variable set, ``import studio`` leaves every loaded BLAS (NumPy's and SciPy's
    OpenBLAS) at one thread, whether or not NumPy was imported first, and the forked workers of
    parallel_calls inherit it (the console script and ``python -m studio`` import the package the same way)."""
    got = _fresh(_BLAS_THREADS, first)
    assert len(got["main"]) >= 1 and all(n == 1 for _, n in got["main"]), got
    assert len(got["workers"]) == 2 and all(w == got["main"] for w in got["workers"]), got


def test_a_users_blas_thread_variable_is_kept():
    """OPENBLAS_NUM_THREADS set by the user: ``import studio`` changes no thread count (the same as NumPy and
    SciPy alone give under the same variable; how many that is depends on the cores, so it is compared, not
    fixed), and limit_blas_threads says it applied nothing."""
    alone = _fresh(_NUMPY_ONLY, OPENBLAS_NUM_THREADS="2")
    got = _fresh(_BLAS_THREADS, "studio", OPENBLAS_NUM_THREADS="2")
    assert got["main"] == alone and all(w == alone for w in got["workers"]), (got, alone)
    assert _fresh("import json, studio.cores as c; print(json.dumps(c.limit_blas_threads()))",
                  OPENBLAS_NUM_THREADS="2") is None
