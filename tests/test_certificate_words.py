"""The typed certificate records (studio.certificate: Certificate, Entry, Proof, ControllerData) and the words of
a checked certificate: one plain sentence per law, why, and what to try (the option of `studio certify` and its
value); `certify --help` explains the node budget and the LMI methods; the progress lines and the verdict round
with the same functions."""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
from decimal import Decimal

import numpy as np
import pytest

from studio.certificate import (
    Certificate,
    ControllerData,
    Entry,
    Proof,
    check,
    issue,
    round_down,
    round_up,
)
from studio.errors import CertificateError
from tests.conftest import ROOT

PAPER = ROOT / "problems" / "quarter_car_paper.toml"
FREE_TEXT = "THE WRITER'S OWN WORDS"


@pytest.fixture(scope="module")
def paper():
    """`studio certify` of the paper's direct law with its parameter margin, the progress lines collected."""
    from studio import pipeline
    from studio.problem import load_problem

    problem = load_problem(PAPER)
    lines: list[str] = []
    cert = pipeline.certify(problem, kinds=["smc"], workers=1, progress=lines.append)
    return problem, cert, lines


# ------------------------------------------------------------------------------------------ the records


def test_certify_returns_the_typed_record_and_it_round_trips(paper, tmp_path):
    _, cert, _ = paper
    assert isinstance(cert, Certificate)
    e = cert.entries["smc"]
    assert isinstance(e, Entry) and isinstance(e.controller, ControllerData)
    assert e.proofs and all(isinstance(p, Proof) for p in e.proofs)
    text = cert.to_json()
    doc = json.loads(text)
    assert text == json.dumps(doc, indent=1)  # the file format: as before, indent 1
    assert Certificate.parse(doc).to_json() == text  # parse . to_json is the identity on the document
    path = cert.to_json(tmp_path / "c" / "certificate.json")
    assert path.read_text() == text and Certificate.from_json(path).to_json() == text
    assert e.to_json() == doc["controllers"]["smc"]
    assert e.proofs[0].to_json() == doc["controllers"]["smc"]["proofs"][0]
    assert e.controller.to_json() == doc["controllers"]["smc"]["controller"]
    assert cert.problem == doc["problem"] and cert.ts == doc["ts"] and cert.digest == doc["digest"]
    assert cert.total_time == doc["timing"]["total"]
    # typed values equal the document's numbers (a second way: read from the JSON text)
    assert e.rate == doc["controllers"]["smc"]["rate"] and e.gamma == doc["controllers"]["smc"]["gamma"]
    np.testing.assert_array_equal(e.controller.Dk, np.array(doc["controllers"]["smc"]["controller"]["Dk"]))


def test_records_cannot_be_changed(paper):
    _, cert, _ = paper
    text = cert.to_json()
    doc = cert.document()
    doc["controllers"]["smc"]["rate"] = 0.5  # a copy: the record is untouched
    assert cert.to_json() == text and cert.entries["smc"].rate != 0.5
    with pytest.raises(dataclasses.FrozenInstanceError):
        cert.entries["smc"].rate = 0.5
    with pytest.raises(TypeError):
        cert.entries["extra"] = cert.entries["smc"]


def test_controller_record_is_the_stored_controller(paper):
    from studio.lmi.certify import controller_record
    from studio.pipeline import design_of, plant_of, plants_of

    problem, cert, _ = paper
    model, _ = plants_of(problem, plant_of(problem))
    K = design_of(problem, model).controllers["smc"]
    assert ControllerData.of(K).to_json() == controller_record(K) == cert.document()["controllers"]["smc"][
        "controller"]


@pytest.mark.parametrize("field, value, match", [
    ("strict", "yes", r"controllers\.smc\.strict must be true or false"),
    ("rate", [1], r"controllers\.smc\.rate must be a number or null, found a list"),
    ("controller", None, r"controllers\.smc\.controller must be an object"),
])
def test_entry_parse_is_strict(paper, field, value, match):
    _, cert, _ = paper
    e = cert.document()["controllers"]["smc"]
    e[field] = value
    with pytest.raises(CertificateError, match=match):
        Entry.parse(e, "smc", cert.box["names"])


def test_proof_parse_is_strict(paper):
    _, cert, _ = paper
    e = cert.entries["smc"]
    pr = e.proofs[0].to_json()
    assert Proof.parse(pr, e.controller).rate == e.proofs[0].rate
    pr["method"] = "lqr"
    with pytest.raises(CertificateError, match=r"proof\.method must be 'qs' or 'pdlf'"):
        Proof.parse(pr, e.controller)


def test_issue_parses_what_it_stamps(paper):
    _, cert, _ = paper
    doc = {k: v for k, v in cert.document().items() if k not in ("format", "digest")}
    assert Certificate.issue(doc).to_json() == json.dumps(issue(doc), indent=1)
    doc["controllers"]["smc"]["gamma"] = "large"
    with pytest.raises(CertificateError, match="controllers.smc.gamma must be a number or null"):
        Certificate.issue(doc)


