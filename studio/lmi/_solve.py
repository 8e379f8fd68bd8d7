"""Solving an SDP with cvxpy + Clarabel and keeping the evidence (architecture.md rule 5).

Only the status ``'optimal'`` counts as a solution (``'optimal_inaccurate'`` is recorded and rejected,
ecosystem.md); a ``SolverError`` near the feasibility boundary is recorded as ``'solver_error'`` and
treated as "no proof" (docs/methods.md §2.8). The caller re-checks every accepted solution in NumPy.

Every problem of :mod:`studio.lmi` is built once per shape with cvxpy Parameters (DPP), so a re-solve with
new data only substitutes the parameters into the cached conic form; :class:`SolveRecord` separates that
cvxpy time (``compile_time``, with ``fresh_compile`` telling a first canonicalisation from a parameter
substitution) from Clarabel's own ``solve_time`` and its iteration count, which is what
``benchmarks/certify.py`` reports per SDP.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from types import MappingProxyType

import cvxpy as cp

__all__ = ["SolveRecord", "solve", "summarize", "solver_versions", "ACCEPTED_STATUS", "CLARABEL_SETTINGS"]

ACCEPTED_STATUS = "optimal"
CLARABEL_SETTINGS = MappingProxyType({})
"""Clarabel options passed on every solve: none, i.e. its defaults (gap and feasibility tolerances 1e-8).
Looser gap tolerances (1e-7, 1e-6) were measured to save 8-40 % of the iterations on the quarter-car
certificate LMIs but to return a maximised margin ``t`` up to 25 % smaller, and the solver-free rate
descent (:func:`studio.lmi.certify.best_certified_rate`) goes only as far as that margin allows; a looser
feasibility tolerance returned ``t`` orders of magnitude too small. So the defaults stay."""


@dataclass(frozen=True)
class SolveRecord:
    """What happened in one solve.

    Attributes
    ----------
    status : str
        cvxpy status, or ``'solver_error'``.
    accepted : bool
        ``status == 'optimal'``.
    compile_time, solve_time, total_time : float
        Seconds: cvxpy canonicalisation (or parameter substitution of a cached DPP problem), Clarabel's own
        solve time, wall time of the call.
    message : str
        Solver error text if any.
    iterations : int or None
        Clarabel's interior-point iterations.
    fresh_compile : bool
        The problem was canonicalised in this call (not a cached DPP re-solve).
    """

    status: str
    accepted: bool
    compile_time: float
    solve_time: float
    total_time: float
    message: str = ""
    iterations: int | None = None
    fresh_compile: bool = False

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "accepted": self.accepted,
            "compile_time": self.compile_time,
            "solve_time": self.solve_time,
            "total_time": self.total_time,
            "message": self.message,
            "iterations": self.iterations,
            "fresh_compile": self.fresh_compile,
        }


def solve(problem: cp.Problem, *, canon_backend: str | None = None) -> SolveRecord:
    """Solve ``problem`` with Clarabel; never raise on solver failure (record it instead).

    ``canon_backend``: cvxpy's canonicalisation backend (default: cvxpy's choice, which switches to its COO
    backend at 1000 parameter entries; cvxpy 1.9.4's COO backend fails with "The truth value of an array ...
    is ambiguous" on the 128-vertex structured-slack LMI of a quarter car with a servo actuator, so that LMI
    asks for the C++ one, :func:`studio.lmi.synthesis.sof_structured_slack`)."""
    cache = getattr(problem, "_cache", None)
    fresh = getattr(cache, "param_prog", None) is None
    t0 = time.perf_counter()
    message = ""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            extra = {"canon_backend": canon_backend} if canon_backend is not None else {}
            problem.solve(solver=cp.CLARABEL, **extra, **CLARABEL_SETTINGS)
        status = str(problem.status)
        message = "; ".join(str(w.message)[:120] for w in caught)
    except cp.error.SolverError as exc:  # near the feasibility boundary (docs/methods.md §2.8)
        status, message = "solver_error", str(exc)[:200]
    total = time.perf_counter() - t0
    compile_time = float(getattr(problem, "compilation_time", None) or 0.0)
    stats = getattr(problem, "_solver_stats", None)
    solve_time = float(getattr(stats, "solve_time", None) or 0.0) if stats is not None else 0.0
    iters = getattr(stats, "num_iters", None) if stats is not None else None
    return SolveRecord(
        status=status,
        accepted=(status == ACCEPTED_STATUS),
        compile_time=compile_time,
        solve_time=solve_time,
        total_time=total,
        message=message,
        iterations=None if iters is None else int(iters),
        fresh_compile=bool(fresh),
    )


def summarize(records: Sequence[SolveRecord]) -> dict:
    """Totals of a list of :class:`SolveRecord` (for the searches' bookkeeping and the benchmark)."""
    records = list(records)
    return {
        "n_solves": len(records),
        "n_compiles": sum(1 for r in records if r.fresh_compile),
        "statuses": sorted({r.status for r in records}),
        "compile_time": float(sum(r.compile_time for r in records)),
        "solve_time": float(sum(r.solve_time for r in records)),
        "total_time": float(sum(r.total_time for r in records)),
        "iterations": int(sum(r.iterations or 0 for r in records)),
    }


def solver_versions() -> dict:
    """Versions of the solver stack, for the provenance of certificates."""
    import clarabel
    import numpy

    return {"cvxpy": cp.__version__, "clarabel": getattr(clarabel, "__version__", "unknown"),
            "numpy": numpy.__version__}
