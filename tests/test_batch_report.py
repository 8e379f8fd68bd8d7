"""The verifier at the scale of a problem: box verification, baseline and report.html (studio.html)."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from studio import pipeline
from studio.errors import ProblemError
from studio.problem import parse_problem
from studio.report import write_results

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def _problem(name, **verify):
    path = PROBLEMS / name
    data = tomllib.loads(path.read_text())
    data.setdefault("verify", {}).update(verify)
    return parse_problem(data, path=path, file_hash="")


def verify_results(res):
    return pipeline.verify_box(res.problem, res)


@pytest.fixture(scope="module")
def paper_run():
    return pipeline.run(_problem("quarter_car_paper.toml", points=["random"], samples=4), verify=True, baseline=True)


def test_box_verification_at_the_system_point_equals_the_single_run(paper_run):
    ver = verify_results(paper_run)
    assert ver.labels[:2] == ("model", "system") and len(ver.points) == 6
    for kind, met in paper_run.metrics.items():
        np.testing.assert_allclose(ver.metrics[kind].vaf[1], met["vaf"], rtol=1e-9)
        np.testing.assert_allclose(ver.metrics[kind].rms_error[1], met["rms_error"], rtol=1e-9)
        assert ver.spectral_radius[kind][1] == pytest.approx(met["spectral_radius"], rel=1e-12)
        w = ver.worst(kind)
        assert all(wv <= sv + 1e-12 for wv, sv in zip(w["vaf"], met["vaf"]))
    d = ver.distribution("smc")
    assert d["percentiles"] == [0, 5, 50, 95, 100] and len(d["vaf"]) == 2


@pytest.fixture(scope="module")
def certificate_file(tmp_path_factory):
    """A real certificate of the direct law of the paper problem (no parameter-margin search: fast)."""
    path = tmp_path_factory.mktemp("cert") / "certificate.json"
    problem = pipeline.load_problem(PROBLEMS / "quarter_car_paper.toml")
    return pipeline.certify(problem, kinds=["smc"], find_gamma=False).to_json(path)


def test_report_html_is_self_contained(paper_run, certificate_file, tmp_path):
    import dataclasses

    problem = pipeline.load_problem(PROBLEMS / "quarter_car_paper.toml")
    # the run's problem must be the certificate's problem file, so check against that file
    res = dataclasses.replace(paper_run, certificate=pipeline.certificate_summary(problem, paper_run.symbolic,
                                                                                  certificate_file))
    assert res.certificate["valid"], res.certificate
    d = write_results(res, tmp_path, report=True)
    page = (tmp_path / "report.html").read_text()
    for heading in ("Problem", "Design", "Certificate", "VAF on the system, next to the paper",
                    "Industrial baseline: drive-file iteration", "Worst case over the parameter box"):
        assert f"<h2>{heading}" in page, heading
    srcs = re.findall(r'src="([^"]*)"', page)
    assert len(srcs) >= 4 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "http://" not in page and "https://" not in page
    for name in d["report_figures"].values():
        assert (tmp_path / name).stat().st_size > 1000
    res_json = json.loads((tmp_path / "results.json").read_text())
    assert set(res_json["verification"]["worst"]) == {"ff", "smc", "smc_de", "smc_seo"}
    cmp_ = res_json["baseline"]["comparison"]
    assert cmp_["ff"]["iterations"] == 0  # one drive-file run beats feed-forward alone
    for c in cmp_.values():
        if c["iterations"] is not None:
            it = c["iterations"]
            assert all(v >= cv for v, cv in zip(res_json["baseline"]["vaf"][it], c["controller_vaf"]))
            assert c["rig_runs"] == it + 2  # identification run + drives 0..it
    rate = json.loads(certificate_file.read_text())["controllers"]["smc"]["rate"]
    assert f"{rate:.7g}" in page  # the certificate's rate is shown


def test_forged_certificate_is_not_embedded(paper_run, certificate_file, tmp_path):
    import dataclasses

    forged = json.loads(certificate_file.read_text())
    forged["controllers"]["smc"]["rate"] = 0.5
    path = tmp_path / "certificate.json"
    path.write_text(json.dumps(forged))
    problem = pipeline.load_problem(PROBLEMS / "quarter_car_paper.toml")
    summary = pipeline.certificate_summary(problem, paper_run.symbolic, path)
    assert not summary["valid"] and "digest" in summary["reason"]
    write_results(dataclasses.replace(paper_run, certificate=summary), tmp_path, report=True)
    page = (tmp_path / "report.html").read_text()
    assert "is not shown" in page and "0.5</td>" not in page


def test_names_and_messages_are_escaped_in_the_page(paper_run, tmp_path):
    """Text from the problem file reaches the page as text, never as markup (autoescaped template)."""
    import dataclasses

    evil = "<script>alert(1)</script> & <b>bold</b>"
    problem = dataclasses.replace(paper_run.problem, description=evil)
    res = dataclasses.replace(paper_run, problem=problem, certificate={"valid": False, "reason": evil})
    write_results(res, tmp_path, report=True)
    page = (tmp_path / "report.html").read_text()
    assert "<script>" not in page and "<b>bold</b>" not in page
    assert "&lt;script&gt;alert(1)&lt;/script&gt; &amp; &lt;b&gt;bold&lt;/b&gt;" in page


def test_rig_effects_from_the_problem_file(tmp_path):
    problem = _problem("quarter_car_rig.toml", points=["random"], samples=3)
    st = problem.verify
    assert st.noise is not None and st.u_max == (0.075,) and st.nonlinear.parameters["k3"] == 2.0e6
    res = pipeline.run(problem)
    ver = verify_results(res)
    lin = verify_results(pipeline.run(_problem("quarter_car_paper.toml", points=["random"], samples=3)))
    # the spring and the noise change the responses; feed-forward only stays bounded
    assert not np.allclose(ver.metrics["smc"].vaf, lin.metrics["smc"].vaf)
    assert np.all(np.isfinite(ver.metrics["ff"].vaf))
    assert ver.as_dict()["settings"]["nonlinear"]["parameters"]["k3"] == 2.0e6
    # the W_k weighting of the response at the points shown (the system point among them), NaN at the others;
    # at every point with spectra="all"
    wk = ver.metrics["ff"].wk_rms_response[:, 1]
    assert np.isfinite(wk[1]) and np.all(np.isfinite(wk) | np.isnan(wk)) and np.isnan(wk).any()
    every = pipeline.verify_box(res.problem, res, spectra="all")
    assert np.all(np.isfinite(every.metrics["ff"].wk_rms_response[:, 1]))


def test_bad_verify_section():
    with pytest.raises(ProblemError, match="points"):
        _problem("quarter_car_paper.toml", points=["corners"])
    with pytest.raises(ProblemError, match="unknown key"):
        _problem("quarter_car_paper.toml", spread=3)
