"""Units of measured signals as lab files write them in column headers (``body_acceleration [m/s^2]``).

One table, :data:`UNIT_FACTORS`: each unit text a file may use, as the SI unit of its kind
(:data:`studio.plant.QUANTITY_UNITS`, and ``s`` for time) and the factor that takes a value in it to that
SI unit. :func:`conversion` gives the factor from a file's unit to the unit a signal is expected in (the
output's or input's unit of the plant), or raises :class:`~studio.errors.TargetError` for units of
another kind or units not in the table. Standard gravity is g = 9.80665 m/s² (ISO 80000-3).
"""

from __future__ import annotations

import math
import re

from ..errors import TargetError

__all__ = ["UNIT_FACTORS", "NO_UNIT", "G_N", "normalize_unit", "conversion", "split_unit"]

#: standard acceleration of gravity, m/s^2 (ISO 80000-3, the value of "g" in an accelerometer's unit)
G_N = 9.80665

_KINDS = {"s": "a time", "m": "a displacement", "m/s": "a velocity", "m/s^2": "an acceleration", "rad": "an angle",
          "rad/s": "an angular velocity", "rad/s^2": "an angular acceleration", "N": "a force"}
_DEG = math.pi / 180

#: unit text (normalised: :func:`normalize_unit`) -> (SI unit of its kind, factor to that SI unit)
UNIT_FACTORS = {
    "s": ("s", 1.0), "ms": ("s", 1e-3), "us": ("s", 1e-6),
    "m": ("m", 1.0), "mm": ("m", 1e-3), "cm": ("m", 1e-2), "um": ("m", 1e-6), "in": ("m", 0.0254),
    "m/s": ("m/s", 1.0), "mm/s": ("m/s", 1e-3), "cm/s": ("m/s", 1e-2), "in/s": ("m/s", 0.0254),
    "m/s^2": ("m/s^2", 1.0), "mm/s^2": ("m/s^2", 1e-3), "cm/s^2": ("m/s^2", 1e-2), "g": ("m/s^2", G_N),
    "mg": ("m/s^2", 1e-3 * G_N),
    "rad": ("rad", 1.0), "mrad": ("rad", 1e-3), "deg": ("rad", _DEG),
    "rad/s": ("rad/s", 1.0), "mrad/s": ("rad/s", 1e-3), "deg/s": ("rad/s", _DEG),
    "rad/s^2": ("rad/s^2", 1.0), "deg/s^2": ("rad/s^2", _DEG),
    "N": ("N", 1.0), "kN": ("N", 1e3), "mN": ("N", 1e-3),
}

#: unit texts that say no unit (taken as the unit the signal is expected in)
NO_UNIT = ("", "-", "--", "none", "n/a", "na")

_UNIT = re.compile(r"^(?P<name>.*?)\s*(?:\[(?P<b>[^\[\]]*)\]|\((?P<p>[^()]*)\))$")


def normalize_unit(unit: str) -> str:
    """The table's spelling of a unit: no blanks, ``²``/``**2``/``s2`` as ``^2``, ``µ`` as ``u``, ``°`` as deg."""
    u = "".join(str(unit).split())
    u = u.replace("²", "^2").replace("**", "^").replace("µ", "u").replace("μ", "u")
    u = re.sub(r"^°", "deg", u)
    u = re.sub(r"s2$", "s^2", u)
    if u in ("G", "gn", "g0"):
        return "g"
    return u


def split_unit(field: str) -> tuple[str, str | None]:
    """``("name", "unit")`` of a header field ``name [unit]`` or ``name (unit)``; ``(field, None)`` without."""
    m = _UNIT.match(field.strip())
    if m is None or not m.group("name"):
        return field.strip(), None
    unit = m.group("b") if m.group("b") is not None else m.group("p")
    return m.group("name"), unit.strip() or None


def _known(kind: str, but: str = "") -> str:
    return ", ".join(u for u, (k, _) in UNIT_FACTORS.items() if k == kind and u != but)


def conversion(unit: str, expected: str | None, *, where: str) -> tuple[float, str]:
    """``(factor, unit)``: the factor taking values in ``unit`` to ``expected`` and the unit they are in then.

    ``expected`` None or empty: to the SI unit of ``unit``'s kind (a unit not in the table is taken as it
    is, factor 1). Raises :class:`~studio.errors.TargetError` (naming ``where``) for a unit not in the
    table while ``expected`` is, or for units of different kinds.
    """
    u = normalize_unit(unit)
    e = normalize_unit(expected) if expected else ""
    if u.lower() in NO_UNIT:
        return 1.0, str(expected or "")
    if u == e:
        return 1.0, str(expected)
    if u not in UNIT_FACTORS:
        if not e:
            return 1.0, str(unit)
        if e in UNIT_FACTORS:
            kind = UNIT_FACTORS[e][0]
            raise TargetError(f"{where}: unit {unit!r} is not known; it should be {expected} ({_KINDS[kind]}) "
                              f"or one of {_known(kind, e)}; write the unit in the header as one of those")
        raise TargetError(f"{where}: unit {unit!r} differs from the signal's unit {expected!r}; export the column "
                          f"in {expected}")
    kind, f = UNIT_FACTORS[u]
    if not e:
        return f, kind
    if e not in UNIT_FACTORS or UNIT_FACTORS[e][0] != kind:
        exp_kind = f" ({_KINDS[UNIT_FACTORS[e][0]]})" if e in UNIT_FACTORS else ""
        raise TargetError(f"{where}: it is in {unit} ({_KINDS[kind]}), the signal is in {expected}{exp_kind}; "
                          f"export it in {expected}" + (f" or one of {_known(UNIT_FACTORS[e][0], e)}"
                                                                 if exp_kind else "") + ", or name the right column")
    return f / UNIT_FACTORS[e][1], str(expected)
