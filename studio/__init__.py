"""studio: time waveform replication on vibration test rigs.

Design pipeline after Monsees & Scherpen (2001): a CasADi model of rig and specimen, a feed-forward drive
from optimal tracking / stable inversion, and a discrete-time output-based sliding-mode feedback whose
stability over a parameter box is certified and re-checked without a solver.

The public API::

    problem = studio.load_problem("problems/quarter_car_paper.toml")
    res = studio.run(problem)                       # Results: design, drive, single runs, metrics
    cert = studio.certify(problem)                  # certificate dict (write it with Certificate(cert).to_json)
    studio.check("out/quarter_car_paper/certificate.json").valid
    drive = studio.feedforward(res.model, res.target.r)

The functions ``feedforward`` and ``identify`` are attributes of the package under the names of the modules
``studio.feedforward`` and ``studio.identify``; those modules are imported by name as usual
(``from studio.feedforward import Drive``, ``importlib.import_module("studio.identify")``).
"""

__version__ = "0.2.0"


def _is_command() -> bool:
    """Whether this process is the ``studio`` command (the console script or ``python -m studio``)."""
    import os
    import sys

    argv = list(getattr(sys, "orig_argv", ()))
    name = os.path.basename(sys.argv[0]) if sys.argv else ""
    return name in ("studio", "studio.exe") or any(a == "-m" and b == "studio" for a, b in zip(argv, argv[1:]))


# The imports below take a second or two (numpy, scipy, CasADi, cvxpy). Ctrl-C during them ends the
# `studio` command with one line and exit code 130, like Ctrl-C during the work (studio.cli.main); a
# program importing the package gets its KeyboardInterrupt as usual.
try:
    from .certificate import Certificate, CheckResult  # noqa: E402
    from .discretize import DiscretePlant, discretize  # noqa: E402
    from .errors import (  # noqa: E402
        CertificateError,
        DesignError,
        DimensionError,
        InfeasibleError,
        ProblemError,
        StructureError,
        StudioError,
        TargetError,
    )
    from .feedforward import Drive, feedforward  # noqa: E402
    from .pipeline import Results, Target, certify, check, identify, run  # noqa: E402
    from .plant import SymbolicPlant  # noqa: E402
    from .problem import Problem, load_problem  # noqa: E402
    from .simulate import Simulation, simulate  # noqa: E402
    from .smc import Controller, Design, Surface  # noqa: E402
except KeyboardInterrupt:
    if not _is_command():
        raise
    import os as _os
    import sys as _sys

    print("studio: interrupted while starting; nothing was done", file=_sys.stderr, flush=True)
    # at once: a half-imported extension module must not run its exit handlers (nothing was written yet)
    _os._exit(130)

__all__ = [
    "__version__",
    "load_problem",
    "run",
    "certify",
    "check",
    "identify",
    "feedforward",
    "simulate",
    "discretize",
    "Problem",
    "Results",
    "Target",
    "SymbolicPlant",
    "DiscretePlant",
    "Drive",
    "Design",
    "Surface",
    "Controller",
    "Simulation",
    "Certificate",
    "CheckResult",
    "StudioError",
    "ProblemError",
    "DimensionError",
    "StructureError",
    "TargetError",
    "DesignError",
    "InfeasibleError",
    "CertificateError",
]
