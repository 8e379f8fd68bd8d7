"""studio: time waveform replication on vibration test rigs.

Design pipeline after Monsees & Scherpen (2001): a CasADi model of rig and specimen, a feed-forward drive
from optimal tracking / stable inversion, and a discrete-time output-based sliding-mode feedback whose
stability over a parameter box is certified and re-checked without a solver.

The public API (``studio.__all__``)::

    problem = studio.load_problem("problems/quarter_car_paper.toml")
    res = studio.run(problem, verify=True, baseline=True)   # Results: design, drive, single runs, metrics
    res.baseline                                     # Baseline: the drive-file iteration on the system
    cert = studio.certify(problem)                   # a Certificate (cert.to_json(path) writes it)
    studio.check("out/quarter_car_paper/certificate.json").valid
    studio.export_laws(problem, "out/export")        # {kind: ControllerExport}: controller.json and C sources
    model, validation = studio.identify_record("problems/quarter_car_record.csv", inputs=["x_0"],
                                               outputs=["body_velocity", "body_acceleration"])
    plant = studio.discretize_plant(res.symbolic, problem.params_system, problem.ts)   # DiscretePlant
    drive = studio.feedforward_drive(res.model, res.target.r)                           # Drive
    sim = studio.simulate_loop(plant, res.design.controllers["smc_de"], drive.u_ff, res.target.r)

Every name of the package is either a submodule or a public name, never both: ``studio.simulate``,
``studio.discretize``, ``studio.feedforward``, ``studio.identify`` and ``studio.export`` are the modules
(``import studio.simulate as s`` gives the module), and their functions are exported under names of their
own, each the very object of its module: ``discretize_plant is studio.discretize.discretize``,
``feedforward_drive is studio.feedforward.feedforward``, ``simulate_loop is studio.simulate.simulate``,
``identify_record is studio.io.identification.identify_record``, ``export_laws is studio.pipeline.export``,
``baseline_of is studio.pipeline.baseline_of``.
"""

__version__ = "0.2.0"


def _is_command() -> bool:
    """Whether this process is the ``studio`` command (the console script or ``python -m studio``)."""
    import os
    import sys

    argv = list(getattr(sys, "orig_argv", ()))
    name = os.path.basename(sys.argv[0]) if sys.argv else ""
    return name in ("studio", "studio.exe") or any(a == "-m" and b == "studio" for a, b in zip(argv, argv[1:]))


def _interrupted_while_starting(signum, frame):  # noqa: ARG001
    import os
    import sys

    print("studio: interrupted while starting; nothing was done", file=sys.stderr, flush=True)
    # at once: a half-imported extension module must not run its exit handlers (nothing was written yet)
    os._exit(130)


# The imports below take a second or two (numpy, scipy, CasADi, cvxpy). Ctrl-C during them ends the
# `studio` command with one line and exit code 130, like Ctrl-C during the work (studio.cli.main); a
# program importing the package gets its KeyboardInterrupt as usual. The command takes the signal itself
# while importing: a KeyboardInterrupt raised inside an extension module's initialisation surfaces as an
# ImportError of another module (numpy: 'PyCapsule_Import could not import module "datetime"'), which no
# except clause can tell from a broken installation.
_command = _is_command()
if _command:
    import signal as _signal

    _signal.signal(_signal.SIGINT, _interrupted_while_starting)
try:
    from .certificate import Certificate, CheckResult  # noqa: E402
    from .cores import limit_blas_threads as _limit_blas_threads  # noqa: E402
    from .discretize import DiscretePlant  # noqa: E402
    from .discretize import discretize as discretize_plant  # noqa: E402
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
    from .export import ControllerExport  # noqa: E402
    from .feedforward import Drive  # noqa: E402
    from .feedforward import feedforward as feedforward_drive  # noqa: E402
    from .identify import IdentifiedModel, Validation  # noqa: E402
    from .io.identification import identify_record  # noqa: E402
    from .pipeline import Baseline, Results, Target, baseline_of, certify, check, run  # noqa: E402
    from .pipeline import export as export_laws  # noqa: E402
    from .plant import SymbolicPlant  # noqa: E402
    from .problem import Problem, load_problem  # noqa: E402
    from .simulate import Simulation  # noqa: E402
    from .simulate import simulate as simulate_loop  # noqa: E402
    from .smc import Controller, Design, Surface  # noqa: E402
finally:
    if _command:  # the work's Ctrl-C is a KeyboardInterrupt again, handled by studio.cli.main
        _signal.signal(_signal.SIGINT, _signal.default_int_handler)

_limit_blas_threads()  # one BLAS thread for every entry point (console script, python -m, import, forked workers)

__all__ = [
    "__version__",
    "load_problem",
    "run",
    "certify",
    "check",
    "export_laws",
    "baseline_of",
    "identify_record",
    "discretize_plant",
    "feedforward_drive",
    "simulate_loop",
    "Problem",
    "Results",
    "Target",
    "Baseline",
    "SymbolicPlant",
    "DiscretePlant",
    "Drive",
    "Design",
    "Surface",
    "Controller",
    "Simulation",
    "ControllerExport",
    "IdentifiedModel",
    "Validation",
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
