"""One error family for the whole package (architecture.md, style rule 2), and the exit codes.

Every error says what was wrong, what was expected, what was found, and how to fix it. Each class
subclasses a builtin so that callers may catch ``ValueError`` etc. The command line prints the message
without a traceback and exits with the code of its class (:func:`exit_code`):

====  =====================================================================================
 0    success
 1    a check that ran and failed (``studio check`` on a certificate that does not hold)
 2    bad input: problem file, target, record, options, certificate file, plant structure
 3    a design that cannot be met (an infeasible LMI, an unreachable surface disk); the message says
      what would make it feasible
====  =====================================================================================

The table's short words are :data:`EXIT_CODES`, the one place the command line's ``--help`` and the README take
them from.
"""

from types import MappingProxyType

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_USER_ERROR = 2
EXIT_INFEASIBLE = 3
EXIT_INTERRUPTED = 130

#: every exit code of the command line in a few words (README "Exit codes of every command", each --help)
EXIT_CODES = MappingProxyType({EXIT_OK: "success", EXIT_CHECK_FAILED: "a check that ran and failed",
                               EXIT_USER_ERROR: "bad input", EXIT_INFEASIBLE: "a design that cannot be met",
                               EXIT_INTERRUPTED: "interrupted"})

__all__ = [
    "EXIT_OK",
    "EXIT_CHECK_FAILED",
    "EXIT_USER_ERROR",
    "EXIT_INFEASIBLE",
    "EXIT_INTERRUPTED",
    "EXIT_CODES",
    "StudioError",
    "ProblemError",
    "OptionError",
    "ExpressionError",
    "DimensionError",
    "StructureError",
    "TargetError",
    "IdentificationError",
    "DesignError",
    "InfeasibleError",
    "CertificateError",
    "IntervalUnsupported",
    "OutputError",
    "check_shape",
    "exit_code",
]


class StudioError(Exception):
    """Base class of every error this package raises on purpose."""

    exit_code = EXIT_USER_ERROR


class ProblemError(StudioError, ValueError):
    """A problem file (TOML) is malformed: unknown key, missing key, wrong type or value."""


class OptionError(StudioError, TypeError):
    """A function was called with a keyword option it does not have, or of the wrong type."""


class ExpressionError(ProblemError):
    """A matrix entry written as an expression cannot be parsed or uses an unknown name."""


class DimensionError(StudioError, ValueError):
    """Arrays with the wrong shape (names the matrix, the expected and the found shape)."""


class StructureError(StudioError, ValueError):
    """The plant violates an assumption of the method (rank(CB) < m, non-minimum phase, ...)."""


class TargetError(StudioError, ValueError):
    """A target signal or record is unusable (NaN, wrong sampling time, missing column, too short)."""


class IdentificationError(StudioError, ValueError):
    """The record cannot give a model with the requested settings (too short, order too high, ...)."""


class DesignError(StudioError, RuntimeError):
    """A design step cannot meet its specification (e.g. the requested sliding disk is unreachable)."""

    exit_code = EXIT_INFEASIBLE


class InfeasibleError(DesignError):
    """An LMI is infeasible or the solver gave no accepted proof (only status 'optimal' is accepted)."""


class CertificateError(StudioError, ValueError):
    """A certificate file is malformed, or does not belong to the problem it names."""


class IntervalUnsupported(StudioError, ValueError):
    """An expression uses an operation that the interval, rational or degree evaluation does not handle."""


class OutputError(StudioError, OSError):
    """The output folder cannot be written (it is a file, read-only, or busy with another run)."""


def exit_code(exc: BaseException) -> int:
    """The documented exit code of an error (module docstring)."""
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    return int(getattr(exc, "exit_code", EXIT_USER_ERROR)) if isinstance(exc, StudioError) else EXIT_USER_ERROR


def check_shape(name: str, array: object, expected: tuple[int | None, ...]) -> None:
    """Raise :class:`DimensionError` unless ``array.shape`` matches ``expected``.

    ``expected`` is a tuple whose entries are ints or ``None`` (any size).
    """
    shape = getattr(array, "shape", None)
    ok = shape is not None and len(shape) == len(expected) and all(
        e is None or e == s for e, s in zip(expected, shape)
    )
    if not ok:
        exp = "(" + ", ".join("any" if e is None else str(e) for e in expected) + ")"
        raise DimensionError(
            f"{name} has shape {shape}, expected {exp}; check the dimensions of {name} "
            f"against the numbers of states, inputs and outputs"
        )
