"""The same physical problem written in other units (masses in grams, stiffnesses in mN/m, dampings in mN s/m,
the conversion factors inside the expressions) gives the same plant, the same design and the same certified
numbers: the certificate's lift uses other ratios, so its rate agrees to the rate search's tolerance
(1e-4, studio.lmi.certify.best_certified_rate) and the margin to the gamma search's (5 % relative)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.pipeline import certify, design_of, plant_of, plants_of
from studio.problem import parse_problem

SI = PROBLEMS / "quarter_car_matrices.toml"
SCALE = {"m_c": 1e3, "m_w": 1e3, "c_c": 1e3, "c_w": 1e3, "d_c": 1e3}  # g, g, mN/m, mN/m, mN s/m
UNITS = {"m_c": "g", "m_w": "g", "c_c": "mN/m", "c_w": "mN/m", "d_c": "mN s/m"}


def _other_units():
    data = tomllib.loads(SI.read_text())
    si = {k: f"({k}/{SCALE[k]:g})" for k in SCALE}  # the SI value of each parameter, written as an expression

    def conv(e):
        if not isinstance(e, str):
            return e
        out = e
        for k in si:
            out = out.replace(k, f"@{k}@")
        for k, v in si.items():
            out = out.replace(f"@{k}@", v)
        return out

    for key in ("A", "B", "C"):
        data["plant"][key] = [[conv(e) for e in row] for row in data["plant"][key]]
    for sec in ("model", "system"):
        data["parameters"][sec] = {k: v * SCALE[k] for k, v in data["parameters"][sec].items()}
    data["parameters"]["box"] = {k: [v[0] * SCALE[k], v[1] * SCALE[k]] for k, v in data["parameters"]["box"].items()}
    data["parameters"]["units"] = UNITS
    return parse_problem(data, path=SI)


@pytest.fixture(scope="module")
def problems():
    a = parse_problem(tomllib.loads(SI.read_text()), path=SI)
    return a, _other_units()


def test_same_plant_and_design(problems):
    (a, b) = problems
    ma, sa = plants_of(a, plant_of(a))
    mb, sb = plants_of(b, plant_of(b))
    for P, Q in ((ma, mb), (sa, sb)):
        for k in "ABC":
            np.testing.assert_allclose(getattr(Q, k), getattr(P, k), rtol=1e-12, atol=1e-14)
    da, db = design_of(a, ma), design_of(b, mb)
    for kind in da.controllers:
        np.testing.assert_allclose(db.controllers[kind].Dk, da.controllers[kind].Dk, rtol=1e-9)


def test_same_certified_numbers(problems):
    a, b = problems
    ca = certify(a, kinds=["smc", "smc_de"])
    cb = certify(b, kinds=["smc", "smc_de"])
    for kind in ("smc", "smc_de"):
        ea, eb = ca.document()["controllers"][kind], cb.document()["controllers"][kind]
        assert ea["strict"] == eb["strict"]
        for key in ("rate", "complement_rate"):
            if ea[key] is not None or eb[key] is not None:
                assert eb[key] == pytest.approx(ea[key], abs=1e-4), (kind, key)
        if ea["gamma"] is not None or eb["gamma"] is not None:
            assert eb["gamma"] == pytest.approx(ea["gamma"], rel=0.05), kind
