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

from .certificate import Certificate, CheckResult  # noqa: E402
from .cores import limit_blas_threads as _limit_blas_threads  # noqa: E402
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

_limit_blas_threads()  # one BLAS thread for every entry point (console script, python -m, import, forked workers)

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
