"""The constants of Monsees & Scherpen (2001), in one place (docs/paper.md).

Its Table 1 (the quarter car's "model" and "system" values), its hand-picked design (S, Φ, dead-beat
observer) and its VAF table. They are comparison values: the paper's measured road target is not
available, so its VAFs are shown only next to runs of the paper's own system: its two outputs from one drive,
its Table 1 values and its sampling time (:func:`is_paper_example`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .problem import Problem

__all__ = ["TABLE1_MODEL", "TABLE1_SYSTEM", "HAND_PICKED", "PAPER_VAF", "PAPER_OUTPUTS", "PAPER_TS",
           "is_paper_example"]

#: Table 1, "model" column (kg, kg, N/m, N/m, N s/m)
TABLE1_MODEL = MappingProxyType({"m_c": 200.0, "m_w": 33.0, "c_c": 9000.0, "c_w": 20000.0, "d_c": 1200.0})
#: Table 1, "system" column
TABLE1_SYSTEM = MappingProxyType({"m_c": 300.0, "m_w": 30.0, "c_c": 7000.0, "c_w": 22000.0, "d_c": 1100.0})
#: the paper's settings: S = [0.123, 0.00058], Φ = 0, dead-beat observer (its coordinates are not given)
HAND_PICKED = MappingProxyType({"S": ((0.123, 0.00058),), "Phi": (0.0,), "observer": "deadbeat"})
#: the outputs of the paper's example: body velocity and body acceleration
PAPER_OUTPUTS = ("body_velocity", "body_acceleration")
#: the paper's sampling time in s (5 ms)
PAPER_TS = 0.005
#: the paper's VAF table in percent, (body velocity, body acceleration) per controller
PAPER_VAF = MappingProxyType({"ff": (73.3, 81.6), "smc": (86.8, 96.1), "smc_de": (99.9, 99.6),
                              "smc_seo": (100.0, 99.7)})


def _same_values(values: Mapping[str, float], table: Mapping[str, float]) -> bool:
    return set(values) == set(table) and all(math.isclose(float(values[k]), table[k], rel_tol=1e-9) for k in table)


def is_paper_example(problem: Problem, inputs: Sequence[str]) -> bool:
    """A run is comparable with the paper's VAF table only when it is the paper's system: the paper's two
    outputs from one drive (the quarter car on a platform, builder or the same plant written as matrices),
    the "model" and "system" values of its Table 1 and its sampling time (a heavier car, or the same car
    sampled at 2 ms, is another experiment). ``problem``: a :class:`studio.problem.Problem`."""
    return (tuple(problem.outputs) == PAPER_OUTPUTS and len(tuple(inputs)) == 1
            and math.isclose(float(problem.ts), PAPER_TS, rel_tol=1e-9)
            and _same_values(problem.params_model, TABLE1_MODEL) and _same_values(problem.params_system, TABLE1_SYSTEM))