# ------------------------------------------------------------------------------------ one rounding


def test_progress_and_verdict_use_the_same_rounding(paper):
    """What the progress lines say of the rate and of gamma is what the verdict says: the same safe roundings."""
    problem, cert, lines = paper
    e = cert.entries["smc"]
    res = check(cert)
    law = {x.label: x for x in res.laws}["smc"]
    done = next(x for x in lines if x.startswith("smc: done:"))
    assert f"rate {round_up(e.rate)}," in done and f"gamma {round_down(e.gamma)} " in done
    assert f"decay <= {round_up(e.rate)} per step" in law.statement
    assert f"gamma >= {round_down(e.gamma)} " in law.statement
    last_gamma = [x for x in lines if re.match(r"smc: gamma >= ", x)][-1]
    assert last_gamma.startswith(f"smc: gamma >= {round_down(e.gamma)}, < ")
    assert any(x.startswith(f"smc: rate <= {round_up(e.rate)} (") for x in lines)


def test_safe_rounding_of_a_margin():
    """The case of the estimator law on the quarter car: gamma = 0.60529... was 0.6053 in the progress (nearest)
    and 0.6052 in the verdict (down); both now say 0.6052. Decimal rounding of the binary value, second way."""
    assert f"{0.60529:.4g}" == "0.6053"
    assert round_down(0.60529) == "0.6052" and round_up(0.125) == "0.125" and round_up(0.605211) == "0.60522"
    for x in (0.60521, 0.999530001, 1.4106, 0.2833999, 123.456):  # exact: the decimals against the binary value
        lo, hi = Decimal(round_down(x)), Decimal(round_up(x))
        assert lo <= Decimal(x) <= hi and hi - Decimal(x) < Decimal(10) ** (Decimal(x).adjusted() - 4)


# ------------------------------------------------------------------------------------ what to try


def _radii(per_point, nominal):
    from studio.certificate.recheck import Radii as _Radii

    pts = tuple(np.array([a, b]) for a in (1.0, 2.0) for b in (3.0, 4.0))
    return _Radii(2, pts, tuple(np.array([r, 0.5]) for r in per_point), np.array([nominal, 0.1]), ("a", "b"))


STABLE = [0.875, 0.75, 0.625, 0.5]


@pytest.mark.parametrize("case, radii, node, method, statement, want, unwanted", [
    ("point", ([0.875, 1.625, 0.875, 0.875], 0.5), None, "pdlf", "a plant of the box is unstable with this law",
     ["[parameters.box]", "(the box scaled by 0.6052 is certified)", "studio certify --synthesize"], ["--max-nodes"]),
    ("nominal", ([0.875, 0.875, 0.875, 0.875], 1.25), None, "pdlf", "the law is unstable at the nominal plant",
     ["[controller]", "--synthesize"], ["--max-nodes"]),
    ("node", (STABLE, 0.5), 1.25, "pdlf", "combinations of the parameters that no plant has",
     ["a finer grid does not remove them", "[parameters.box]", "--synthesize"], ["--max-nodes"]),
    ("budget", (STABLE, 0.5), None, "pdlf", "the proof does not close within the cover's node budget",
     ["studio certify --max-nodes 128", "(this cover has 32 nodes)"], ["--synthesize"]),
    ("budget", (STABLE, 0.5), None, "qs", "the proof does not close within the cover's node budget",
     ["studio certify --method pdlf"], []),
])
def test_each_reason_has_a_sentence_and_a_next_step(paper, case, radii, node, method, statement, want, unwanted):
    from studio.certificate.claims import _next_step, _reason, _statement

    _, cert, _ = paper
    e = dataclasses.replace(cert.entries["smc"], gamma=0.60529, rate=None,
                            raw={"gamma_search": {}, "nodes": {"counts": [2, 2, 2, 2, 2]}})
    kind, why = _reason(_radii(*radii), 0, node)
    assert kind.split("-")[0] == case and why
    s = _statement(e, "scaled", False, None, kind)
    assert s.startswith("smc: not certified on the whole box (") and statement in s and "\n" not in s
    assert "certified on the box scaled by 0.6052 about the nominal point" in s and "60.52 %" in s
    step = _next_step(e, "scaled", kind, method)
    for w in want:
        assert w in step, (w, step)
    for w in unwanted:
        assert w not in step, (w, step)


def test_next_steps_of_the_other_verdicts(paper):
    from studio.certificate.claims import _next_step

    _, cert, _ = paper
    e = cert.entries["smc"]
    assert _next_step(e, "strict", "", "pdlf") == ""  # proven, margin searched: nothing to try
    assert "without --no-gamma" in _next_step(dataclasses.replace(e, gamma=None), "strict", "", "pdlf")
    assert "without --no-rebuild" in _next_step(e, "scaled", "no problem", "pdlf")
    unsearched = dataclasses.replace(e, gamma=None, raw={})
    assert "without --no-gamma" in _next_step(unsearched, "none", "point", "pdlf")


