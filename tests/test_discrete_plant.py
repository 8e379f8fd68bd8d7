"""A plant given as discrete-time matrices ([plant.discrete], what `studio identify` writes) loads, runs, and
is exactly the plant its matrices say (the continuous equivalent re-sampled gives them back)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from conftest import MODEL, PROBLEMS, TS

from studio.cli import main
from studio.discretize import discretize
from studio.errors import StructureError
from studio.plant import plant_from_discrete, quarter_car
from studio.problem import parse_problem

PROBLEM_HEAD = """
[problem]
name = "from_fragment"
[target]
kind = "iso8608"
road_class = "C"
speed = 20.0
length = 4.0
seed = 1
[controller]
kinds = ["smc", "smc_de"]
[controller.surface]
radius = 0.3
"""


def test_continuous_equivalent_resamples_to_the_given_matrices():
    d = discretize(quarter_car(), MODEL, TS)
    sp = plant_from_discrete(name="q", A=d.A, B=d.B, C=d.C, Ts=TS, output_names=d.output_names)
    assert sp.param_names == ()
    back = discretize(sp, {}, TS)
    np.testing.assert_allclose(back.A, d.A, rtol=0, atol=1e-11)
    np.testing.assert_allclose(back.B, d.B, rtol=0, atol=1e-13)
    # second way: the continuous matrices are the quarter car's own
    Ac, Bc, _ = quarter_car().matrices(MODEL)
    Ad, Bd, _ = sp.matrices({})
    np.testing.assert_allclose(Ad, Ac, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(Bd, Bc, rtol=1e-8, atol=1e-6)


def test_refused_models():
    d = discretize(quarter_car(), MODEL, TS)
    with pytest.raises(StructureError, match="D is not zero"):
        plant_from_discrete(name="q", A=d.A, B=d.B, C=d.C, D=np.ones((2, 1)), Ts=TS, output_names=d.output_names)
    A = d.A.copy()
    A[0, 0] = -0.5
    A[0, 1:] = 0
    A[1:, 0] = 0
    with pytest.raises(StructureError, match="negative real"):
        plant_from_discrete(name="q", A=A, B=d.B, C=d.C, Ts=TS, output_names=d.output_names)


def test_identify_fragment_loads_as_the_plant_of_a_problem(tmp_path):
    out = tmp_path / "id"
    rc = main(["identify", str(PROBLEMS / "quarter_car_record.csv"), "--inputs", "x_0", "--outputs",
               "body_velocity", "body_acceleration", "--ts", "0.005", "--out", str(out), "--blocking-zero", "1"])
    assert rc == 0
    text = PROBLEM_HEAD + (out / "plant.toml").read_text()
    problem = parse_problem(tomllib.loads(text), path=tmp_path / "p.toml")
    assert problem.plant.source == "discrete" and problem.box == {}
    (tmp_path / "p.toml").write_text(text)
    rc = main(["run", str(tmp_path / "p.toml"), "--out", str(tmp_path / "run"), "--no-report", "--quiet"])
    assert rc == 0
    import json

    res = json.loads((tmp_path / "run" / "results.json").read_text())
    frag = tomllib.loads((out / "plant.toml").read_text())["plant"]["discrete"]
    # the design model is the fragment's discrete model: its zeros include z = 1 (imposed by identify)
    assert res["design"]["invariant_zeros"][0][0] == pytest.approx(1.0, abs=1e-8)
    assert len(frag["A"]) == 4 and res["inputs"] == ["x_0"]
