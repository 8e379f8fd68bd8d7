"""Stage *certify* (solver side): LMI analysis and synthesis over parameter boxes (methods.md §2).

This sub-package is the only user of cvxpy in :mod:`studio` (solver: Clarabel, always passed explicitly;
only the status ``'optimal'`` is accepted and every solution is re-checked in NumPy).

The cvxpy-free parts (:mod:`studio.lmi.cover`, the sound covering of a parameter box by a polytope plus a
remainder bound) can be imported without importing cvxpy: the names below are resolved lazily
(PEP 562), so ``import studio.lmi.cover`` does not pull in the solver. :mod:`studio.certificate` relies
on this to stay solver-free.
"""

from __future__ import annotations

import importlib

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
    # box covering (NumPy + CasADi, no cvxpy)
    "Box": "cover",
    "Cover": "cover",
    "cover_box": "cover",
    "Lift": "cover",
    "affine_lift": "cover",
    "entry_bounds": "cover",
    # closed loops over the box, certification and synthesis (cvxpy)
    "certify_problem": "certify",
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

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        module = importlib.import_module(f"{__name__}.{_EXPORTS[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
