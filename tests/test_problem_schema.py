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
