"""The problem schema has one definition (the section dataclasses of studio.problem) and problems/README.md
documents exactly it: every key of every section, and no key that does not exist."""

from __future__ import annotations

import re

import pytest
from conftest import PROBLEMS

from studio import problem as P

README = (PROBLEMS / "README.md").read_text()
SECTIONS = {
    "plant": P.PlantSpec,
    "parameters": P.ParameterSpec,
    "target": P.TargetSpec,
    "feedforward": P.FeedforwardSpec,
    "controller": P.ControllerSpec,
    "identification": P.IdentificationSpec,
    "verify": P.VerifySpec,
    "baseline": P.BaselineSpec,
    "acceptance": P.AcceptanceSpec,
}
NESTED = {"feedforward": (P.LimitsSpec, P.QPOptions), "controller": (P.SurfaceSpec, P.ObserverSpec),
          "verify": (P.NonlinearSpec, P.VerifyActuatorSpec)}


def _block(section):
    m = re.search(rf"^## `\[{section}\]`.*?(?=^## |\Z)", README, flags=re.S | re.M)
    assert m, f"problems/README.md has no section ## `[{section}]`"
    return m.group(0)


def _documented(block):
    keys = set()
    for line in block.splitlines():
        if line.startswith("| `"):
            first = line.split("|")[1]
            for k in re.findall(r"`\[?([A-Za-z_.]+)\]?`", first):
                keys.add(k.split(".")[-1])
    return keys


@pytest.mark.parametrize("section", list(SECTIONS))
def test_every_key_is_documented(section):
    block = _block(section)
    keys = set(P.section_keys(SECTIONS[section]))
    missing = sorted(k for k in keys if f"`{k}`" not in block and f".{k}]`" not in block)
    assert not missing, f"[{section}] keys not documented in problems/README.md: {missing}"


@pytest.mark.parametrize("section", list(SECTIONS))
def test_no_documented_key_is_unknown(section):
    known = set(P.section_keys(SECTIONS[section]))
    for cls in NESTED.get(section, ()):
        known |= set(P.section_keys(cls))
    extra = sorted(_documented(_block(section)) - known)
    assert not extra, f"problems/README.md documents [{section}] keys that do not exist: {extra}"


def test_every_problem_file_loads():
    for path in sorted(PROBLEMS.glob("*.toml")):
        assert P.load_problem(path).name == path.stem


#: keys that hold no number (names, words, paths, flags, expressions, nested sections): every other key has a Bound
NOT_NUMERIC = {
    "PlantSpec": {"outputs", "builder", "states", "inputs", "output_quantities", "output_units", "input_quantities",
                  "input_units", "identify", "actuator", "actuator_parameters"},
    "ParameterSpec": {"units"}, "TargetSpec": {"kind", "road_class", "file"}, "QPOptions": {"qp_solver"},
    "FeedforwardSpec": {"method", "limits", "qp"}, "ControllerSpec": {"kinds", "surface", "observer", "anti_windup",
                                                                      "design"},
    "IdentificationSpec": {"method", "feedthrough", "validate", "remove_means"}, "NonlinearSpec": {"state", "output"},
    "VerifySpec": {"points", "nonlinear", "actuator"}, "VerifyActuatorSpec": {"kind"},
}


@pytest.mark.parametrize("cls", [P.PlantSpec, P.ParameterSpec, P.TargetSpec, P.LimitsSpec, P.QPOptions,
                                 P.FeedforwardSpec, P.SurfaceSpec, P.ObserverSpec, P.ControllerSpec,
                                 P.IdentificationSpec, P.NonlinearSpec, P.VerifySpec, P.VerifyActuatorSpec,
                                 P.BaselineSpec, P.AcceptanceSpec],
                         ids=lambda c: c.__name__)
def test_every_numeric_key_has_a_bound(cls):
    import dataclasses

    unbounded = {f.name for f in dataclasses.fields(cls) if f.metadata.get("bound") is None}
    assert unbounded == NOT_NUMERIC.get(cls.__name__, set())


def test_replace_is_checked_by_the_same_rule_as_the_file():
    """studio.sweep varies problems with dataclasses.replace: the file's rule holds there (one copy of it)."""
    import dataclasses

    problem = P.load_problem(PROBLEMS / "quarter_car_paper.toml")
    with pytest.raises(P.ProblemError, match=r"\[controller\]\.Phi\[0\] is out of range: allowed 0 <= Phi < 1"):
        dataclasses.replace(problem.controller, Phi=(1.5,))
    with pytest.raises(P.ProblemError, match=r"\[target\] length = 1e\+09 s at ts = 0\.005 s is 2e\+11 samples"):
        dataclasses.replace(problem, target=dataclasses.replace(problem.target, length=1e9))
    with pytest.raises(P.ProblemError, match="points of the box"):
        dataclasses.replace(problem, verify=dataclasses.replace(problem.verify, points=("grid",), grid=1000))
    assert dataclasses.replace(problem.controller, Phi=(0.5,)).Phi == (0.5,)