def test_the_quarter_car_laws_in_words():
    """The verdicts of the shipped certificate's two laws that are not certified on the whole box, as `studio
    certify` prints them: a plain sentence, why (the checker's radii), and what to try."""
    from studio.certificate.claims import _next_step, _statement

    # the estimator law: every corner stable, a non-physical node of the cover above 1 (numbers of the shipped
    # problem, docs: README 'What the numbers mean')
    e = Entry(label="smc_de", kind="smc_de", method="pdlf", strict=False, rate=None, complement_rate=None,
              gamma=0.60529, scope=None, unit_circle_mode="z = 1", why_no_rate=FREE_TEXT, physical=None,
              node_radius=1.4106, proofs=(), controller=None, designs={}, summary=None,
              raw={"gamma_search": {}, "nodes": {"counts": [2, 2, 2, 2, 2]}})
    s = _statement(e, "scaled", True, None, "node")
    assert s == ("smc_de: not certified on the whole box (the proof's cover of the box reaches combinations of the "
                 "parameters that no plant has); certified on the box scaled by 0.6052 about the nominal point for "
                 "the motion relative to the invariant z = 1 line, i.e. with every parameter range shrunk to "
                 "60.52 % of its width")
    assert FREE_TEXT not in s + _next_step(e, "scaled", "node", "pdlf")


# ------------------------------------------------------------------------------------ the command line


def test_certify_help_explains_budget_and_method(capsys):
    from studio.cli import main
    from studio.lmi import DEFAULT_MAX_NODES
    from studio.lmi.certify import certify_controller

    assert inspect.signature(certify_controller).parameters["max_nodes"].default == DEFAULT_MAX_NODES
    with pytest.raises(SystemExit) as exc:
        main(["certify", "--help"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--max-nodes N" in out and f"(default {DEFAULT_MAX_NODES})" in out and "node budget of the cover" in out
    assert "pdlf, one Lyapunov matrix per node of the cover" in out and "qs, one matrix for the whole box" in out
    assert '"try:" what to do' in out


@pytest.mark.parametrize("value", ["0", "-3", "many", "2.5"])
def test_certify_refuses_a_bad_node_budget(capsys, value):
    from studio.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["certify", str(PAPER), "--max-nodes", value])
    assert exc.value.code == 2
    assert "--max-nodes" in capsys.readouterr().err


def test_absent_designs_are_worded_by_the_checker(paper):
    """A compared design the certificate does not hold (a note of the writer) is named in the checker's words;
    the note is never printed."""
    _, cert, _ = paper
    doc = {k: v for k, v in cert.document().items() if k not in ("format", "digest")}
    doc["controllers"]["smc"]["designs"] = {"hand_picked": {"note": FREE_TEXT},
                                           "synthesised": {"note": FREE_TEXT, "lmi": []}}
    res = check(issue(doc))
    assert res.valid, res.summary()
    laws = {x.label: x for x in res.laws}
    assert laws["smc/hand_picked"].status == "absent" and "p = 2, m = 1" in laws["smc/hand_picked"].statement
    assert laws["smc/synthesised"].status == "absent" and "[parameters.box]" in laws["smc/synthesised"].next_step
    assert FREE_TEXT not in res.summary() and "compared design" not in res.verdict


def test_certify_prints_only_the_checkers_words(paper, tmp_path, capsys, monkeypatch):
    """`studio certify` prints the laws and the compared designs from the check of what it wrote (CheckResult):
    the sentences, why, what to try and the design data; never a text of the document."""
    import copy

    from studio import pipeline
    from studio.cli import main

    _, cert, _ = paper
    doc = {k: v for k, v in cert.document().items() if k not in ("format", "digest")}
    e = doc["controllers"]["smc"]
    e["designs"] = {"pole_placement": copy.deepcopy(e), "hand_picked": {"note": FREE_TEXT},
                    "synthesised": {"note": FREE_TEXT, "lmi": []}}
    with_designs = Certificate.issue(doc)
    monkeypatch.setattr(pipeline, "certify", lambda *a, **kw: with_designs)
    assert main(["certify", str(PAPER), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "out" / "certificate.json").read_text() == with_designs.to_json()
    assert out.startswith("smc: certified strictly stable on the whole box with decay <= ")
    assert "\nsmc: designs compared on the same box (studio certify --synthesize)\n" in out
    assert "\n  smc/pole_placement: certified strictly stable on the whole box" in out
    assert "\n    design: S = [" in out and "Phi = [" in out
    assert "\n  smc/hand_picked: no design (the paper's hand-picked surface" in out
    assert "\n  smc/synthesised: no design" in out and "\n    try: the synthesis found no design" in out
    assert FREE_TEXT not in out and "VALID: every claim of 1 law (smc) and 1 compared design" in out
    assert f"({with_designs.total_time:.1f} s)" in out
