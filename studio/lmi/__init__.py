"""Stage *certify* (solver side): LMI analysis and synthesis over parameter boxes (docs/methods.md §2).

This sub-package is the only user of cvxpy in :mod:`studio` (solver: Clarabel, always passed explicitly;
only the status ``'optimal'`` is accepted and every solution is re-checked in NumPy).

What needs no solver lives outside this package: the sound cover of the box (:mod:`studio.cover`), the
box itself (:mod:`studio.box`) and the certificate checker (:mod:`studio.certificate`), which never
imports cvxpy. The names below are still resolved lazily (PEP 562), so ``import studio.lmi`` alone
does not pull in the solver.
"""

from __future__ import annotations

import importlib

DEFAULT_MAX_NODES = 64
"""Node budget of the adaptive refinement in the default certificate (each node adds one LMI block); here, not in
:mod:`studio.lmi.certify`, so that the command line can state it without importing cvxpy."""

_EXPORTS = {
    # analysis (cvxpy)
    "MatrixSet": "analysis",
    "LMIResult": "analysis",
    "RateResult": "analysis",
    "MarginResult": "analysis",
    "lyapunov_lmi": "analysis",
    "best_rate": "analysis",
    "parameter_margin": "analysis",
    "lmi_blocks": "analysis",
    # solver bookkeeping (cvxpy)
    "SolveRecord": "_solve",
    "solver_versions": "_solve",
    # closed loops over the box, certification and synthesis (cvxpy)
    "certify_controller": "certify",
    "certify_controllers": "certify",
    "best_certified_rate": "certify",
    "refine_counts": "certify",
    # synthesis (cvxpy)
    "sof_structured_slack": "synthesis",
    "robust_observer_gain": "synthesis",
    "candidate_designs": "synthesis",
    "synthesize_design": "synthesis",
    "compare_designs": "synthesis",
    "add_designs": "synthesis",
}

__all__ = sorted([*_EXPORTS, "DEFAULT_MAX_NODES"])


def __getattr__(name):
    if name in _EXPORTS:
        module = importlib.import_module(f"{__name__}.{_EXPORTS[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
