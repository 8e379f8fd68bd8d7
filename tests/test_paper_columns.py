"""The paper's VAF columns (Monsees & Scherpen's Table 1 numbers) appear only for the paper's own system:
its outputs, its Table 1 values and its 5 ms sampling time."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from studio.paper import PAPER_TS, TABLE1_MODEL, TABLE1_SYSTEM, is_paper_example
from studio.problem import parse_problem

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def _problem(name="quarter_car_paper.toml", *, ts=None, system=None, length=None):
    data = tomllib.loads((PROBLEMS / name).read_text())
    if length is not None:
        data["target"]["length"] = length
    if ts is not None:
        data["plant"]["ts"] = ts
    if system is not None:
        data["parameters"]["system"].update(system)
        data["parameters"]["box"] = {k: [min(v, data["parameters"]["model"][k]), max(v, data["parameters"]
                                                                                     ["model"][k])]
                                     for k, v in data["parameters"]["system"].items()}
    return parse_problem(data, path=PROBLEMS / name, file_hash="")


@pytest.mark.parametrize("name", ["quarter_car_paper.toml", "quarter_car_matrices.toml"])
def test_the_papers_system_shows_the_paper(name):
    problem = _problem(name)
    assert dict(problem.params_model) == dict(TABLE1_MODEL) and dict(problem.params_system) == dict(TABLE1_SYSTEM)
    assert problem.ts == PAPER_TS
    assert is_paper_example(problem, ["x_0"])


def test_another_car_or_sampling_time_does_not():
    heavier = _problem(ts=0.002, system={"m_c": 400.0})  # the case: a heavier car at 2 ms
    assert not is_paper_example(heavier, ["x_0"])
    assert not is_paper_example(_problem(ts=0.002), ["x_0"])  # the paper's car, sampled at 2 ms
    assert not is_paper_example(_problem(system={"m_c": 400.0}), ["x_0"])  # a heavier car at 5 ms
    assert not is_paper_example(_problem(), ["x_0", "x_1"])  # two drives


def test_the_table_and_results_follow_it():
    """Through the run's own table and results.json: the paper's column with the paper's car only."""
    import studio
    from studio.report import results_dict, vaf_table

    paper = studio.run(_problem(length=3.0))
    assert "paper" in vaf_table(paper).splitlines()[1] and results_dict(paper)["paper_vaf"]["ff"] == [73.3, 81.6]
    other = studio.run(_problem(ts=0.002, system={"m_c": 400.0}, length=3.0))
    text = vaf_table(other)
    assert "paper" not in text.splitlines()[1] and "73.3" not in text and "Monsees" not in text
    assert results_dict(other)["paper_vaf"] is None
