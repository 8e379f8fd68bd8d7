"""`studio certify --out DIR` into a run's folder updates the run's report.html and results.json with the
checked certificate, without re-running the design."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from studio.cli import main
from studio.io.outdir import file_digests

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    work = tmp_path_factory.mktemp("certify_report")
    text = (PROBLEMS / "quarter_car_paper.toml").read_text().replace("length = 20.0", "length = 3.0")
    problem = work / "qc.toml"
    problem.write_text(text + '\n[verify]\npoints = ["random"]\nsamples = 2\n')
    out = work / "out"
    assert main(["run", str(problem), "--out", str(out), "--quiet"]) == 0
    return problem, out


def test_certify_into_the_run_folder_shows_the_checked_certificate(run_folder, capsys):
    problem, out = run_folder
    before = (out / "report.html").read_text()
    assert "No certificate beside this run" in before and "<!-- studio:certificate -->" in before
    figures = {p.name: p.read_bytes() for p in out.glob("*.png")}
    capsys.readouterr()
    assert main(["certify", str(problem), "--out", str(out), "--kinds", "smc", "--no-gamma", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert f"updated the run's report.html and results.json in {out}/" in printed
    page = (out / "report.html").read_text()
    cert = json.loads((out / "certificate.json").read_text())
    data = json.loads((out / "results.json").read_text())
    verdict = data["certificate"]["verdict"]
    assert data["certificate"]["valid"] and verdict in printed  # the verdict certify printed ...
    assert verdict in page and "No certificate beside this run" not in page  # ... is the page's
    assert f"{cert['controllers']['smc']['rate']:.7g}" in page
    assert data["headline"]["smc"]["certified"] is True and data["headline"]["smc_de"]["certified"] is None
    # the rest of the run is the same: figures untouched, the page otherwise identical, digests up to date
    assert {p.name: p.read_bytes() for p in out.glob("*.png")} == figures
    head, tail = before.split("<!-- studio:certificate -->")[0], before.split("<!-- /studio:certificate -->")[1]
    assert page.startswith(head) and page.endswith(tail)
    assert data["files"] == file_digests(out, exclude=("results.json", "certificate.json", ".studio-output"))
    # a second certify replaces the section again (one certificate section, never two)
    assert main(["certify", str(problem), "--out", str(out), "--kinds", "smc", "--no-gamma", "--quiet"]) == 0
    assert (out / "report.html").read_text().count("<!-- studio:certificate -->") == 1


def test_update_without_a_page_or_with_an_older_one(tmp_path):
    """A run written with --no-report gets its results.json updated; a page without the marked section (an older
    studio's) is left as it was, and the message says so. A certified design keeps its own verdict."""
    from studio.report import update_certificate

    run, out = tmp_path / "run", tmp_path / "new"
    run.mkdir()
    out.mkdir()
    data = {"headline": {"ff": {"certified": None}, "smc": {"certified": None}, "smc_de": {"certified": True}},
            "design": {"laws": {"smc": {}, "smc_de": {"certified": True}}}, "files": {}}
    (run / "results.json").write_text(json.dumps(data))
    summary = {"valid": True, "verdict": "VALID: ...", "controllers": {"smc": {"rate": None, "complement_rate": None},
                                                                      "smc_de": {"rate": None}}}
    assert update_certificate(run, out, summary) == "results.json"
    new = json.loads((out / "results.json").read_text())
    assert new["headline"]["smc"]["certified"] is False and new["headline"]["smc_de"]["certified"] is True
    assert new["headline"]["ff"]["certified"] is None and new["certificate"] == summary
    assert not (out / "report.html").exists()
    (run / "report.html").write_text("<html><h2>Certificate</h2></html>")
    assert "older studio" in update_certificate(run, out, summary) and not (out / "report.html").exists()
