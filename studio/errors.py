"""One error family for the whole package (architecture.md, style rule 2).

Every error says what was wrong, what was expected, what was found, and how to fix it. Each class
subclasses a builtin so that callers may catch ``ValueError`` etc. The CLI prints the message without a
traceback and exits with :data:`EXIT_USER_ERROR`.
"""

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_USER_ERROR = 2


class StudioError(Exception):
    """Base class of every error this package raises on purpose."""


class ProblemError(StudioError, ValueError):
    """A problem file (TOML) is malformed: unknown key, missing key, wrong type or value."""


class ExpressionError(ProblemError):
    """A matrix entry written as an expression cannot be parsed or uses an unknown name."""


class DimensionError(StudioError, ValueError):
    """Arrays with the wrong shape (names the matrix, the expected and the found shape)."""


class StructureError(StudioError, ValueError):
    """The plant violates an assumption of the method (rank(CB) < m, non-minimum phase, ...)."""


class TargetError(StudioError, ValueError):
    """A target signal is unusable (NaN, wrong sampling time, missing column, too short)."""


class DesignError(StudioError, RuntimeError):
    """A design step cannot meet its specification (e.g. the requested sliding disk is unreachable)."""


class InfeasibleError(DesignError):
    """An LMI is infeasible or the solver gave no accepted proof (only status 'optimal' is accepted)."""


class CertificateError(StudioError, ValueError):
    """A certificate file is malformed or does not prove what it claims."""


def check_shape(name, array, expected):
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
