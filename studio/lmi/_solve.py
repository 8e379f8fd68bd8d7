"""Solving an SDP with cvxpy + Clarabel and keeping the evidence (architecture.md rule 5).

Only the status ``'optimal'`` counts as a solution (``'optimal_inaccurate'`` is recorded and rejected,
ecosystem.md); a ``SolverError`` near the feasibility boundary is recorded as ``'solver_error'`` and
treated as "no proof" (methods.md §2.8). The caller re-checks every accepted solution in NumPy.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import cvxpy as cp

__all__ = ["SolveRecord", "solve", "solver_versions", "ACCEPTED_STATUS"]

ACCEPTED_STATUS = "optimal"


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
        Seconds: cvxpy canonicalisation, Clarabel's own solve time, wall time of the call.
    message : str
        Solver error text if any.
    """

    status: str
    accepted: bool
    compile_time: float
    solve_time: float
    total_time: float
    message: str = ""

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "accepted": self.accepted,
            "compile_time": self.compile_time,
            "solve_time": self.solve_time,
            "total_time": self.total_time,
            "message": self.message,
        }


def solve(problem: cp.Problem) -> SolveRecord:
    """Solve ``problem`` with Clarabel; never raise on solver failure (record it instead)."""
    t0 = time.perf_counter()
    message = ""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            problem.solve(solver=cp.CLARABEL)
        status = str(problem.status)
        message = "; ".join(str(w.message)[:120] for w in caught)
    except cp.error.SolverError as exc:  # near the feasibility boundary (methods.md §2.8)
        status, message = "solver_error", str(exc)[:200]
    total = time.perf_counter() - t0
    compile_time = float(getattr(problem, "compilation_time", None) or 0.0)
    stats = getattr(problem, "_solver_stats", None)
    solve_time = float(getattr(stats, "solve_time", None) or 0.0) if stats is not None else 0.0
    return SolveRecord(
        status=status,
        accepted=(status == ACCEPTED_STATUS),
        compile_time=compile_time,
        solve_time=solve_time,
        total_time=total,
        message=message,
    )


def solver_versions() -> dict:
    """Versions of the solver stack, for the provenance of certificates."""
    import clarabel
    import numpy

    return {"cvxpy": cp.__version__, "clarabel": getattr(clarabel, "__version__", "unknown"), "numpy": numpy.__version__}
