"""The certificate file and its solver-free checker (studio.certificate, studio certify / check).

Every claim of a certificate is re-derived by the checker; these tests forge each claim (with the digest
recomputed, as anyone can) and expect the specific failure, check the sentences of what is proven against
the entries' own numbers, and cross-check the claims themselves a second way (the closed loop of
studio.loop on grids of the physical box).
"""

from __future__ import annotations

import copy
import itertools
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studio.certificate import digest, issue, load, validate
from studio.errors import CertificateError
from studio.pipeline import check

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "quarter_car_paper.toml"


@pytest.fixture(scope="module")
def cert_path(tmp_path_factory):
    """`studio certify` of the paper problem: all three laws, with the parameter-margin search."""
    from studio.pipeline import certify as certify_problem
    from studio.problem import load_problem

    cert = certify_problem(load_problem(PROBLEM))
    return cert.to_json(tmp_path_factory.mktemp("cert") / "certificate.json")


@pytest.fixture(scope="module")
def synth_path(tmp_path_factory):
    """`studio certify --synthesize` through the command line (direct law only, to stay fast)."""
    from studio.cli import main

    out = tmp_path_factory.mktemp("synth")
    assert main(["certify", str(PROBLEM), "--out", str(out), "--kinds", "smc", "--synthesize", "--quiet"]) == 0
    return out / "certificate.json"


def _data(path) -> dict:
    return json.loads(Path(path).read_text())


def _forged(path, edit) -> dict:
    """The certificate with ``edit`` applied and the digest recomputed (a deliberate forgery)."""
    data = _data(path)
    edit(data)
    return issue(data)


def _tampered(path, edit, *, restamp):
    data = _data(path)
    edit(data)
    return issue(data) if restamp else data


def _first_proof(data, kind="smc"):
    return data["controllers"][kind]["proofs"][0]


def _whats(res, label=None) -> str:
    return " | ".join(f.what for f in res.failures if label is None or f.controller == label)


def _write(tmp_path, data, name="certificate.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data))
    return p


def _radius(sp, ts, K, params, *, drop_unit):
    """Spectral radius of studio.loop's closed loop at one parameter point (the second way)."""
    from studio.discretize import zoh
    from studio.loop import closed_loop_matrix

    Ac, Bc, C = sp.matrices(params)
    Ad, Bd = zoh(Ac, Bc, ts)
    lam = np.linalg.eigvals(closed_loop_matrix(Ad, Bd, C, K))
    if drop_unit:
        lam = np.delete(lam, int(np.argmin(abs(lam - 1.0))))
    return float(abs(lam).max())


@pytest.fixture(scope="module")
def paper():
    """The paper problem's plant and designed laws (for the second-way checks)."""
    from studio import pipeline
    from studio.problem import load_problem

    problem = load_problem(PROBLEM)
    sp = pipeline.plant_of(problem)
    model, _ = pipeline.plants_of(problem, sp)
    return problem, sp, pipeline.design_of(problem, model)


# ------------------------------------------------------------------------------------------ honest


def test_certificate_schema_and_honesty(cert_path):
    data = load(cert_path)
    assert data["problem"] == "quarter_car_paper"
    for kind in ("smc", "smc_de", "smc_seo"):
        e = data["controllers"][kind]
        assert {"strict", "rate", "gamma", "argument", "physical", "scope"} <= set(e)
        assert isinstance(e["strict"], bool)
        for p in e["proofs"]:
            assert p["solver"]["status"] == "optimal"
            assert p["P"] and p["matrices"] and p["remainder"]["entries"] and p["multipliers"]["ell"]
    smc = data["controllers"]["smc"]
    assert smc["strict"] and 0 < smc["rate"] < 1 and smc["gamma"] >= 1  # the whole box, strictly
    de = data["controllers"]["smc_de"]
    # z = 1 meets the estimator's integrator: no strict margin, and the certificate says so
    assert de["strict"] is False and de["rate"] is None
    assert "z = 1" in de["unit_circle_mode"] and "Remedy" in de["unit_circle_mode"]
    # Φ = 0: the φ-hull of the box has unstable (non-physical) corners; the reason names them, with numbers
    assert "phi" in de["why_no_rate"] and de["gamma"] is not None and de["gamma"] < 1
    seo = data["controllers"]["smc_seo"]
    assert seo["rate"] is None and seo["complement_rate"] is None and 0 < seo["gamma"] < 1
    assert seo["physical"]["max_spectral_radius"] > 1  # unstable at a physical point of the box
    assert data["versions"]["cvxpy"] and data["versions"]["clarabel"]


@pytest.mark.parametrize("rebuild", [False, True])
def test_valid_certificate_checks(cert_path, rebuild):
    res = check(cert_path, rebuild=rebuild)
    assert res.valid, res.summary()
    assert res.rebuilt is rebuild and res.checked
    assert res.verdict.startswith("VALID") and res.summary().splitlines()[0] == res.verdict
    assert [law.label for law in res.laws] == ["smc", "smc_de", "smc_seo"]
    if rebuild:
        assert "problem file" in res.verdict and "hash matches" in res.verdict and "NOT" not in res.verdict
        assert any("the certified controller is the problem's design" in c for c in res.checked)
        assert any("physical spectral radii recomputed" in c for c in res.checked)
    else:
        assert "stored data only" in res.verdict and "NOT re-derived" in res.verdict


def _number_after(text, prefix) -> float:
    m = re.search(re.escape(prefix) + r"\s*([-+0-9.eE]+)", text)
    assert m, f"{prefix!r} not in {text!r}"
    return float(m.group(1).rstrip("."))


def test_per_law_sentences_state_the_entries_numbers(cert_path):
    data = load(cert_path)
    res = check(cert_path)
    laws = {law.label: law for law in res.laws}
    for kind, e in data["controllers"].items():
        s = laws[kind].statement
        assert s.startswith(f"{kind}: ")
        why = laws[kind].reason
        if e["strict"]:
            assert laws[kind].status == "strict" and "strictly stable on the whole box" in s
            d = _number_after(s, "decay <=")
            assert e["rate"] <= d <= e["rate"] + 1e-5  # rounded up: the bound stays an upper bound
            g = _number_after(s, "gamma >=")
            assert e["gamma"] * (1 - 1e-3) <= g <= e["gamma"]  # rounded down: the margin stays a lower bound
        else:
            assert laws[kind].status == "scaled" and "not certified on the whole box" in s
            g = _number_after(s, "scaled by")
            assert e["gamma"] * (1 - 1e-3) <= g <= e["gamma"]
            assert ("z = 1" in s) == (e["unit_circle_mode"] is not None)
            ph = e["physical"]
            assert laws[kind].next_step  # what to try
            if ph["max_spectral_radius"] >= 1:  # unstable at a physical point: the reason names it
                assert "a plant of the box is unstable with this law" in s and "unstable at" in why
                for name, v in ph["at"].items():
                    assert _number_after(why, f"{name} =") == pytest.approx(v, rel=1e-5)
                r = _number_after(why, "spectral radius")
                assert ph["max_spectral_radius"] * (1 - 1e-4) <= r <= ph["max_spectral_radius"]
                assert "[parameters.box]" in laws[kind].next_step and "--max-nodes" not in laws[kind].next_step
            else:  # a non-physical node of the phi-hull
                assert "combinations of the parameters that no plant has" in s and "no physical plant" in why
                r = _number_after(why, "spectral radius")
                assert 1 <= r <= e["nodes"]["max_spectral_radius"]
    # the verdict counts what the entries state
    n_strict = sum(e["strict"] for e in data["controllers"].values())
    n_scaled = sum(e["rate"] is None and e["complement_rate"] is None and e["gamma"] < 1
                   for e in data["controllers"].values())
    assert f"{len(data['controllers'])} laws" in res.verdict
    assert f"{n_strict} law{'s' if n_strict > 1 else ''} certified strictly" in res.verdict
    assert f"{n_scaled} only on a scaled box" in res.verdict


def test_claims_hold_a_second_way(cert_path, paper):
    """The claims themselves, on grids of the physical box with studio.loop's closed loop."""
    from studio.box import Box

    problem, sp, design = paper
    data = load(cert_path)
    box = Box.from_dict(data["box"])
    for kind, e in data["controllers"].items():
        K = design.controllers[kind]
        drop = e["unit_circle_mode"] is not None
        scaled = box.scaled(e["gamma"])
        worst = max(_radius(sp, data["ts"], K, scaled.params(th), drop_unit=drop)
                    for th in itertools.product(*[np.linspace(lo, hi, 3) for lo, hi in zip(scaled.lo, scaled.hi)]))
        assert worst < 1.0, kind  # stable on the box scaled by the stated gamma
        if e["rate"] is not None:
            corners = itertools.product(*zip(box.lo, box.hi))
            assert max(_radius(sp, data["ts"], K, box.params(th), drop_unit=drop) for th in corners) < e["rate"]
        ph = e["physical"]
        at = [ph["at"][n] for n in box.names]
        assert _radius(sp, data["ts"], K, box.params(at), drop_unit=drop) == pytest.approx(
            ph["max_spectral_radius"], rel=1e-9)
    # so a gamma of 1 for smc_seo would be a false claim: its loop is unstable inside the box
    ph = data["controllers"]["smc_seo"]["physical"]
    assert _radius(sp, data["ts"], design.controllers["smc_seo"], box.params([ph["at"][n] for n in box.names]),
                   drop_unit=True) > 1.0


# ------------------------------------------------------------------------------------------ forgeries


@pytest.mark.parametrize("rebuild", [None, False])
def test_forged_gamma_of_an_unstable_law_fails(cert_path, rebuild):
    def edit(d):
        d["controllers"]["smc_seo"]["gamma"] = 1.0

    res = check(_forged(cert_path, edit), rebuild=rebuild)
    assert not res.valid and not res.verdict.startswith("VALID")
    assert "the stated gamma 1 is not proven" in _whats(res, "smc_seo")
    proven = _data(cert_path)["controllers"]["smc_seo"]["proofs"][0]["gamma"]
    assert f"{proven:.10g}" in _whats(res, "smc_seo")


@pytest.mark.parametrize("rebuild", [None, False])
def test_forged_gamma_with_the_proof_relabelled_fails(cert_path, rebuild):
    def edit(d):
        e = d["controllers"]["smc_seo"]
        e["gamma"] = e["proofs"][0]["gamma"] = 1.0

    res = check(_forged(cert_path, edit), rebuild=rebuild)
    assert not res.valid
    assert "box is not the certificate's box scaled by its gamma = 1" in _whats(res, "smc_seo")


@pytest.mark.parametrize("rebuild", [None, False])
def test_forged_gamma_with_the_proof_box_replaced_fails(cert_path, rebuild):
    def edit(d):
        e = d["controllers"]["smc_seo"]
        e["gamma"] = e["proofs"][0]["gamma"] = 1.0
        e["proofs"][0]["box"] = copy.deepcopy(d["box"])

    res = check(_forged(cert_path, edit), rebuild=rebuild)
    assert not res.valid
    assert "phi-box does not contain the image of the proof's box" in _whats(res, "smc_seo")


def test_forged_gamma_with_renamed_ratios_fails_against_the_problem(cert_path):
    """Ratios renamed so that their image cannot be bounded from the names: only the problem's plant tells."""
    def edit(d):
        e = d["controllers"]["smc_seo"]
        pr = e["proofs"][0]
        e["gamma"] = pr["gamma"] = 1.0
        pr["box"] = copy.deepcopy(d["box"])
        pr["lift"]["basis"] = [f"sq({b})" for b in pr["lift"]["basis"]]
        pr["lift"]["phi_box"]["names"] = pr["lift"]["basis"]

    res = check(_forged(cert_path, edit))
    assert not res.valid and "stored lift or phi-box is not that of the problem's plant" in _whats(res, "smc_seo")
    stored = check(_forged(cert_path, edit), rebuild=False)  # what the stored data alone can tell, and says
    assert any("not parseable" in c for c in stored.checked) and "stored data only" in stored.verdict


def test_empty_controllers_is_not_valid(cert_path, tmp_path, capsys):
    from studio.cli import main

    def edit(d):
        d["controllers"] = {}

    for rebuild in (None, False):
        res = check(_forged(cert_path, edit), rebuild=rebuild)
        assert not res.valid and "certifies no controller" in _whats(res)
    assert main(["check", str(_write(tmp_path, _forged(cert_path, edit)))]) == 1
    out = capsys.readouterr().out
    assert out.startswith("INVALID") and "certifies no controller" in out


def _problem_copy(tmp_path, old=None, new=None, name="other.toml") -> Path:
    text = PROBLEM.read_text()
    if old is not None:
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text)
    return p


def test_repointed_at_a_problem_with_another_design_fails(cert_path, tmp_path):
    """Same name, plant, box and ts; only the surface differs: the certified laws are not its laws."""
    from studio.problem import load_problem

    other = _problem_copy(tmp_path, "radius = 0.3 ", "radius = 0.25")

    def edit(d):
        d["problem_file"] = str(other)
        d["problem_hash"] = load_problem(other).file_hash

    res = check(_forged(cert_path, edit))
    assert not res.valid
    for kind in ("smc", "smc_de", "smc_seo"):
        assert "the certified controller is not the problem's design" in _whats(res, kind)


def test_repointed_at_another_problem_fails(cert_path):
    """The two-mass shaker: another plant, box and sampling time, and no feedback law at all."""
    from studio.problem import load_problem

    other = ROOT / "problems" / "two_mass_shaker_nmp.toml"

    def edit(d):
        d["problem_file"] = str(other)
        d["problem_hash"] = load_problem(other).file_hash

    res = check(_forged(cert_path, edit))
    w = _whats(res)
    assert not res.valid
    assert "names the problem 'quarter_car_paper'" in w and "is not the problem's box" in w
    assert "which the problem does not design" in w


def test_missing_problem_file_fails_unless_no_rebuild(cert_path, tmp_path, capsys):
    from studio.cli import main

    def edit(d):
        d["problem_file"] = str(tmp_path / "gone.toml")

    path = _write(tmp_path, _forged(cert_path, edit))
    res = check(path)
    assert not res.valid and not res.rebuilt and "gone.toml named by the certificate does not exist" in _whats(res)
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert out.startswith("INVALID") and "does not exist" in out and "--no-rebuild" in out
    # asked for explicitly: the stored data alone, and the output says so
    assert main(["check", str(path), "--no-rebuild"]) == 0
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    assert first.startswith("VALID for the stored data only") and "NOT re-derived" in first


def test_changed_problem_file_is_stale(cert_path, tmp_path):
    copy_ = _problem_copy(tmp_path, name="paper.toml")
    copy_.write_text(copy_.read_text() + "\n# a later edit\n")

    def edit(d):
        d["problem_file"] = str(copy_)  # the hash stays the one of the issued problem

    res = check(_forged(cert_path, edit))
    assert not res.valid and "stale: the problem file" in _whats(res) and "changed since" in _whats(res)


def test_forged_rate_and_scope_claims_fail(cert_path):
    cases = {
        "complement_rate": (lambda d: d["controllers"]["smc_de"].__setitem__("complement_rate", 0.98), "smc_de",
                            "the stated complement_rate 0.98 is not the rate of any proof"),
        "understated rate": (lambda d: d["controllers"]["smc"].update(strict=False, rate=None), "smc",
                             "no rate is stated although proof 0 proves"),
        "rate not of a proof": (lambda d: d["controllers"]["smc"].__setitem__("rate", 0.9999), "smc",
                                "the stated rate 0.9999 is not the rate of any proof"),
        "unit circle mode dropped": (lambda d: d["controllers"]["smc_de"].__setitem__("unit_circle_mode", None),
                                     "smc_de", "deflate a z = 1 mode but the entry states no unit_circle_mode"),
        "scope": (lambda d: d["controllers"]["smc_seo"].__setitem__("scope", "the full closed-loop state"),
                  "smc_seo", "is not the proofs'"),
        "why_no_rate on a certified law": (lambda d: d["controllers"]["smc"].__setitem__("why_no_rate", "x"), "smc",
                                           "why_no_rate is given although"),
        "why_no_rate dropped": (lambda d: d["controllers"]["smc_seo"].__setitem__("why_no_rate", None), "smc_seo",
                                "gives no why_no_rate"),
        "method": (lambda d: d["controllers"]["smc"].__setitem__("method", "qs"), "smc", "the stated method 'qs'"),
    }
    for name, (edit, label, what) in cases.items():
        res = check(_forged(cert_path, edit), rebuild=False)
        assert not res.valid and what in _whats(res, label), (name, _whats(res))


def test_forged_physical_radius_fails_against_the_problem(cert_path):
    def edit(d):
        d["controllers"]["smc_seo"]["physical"]["max_spectral_radius"] = 1.01

    res = check(_forged(cert_path, edit))
    assert not res.valid and "not the one recomputed from the problem's plant" in _whats(res, "smc_seo")


def test_forged_sampling_time_fails(cert_path):
    def edit(d):
        d["ts"] = 0.004

    res = check(_forged(cert_path, edit))
    assert not res.valid
    assert "sampled at Ts = 0.005 s, the certificate at ts = 0.004 s" in _whats(res, "smc")
    assert "sampling time 0.004 s is not the problem's 0.005 s" in _whats(res)


@pytest.mark.parametrize("restamp", [False, True])
def test_edited_lyapunov_entry_fails_with_point_and_eigenvalue(cert_path, restamp):
    def edit(d):
        _first_proof(d)["P"][0][0][0] *= 1.5

    res = check(_tampered(cert_path, edit, restamp=restamp), rebuild=False)
    assert not res.valid
    lmi = [f for f in res.failures if "LMI" in f.what]
    assert lmi and lmi[0].node is not None and lmi[0].point is not None and lmi[0].eigenvalue is not None


def test_edited_rate_fails(cert_path):
    def edit(d):
        p = _first_proof(d)
        p["rate"] = p["rate"] - 1e-3  # claims more than proven
        d["controllers"]["smc"]["rate"] = p["rate"]

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("LMI" in f.what for f in res.failures)


def test_edited_multiplier_fails(cert_path):
    def edit(d):
        ell = _first_proof(d)["multipliers"]["ell"]
        ell[0] = [0.0 for _ in ell[0]]

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("side condition" in f.what or "LMI" in f.what for f in res.failures)


def test_unbacked_headline_numbers_fail(cert_path):
    def edit(d):
        d["controllers"]["smc"]["gamma"] = 3.0
        d["controllers"]["smc_de"]["rate"] = 0.97
        d["controllers"]["smc_de"]["strict"] = True

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    whats = _whats(res)
    assert not res.valid and "gamma" in whats and "rate" in whats and "strict" in whats


def test_smaller_remainder_bound_fails(cert_path):
    def edit(d):
        p = _first_proof(d)
        p["remainder"]["entries"] = [[[0.0 for _ in row] for row in cell] for cell in p["remainder"]["entries"]]

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("remainder" in f.what for f in res.failures)


def test_edited_closed_loop_matrix_fails(cert_path):
    def edit(d):
        _first_proof(d)["closed_loop"][0][0][0] += 1e-3

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("closed-loop" in f.what for f in res.failures)


def test_edit_without_restamp_is_evident(cert_path):
    def edit(d):
        d["controllers"]["smc"]["argument"] += " "

    data = _tampered(cert_path, edit, restamp=False)
    assert digest(data) != data["digest"]
    res = check(data, rebuild=False)
    assert not res.valid and "digest mismatch" in _whats(res)
    assert check(issue(data), rebuild=False).valid  # the digest alone is no proof: restamped, it passes


def test_optimal_inaccurate_recorded_is_rejected(cert_path):
    def edit(d):
        _first_proof(d)["solver"]["status"] = "optimal_inaccurate"

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("optimal_inaccurate" in f.what for f in res.failures)


# ------------------------------------------------------------------------------------------ free text

FORGED = "Zq7 forged: the loop is proven stable on the whole box"
"""A reassuring sentence written into a certificate; the checker may refuse the file, never print it."""


@pytest.fixture(scope="module")
def paper_data():
    """What the checker compares a certificate with, built once (studio.pipeline._problem_data)."""
    from studio import pipeline
    from studio.problem import load_problem

    return pipeline._problem_data(load_problem(PROBLEM))


def _shown(data, paper_data, paper, *, report=True):
    """``(valid, everything check and report.html print)`` of a forged certificate dict (digest recomputed):
    the checker's summary, and when valid (and ``report``) the report's certificate section and results.json's
    certificate summary."""
    from studio import html, pipeline
    from studio.certificate import check as check_certificate

    problem, sp, _ = paper
    try:
        res = check_certificate(data, problem=paper_data)
    except CertificateError as exc:  # refused as malformed (exit 2)
        return None, str(exc)
    text = res.summary()
    if res.valid and report:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            path = _write(Path(tmp), data)
            summary = pipeline.certificate_summary(problem, sp, path)
        assert summary["valid"], summary
        section = html._certificate_section(summary)
        text += "\n" + html.render_page("report", [html.Section("Certificate", section)])
        text += "\n" + json.dumps(summary)
    return res.valid, text


def _string_fields(data, path=()):
    """The path of every string of the certificate (the first element of each list stands for the list)."""
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _string_fields(v, path + (k,))
    elif isinstance(data, list):
        if data:
            yield from _string_fields(data[0], path + (0,))
    elif isinstance(data, str):
        yield path


def test_no_text_of_the_certificate_is_ever_printed(cert_path, paper_data, paper):
    """Every string of the certificate (the names, hashes and versions, every field of the observer and
    estimator laws, the first proof of the observer law, and the direct law's why_no_rate, method and scope)
    replaced by a forged sentence, the digest recomputed: the check refuses the file or prints only its own
    words; the sentence never appears in its output, nor (for the laws' own fields) in the report's certificate
    section or results.json. (Checked against the problem: `studio check` names a missing problem file by the
    path the certificate gives, and refuses it.)"""
    data = _data(cert_path)
    data["controllers"]["smc"]["why_no_rate"] = "x"
    fields = [p for p in _string_fields(data) if p[0] != "controllers" or (
        p[1] == "smc_seo" and (len(p) < 4 or p[2] != "proofs" or p[3] == 0)) or (
        p[1] == "smc_de" and p[2] != "proofs") or (p[1] == "smc" and p[2] in ("why_no_rate", "method", "scope"))]
    assert len(fields) > 35
    outcome = {}
    for path in fields:
        forged = _forged(cert_path, _set(list(path), FORGED))
        valid, text = _shown(forged, paper_data, paper, report="proofs" not in path)
        outcome[path] = valid
        assert FORGED not in text and "Zq7" not in text, path
    # what decides a claim is refused when forged; what is only a record of the search is not printed
    for path in [("problem",), ("problem_hash",), ("box", "names", 0),
                 ("controllers", "smc", "method"), ("controllers", "smc_seo", "proofs", 0, "method"),
                 ("controllers", "smc_seo", "proofs", 0, "lift", "basis", 0),
                 ("controllers", "smc_seo", "proofs", 0, "lift", "coefficients", 0, 0)]:
        assert outcome[path] is None, path  # malformed (exit 2)
    for path in [("controllers", "smc_seo", "scope"), ("controllers", "smc", "scope"),
                 ("controllers", "smc", "why_no_rate"),
                 ("controllers", "smc_seo", "proofs", 0, "solver", "status"),
                 ("controllers", "smc_seo", "proofs", 0, "remainder", "kind")]:
        assert outcome[path] is False, path  # INVALID
    for path in [("controllers", "smc_seo", "why_no_rate"), ("controllers", "smc_de", "why_no_rate"),
                 ("controllers", "smc_seo", "unit_circle_mode"), ("controllers", "smc_seo", "argument"),
                 ("controllers", "smc_seo", "proofs", 0, "claim"), ("versions", "numpy")]:
        assert outcome[path] is True, path  # never read for what is printed


def _seo_statement(res) -> str:
    return {law.label: law.statement for law in res.laws}["smc_seo"]


def test_forged_why_no_rate_is_replaced_by_the_checkers_reason(cert_path, paper_data):
    """The observer law is unstable at a box corner (radius 1.52): a reassuring why_no_rate is not printed, the
    reason is the checker's, from the radii it recomputes on the problem's plant."""
    from studio.certificate import check as check_certificate

    res = check_certificate(_forged(cert_path, _set(["controllers", "smc_seo", "why_no_rate"], FORGED)),
                            problem=paper_data)
    assert res.valid, res.summary()
    s = _seo_statement(res)
    assert FORGED not in res.summary()
    assert "not certified on the whole box (a plant of the box is unstable with this law)" in s
    assert {law.label: law.reason for law in res.laws}["smc_seo"] == (
        "unstable at m_c = 200, m_w = 30, c_c = 9000, c_w = 22000, d_c = 1200: spectral radius 1.5215 (motion "
        "relative to the z = 1 line)")


@pytest.mark.parametrize("case", ["physical removed", "grid above the limit", "node radius", "worst point",
                                  "worst radius", "nominal radius", "physical removed, no rebuild"])
def test_forged_radii_are_refused(cert_path, paper_data, tmp_path, capsys, case):
    """The radii the reason is worded from: removed, or a grid the checker cannot recompute, or any of its
    numbers forged (digest recomputed), with a reassuring why_no_rate: INVALID (exit 1), the sentence never
    printed. Without the problem file (--no-rebuild) the reason is not worded at all."""
    from studio.certificate import check as check_certificate
    from studio.cli import main

    def edit(d):
        e = d["controllers"]["smc_seo" if case != "node radius" else "smc_de"]
        e["why_no_rate"] = FORGED
        ph = e["physical"]
        if case.startswith("physical removed"):
            del e["physical"]
        elif case == "grid above the limit":
            ph["grid"] = 6  # 6^5 = 7776 points > 4096
        elif case == "node radius":
            e["nodes"]["max_spectral_radius"] = 0.95
        elif case == "worst point":
            ph["at"] = dict(zip(d["box"]["names"], d["box"]["nominal"]))
        elif case == "worst radius":
            ph["max_spectral_radius"] = 0.99
        else:
            ph["nominal_radius"] = 1.2

    data = _forged(cert_path, edit)
    path = _write(tmp_path, data)
    if case.endswith("no rebuild"):
        assert main(["check", str(path), "--no-rebuild"]) == 0
        out = capsys.readouterr()
        assert FORGED not in out.out + out.err
        assert "smc_seo: not certified on the whole box (the reason needs the problem file)" in out.out
        assert "why: the reason is derived only against the problem file" in out.out
        assert "try: check the certificate against its problem file" in out.out
        return
    res = check_certificate(data, problem=paper_data)
    assert not res.valid
    want = {"physical removed": "states no physical spectral radii", "grid above the limit": "6^5 points",
            "node radius": "the stated largest spectral radius at the cover's nodes, 0.95, is not the one "
                           "recomputed at the 32 nodes",
            "worst point": "the spectral radius at the stated worst point is",
            "worst radius": "is not the one recomputed from the problem's plant (1.5215422",
            "nominal radius": "the stated spectral radius at the nominal point, 1.2, is not"}[case]
    label = "smc_de" if case == "node radius" else "smc_seo"
    assert want in _whats(res, label), _whats(res)
    assert {law.label: law.status for law in res.laws}[label] == "failed"
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr()
    assert out.out.startswith("INVALID") and FORGED not in out.out + out.err


def test_node_radius_is_the_checkers(cert_path, paper_data):
    """The estimator law's reason names a non-physical node of the phi-box: its radius is recomputed at the
    nodes of the entry's cover (equal to the stated one), the corners' radius on the problem's plant."""
    from studio.certificate import check as check_certificate

    data = _data(cert_path)
    e = data["controllers"]["smc_de"]
    res = check_certificate(data, problem=paper_data)
    s = {law.label: law.reason for law in res.laws}["smc_de"]
    assert "is no physical plant" in s
    assert e["nodes"]["max_spectral_radius"] - 1e-4 <= _number_after(s, "spectral radius") <= \
        e["nodes"]["max_spectral_radius"]  # rounded down
    assert e["physical"]["max_spectral_radius"] <= _number_after(s, "reach only") <= \
        e["physical"]["max_spectral_radius"] + 1e-4


def test_malformed_messages_do_not_echo_text(cert_path, tmp_path, capsys):
    """A string where a number belongs is refused (exit 2) by its kind and length, not quoted."""
    from studio.cli import main

    path = _write(tmp_path, _forged(cert_path, _set(["controllers", "smc", "rate"], FORGED)))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "controllers.smc.rate must be a number or null, found a string of" in err and FORGED not in err
    data = _data(cert_path)
    data["digest"] = FORGED  # not restamped
    assert main(["check", str(_write(tmp_path, data))]) == 2
    err = capsys.readouterr().err
    assert "digest must be" in err and FORGED not in err


def test_reason_forms_are_worded_from_the_radii():
    """The reason forms, from eigenvalues computed by the checker (here given directly; radii exact in binary,
    stated rounded in the safe direction): the nominal point unstable, a point of the box unstable or on the
    unit circle (then the first such grid point, whatever the last bits of the equal radii), the nominal point
    on the unit circle, a non-physical node, and every point stable without a proof of the whole box."""
    from studio.certificate.claims import _why_not_whole
    from studio.certificate.recheck import Radii as _Radii

    pts = tuple(np.array([a, b]) for a in (1.0, 2.0) for b in (3.0, 4.0))

    def radii(per_point, nominal, unit=()):  # unit: the proven z = 1 eigenvalue at every point
        return _Radii(2, pts, tuple(np.array([*unit, r, 0.5]) for r in per_point), np.array([*unit, nominal, 0.1]),
                      ("a", "b"))

    stable = [0.875, 0.75, 0.625, 0.5]
    assert _why_not_whole(None, radii([0.875, 1.625, 0.875, 0.875], 1.25), 0, None) == \
        "unstable already at the nominal point: spectral radius 1.25"
    assert _why_not_whole(None, radii([0.875, 1.625, 0.875, 0.875], 0.5), 0, None) == \
        "unstable at a = 1, b = 4: spectral radius 1.625"
    for ties in ([0.875, 1.0 - 1e-15, 1.0 + 1e-15, 0.875], [0.875, 1.0 + 1e-15, 1.0 - 1e-15, 0.875]):
        assert _why_not_whole(None, radii(ties, 0.5), 0, None) == \
            "not strictly stable at a = 1, b = 4: spectral radius 1 (eigenvalue on the unit circle)"
    assert _why_not_whole(None, radii([0.875, 1.625, 0.875, 0.875], 0.5, unit=(1.0,)), 1, None) == \
        "unstable at a = 1, b = 4: spectral radius 1.625 (motion relative to the z = 1 line)"
    assert _why_not_whole(None, radii(stable, 1.0 - 1e-14), 0, None) == \
        "not strictly stable already at the nominal point: spectral radius 1 (eigenvalue on the unit circle)"
    assert _why_not_whole(None, radii(stable, 0.5), 0, 1.25) == (
        "a node of the cover's phi-box, the interval hull of the box in the lifted ratios, has spectral radius "
        "1.25 but is no physical plant: the box corners reach only 0.875")
    assert _why_not_whole(None, radii(stable, 0.5), 0, None) == (
        "the box corners reach at most spectral radius 0.875 and the nominal point 0.5, yet the LMI with the "
        "cover's remainder bound does not hold on its nodes")
    assert _why_not_whole(None, None, 0, None) == "the reason is derived only against the problem file"


def test_known_laws_are_the_problem_modules():
    from studio.certificate import KINDS
    from studio.problem import CONTROLLER_KINDS

    assert tuple(KINDS) == tuple(CONTROLLER_KINDS)



# ------------------------------------------------------------------------------------------ malformed


def _set(path_keys, value):
    def edit(d):
        node = d
        for k in path_keys[:-1]:
            node = node[k]
        node[path_keys[-1]] = value
    return edit


MALFORMED = [
    # (id, edit, message pattern)
    ("string rate", _set(["controllers", "smc", "rate"], "0.99"), r"controllers\.smc\.rate must be a number"),
    ("boolean gamma", _set(["controllers", "smc", "gamma"], True), r"controllers\.smc\.gamma must be a number"),
    ("string in a matrix", _set(["controllers", "smc", "proofs", 0, "P", 0, 0], ["a", 1, 2, 3]),
     r"proofs\[0\]\.P\[0\] must be a numeric array"),
    ("ragged matrix", _set(["controllers", "smc", "proofs", 0, "closed_loop", 0, 0], [1.0]),
     r"proofs\[0\]\.closed_loop must be a rectangular numeric array"),
    ("proofs as an object", _set(["controllers", "smc", "proofs"], {"0": {}}),
     r"controllers\.smc\.proofs must be a list"),
    ("controllers as a list", _set(["controllers"], [1, 2]), r"controllers must be an object"),
    ("lift missing", lambda d: _first_proof(d).pop("lift"), r"proofs\[0\]\.lift is missing"),
    ("wrong shape", _set(["controllers", "smc", "proofs", 0, "lift", "X0"], [[0.0, 1.0]]),
     r"lift\.X0 has shape \(1, 2\), expected \(5, 5\)"),
    ("strict as a string", _set(["controllers", "smc", "strict"], "yes"), r"controllers\.smc\.strict must be true"),
    ("box without nominal", lambda d: d["box"].pop("nominal"), r"box\.nominal is missing"),
    ("negative proof rate", _set(["controllers", "smc", "proofs", 0, "rate"], -0.5), r"rate must be a positive"),
]


@pytest.mark.parametrize("case", MALFORMED, ids=[c[0] for c in MALFORMED])
def test_malformed_certificate_is_a_certificate_error(cert_path, tmp_path, capsys, case):
    from studio.cli import main

    _, edit, pattern = case
    data = _forged(cert_path, edit)
    with pytest.raises(CertificateError, match=pattern):
        validate(data)
    with pytest.raises(CertificateError, match=pattern):
        check(data)
    assert main(["check", str(_write(tmp_path, data))]) == 2
    err = capsys.readouterr().err
    assert err.startswith("studio check: error: malformed certificate") and "Traceback" not in err


def test_nan_in_a_certificate(cert_path, tmp_path, capsys):
    from studio.cli import main

    data = _data(cert_path)
    text = json.dumps(data).replace(json.dumps(_first_proof(data)["rate"]), "NaN", 1)
    path = tmp_path / "nan.json"
    path.write_text(text)
    with pytest.raises(CertificateError, match="constant NaN"):
        check(path)
    assert main(["check", str(path)]) == 2
    assert "NaN" in capsys.readouterr().err
    data["controllers"]["smc"]["proofs"][0]["rate"] = float("nan")  # in memory
    with pytest.raises(CertificateError, match=r"proofs\[0\]\.rate must be a finite number"):
        check(data)


@pytest.mark.parametrize("kind", ["directory", "binary", "truncated", "not an object", "missing"])
def test_unreadable_certificate_file(cert_path, tmp_path, capsys, kind):
    from studio.cli import main

    path = tmp_path / "c.json"
    if kind == "directory":
        path.mkdir()
        pattern = "is a directory"
    elif kind == "binary":
        path.write_bytes(bytes(range(256)) * 4)
        pattern = "binary file"
    elif kind == "truncated":
        path.write_text(Path(cert_path).read_text()[:5000])
        pattern = "not valid JSON"
    elif kind == "not an object":
        path.write_text("[1, 2]")
        pattern = "is not a studio-certificate/2 certificate"
    else:
        pattern = "does not exist"
    with pytest.raises(CertificateError, match=pattern):
        check(path)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert re.search(pattern, err) and "Traceback" not in err


def test_not_a_certificate(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    with pytest.raises(CertificateError, match="not a"):
        load(bad)


# ------------------------------------------------------------------------------------------ report


def test_certificate_summary_embeds_only_what_checks_against_the_run(cert_path, tmp_path, paper):
    from studio import pipeline
    from studio.problem import load_problem

    problem, sp, _ = paper
    ok = pipeline.certificate_summary(problem, sp, cert_path)
    assert ok["valid"] and ok["verdict"].startswith("VALID")
    data = _data(cert_path)
    for kind, c in ok["controllers"].items():
        assert c["rate"] == data["controllers"][kind]["rate"] and c["statement"].startswith(f"{kind}: ")
    # forged (digest recomputed)
    forged = _write(tmp_path, _forged(cert_path, _set(["controllers", "smc_seo", "gamma"], 1.0)), "forged.json")
    s = pipeline.certificate_summary(problem, sp, forged)
    assert not s["valid"] and "gamma 1 is not proven" in s["reason"] and "controllers" not in s
    # foreign: checked against another problem file than the one it was issued for
    other = load_problem(ROOT / "problems" / "quarter_car_matrices.toml")
    s = pipeline.certificate_summary(other, pipeline.plant_of(other), cert_path)
    assert not s["valid"] and "foreign: the certificate was issued for the problem 'quarter_car_paper'" in s["reason"]
    # stale: the run's problem file changed after the certificate was issued
    copy_ = _problem_copy(tmp_path, name="paper.toml")
    stale_cert = _write(tmp_path, _forged(cert_path, _set(["problem_file"], str(copy_))), "stale.json")
    copy_.write_text(copy_.read_text() + "\n# a later edit\n")
    run_problem = load_problem(copy_)
    s = pipeline.certificate_summary(run_problem, pipeline.plant_of(run_problem), stale_cert)
    assert not s["valid"] and "stale: the problem file" in s["reason"]
    # unreadable
    s = pipeline.certificate_summary(problem, sp, tmp_path / "none.json")
    assert not s["valid"] and "does not exist" in s["reason"]


# ------------------------------------------------------------------------------------------ solver-free


def test_checker_never_imports_cvxpy(cert_path):
    code = (
        "import sys; from studio.pipeline import check; r = check(sys.argv[1], rebuild=True); "
        "assert r.valid, r.summary(); assert 'cvxpy' not in sys.modules, 'cvxpy imported'; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code, str(cert_path)], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_cli_check_exit_codes(cert_path, tmp_path, capsys):
    from studio.cli import main

    assert main(["check", str(cert_path)]) == 0
    assert capsys.readouterr().out.startswith("VALID: every claim of 3 laws")
    data = _data(cert_path)
    _first_proof(data)["P"][0][0][0] *= 1.5
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["check", str(bad), "--no-rebuild"]) == 1
    assert "eigenvalue" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------ --synthesize


def test_synthesize_writes_three_designs_side_by_side(synth_path):
    data = load(synth_path)
    designs = data["controllers"]["smc"]["designs"]
    assert {"hand_picked", "pole_placement", "synthesised", "summary"} <= set(designs)
    for name in ("hand_picked", "pole_placement", "synthesised"):
        d = designs[name]
        assert {"strict", "rate", "gamma", "controller", "proofs"} <= set(d)
        assert {"S", "Phi", "L"} <= set(d["controller"])
        assert designs["summary"][name]["S"] == d["controller"]["S"]
    hand, syn = designs["hand_picked"], designs["synthesised"]
    assert hand["controller"]["Phi"] == [[0.0]]
    assert syn["strict"] and syn["rate"] < hand["rate"] < 1.0 and syn["gamma"] >= hand["gamma"]
    assert syn["design"]["synthesis"]["lmi"] and all(r["status"] for r in syn["design"]["synthesis"]["lmi"])
    res = check(synth_path, rebuild=True)
    assert res.valid, res.summary()
    assert any(c.startswith("smc/synthesised") for c in res.checked)
    laws = {law.label: law for law in res.laws}
    assert "1 law (smc) and 3 compared designs" in res.verdict
    s = laws["smc/synthesised"].statement
    assert syn["rate"] <= _number_after(s, "decay <=") <= syn["rate"] + 1e-5
    # second way: the synthesised loop, rebuilt from the certificate, on a dense grid of the physical box
    from studio.box import Box
    from studio.pipeline import plant_of
    from studio.problem import load_problem
    from studio.smc import Controller

    c = syn["controller"]
    K = Controller(kind="smc", Ak=np.zeros((0, 0)), Bk=np.zeros((0, 2)), Ck=np.zeros((1, 0)),
                   Dk=np.array(c["Dk"]), Ts=data["ts"], S=np.array(c["S"]), Phi=np.array(c["Phi"]))
    sp, box = plant_of(load_problem(PROBLEM)), Box.from_dict(data["box"])
    worst = max(_radius(sp, data["ts"], K, box.params(th), drop_unit=False)
                for th in itertools.product(*[np.linspace(lo, hi, 5) for lo, hi in zip(box.lo, box.hi)]))
    assert worst < syn["rate"]


def test_tampered_compared_design_fails(synth_path):
    def edit(d):
        syn = d["controllers"]["smc"]["designs"]["synthesised"]
        syn["rate"] = syn["rate"] - 0.01

    res = check(_forged(synth_path, edit), rebuild=False)
    assert not res.valid and any(f.controller == "smc/synthesised" for f in res.failures)


def test_forged_design_summary_and_pole_placement_fail(synth_path):
    def summary(d):
        d["controllers"]["smc"]["designs"]["summary"]["hand_picked"]["gamma"] = 2.0

    res = check(_forged(synth_path, summary), rebuild=False)
    assert not res.valid and "the design summary states gamma = 2.0" in _whats(res, "smc/hand_picked")

    def pole_placement(d):
        designs = d["controllers"]["smc"]["designs"]
        designs["pole_placement"] = copy.deepcopy(designs["synthesised"])  # the better design, relabelled
        designs["summary"]["pole_placement"] = copy.deepcopy(designs["summary"]["synthesised"])

    res = check(_forged(synth_path, pole_placement), rebuild=False)
    assert not res.valid and "the pole-placement design is not the entry's controller" in _whats(
        res, "smc/pole_placement")


@pytest.mark.parametrize("name", ["quarter_car_matrices", "quarter_car_identified"])
def test_certificates_of_other_problems_check(tmp_path, name):
    """An expression-matrix plant and a design identified from a record: the direct and estimator laws."""
    from studio.pipeline import certify as certify_problem
    from studio.problem import load_problem

    problem = load_problem(ROOT / "problems" / f"{name}.toml")
    path = certify_problem(problem, kinds=["smc", "smc_de"], find_gamma=False).to_json(tmp_path / "certificate.json")
    res = check(path)
    assert res.valid and res.rebuilt, res.summary()
    data = load(path)
    for law in res.laws:
        e = data["controllers"][law.label]
        assert law.status == ("strict" if e["strict"] else "none")
        assert "parameter margin not searched" in law.statement
        if e["strict"]:
            assert e["rate"] <= _number_after(law.statement, "decay <=") <= e["rate"] + 1e-5
    assert "the problem also designs smc_seo, which this certificate does not cover" in res.verdict


@pytest.fixture(scope="module")
def rig_design_cert():
    """A certificate of a rig problem whose laws are the certified design of `studio run` (not the problem
    file's pole placement): laws on another surface (radius 0.5) and with Φ = 0.3, built the way the problem's
    laws are built, certified without the γ search (the design's choice over the box is not what is tested)."""
    import dataclasses
    from types import MappingProxyType

    from studio import pipeline
    from studio.problem import load_problem
    from studio.smc import build_controller, design_surface

    problem = load_problem(ROOT / "problems" / "quarter_car_rig.toml")
    assert pipeline.uses_certified_design(problem)
    sp = pipeline.plant_of(problem)
    model, _ = pipeline.plants_of(problem, sp)
    given = pipeline.design_of(problem, model)
    surface = design_surface(given.canonical, radius=0.5)
    laws = {kind: build_controller(kind, given.canonical, surface, np.array([[0.3]]), Ts=problem.ts,
                                   **({"leak": 0.999} if kind == "smc_de" else {}))
            for kind in ("smc", "smc_de")}
    design = dataclasses.replace(given, surface=surface, controllers=MappingProxyType(laws),
                                 choices=MappingProxyType({k: {"name": "test"} for k in laws}))
    cert = pipeline.certify(problem, design=design, find_gamma=False, workers=1)
    return problem, given, cert


def test_certified_design_of_a_rig_problem_checks_against_the_problem(rig_design_cert):
    """`studio check` of a rig problem's certificate rebuilds each law from the problem's model and the stored
    S, Φ, L (and the estimator's leak): valid, though the laws are not the file's pole placement; a law whose
    stored S does not make its matrices (or a forged Φ) is refused."""
    problem, given, cert = rig_design_cert
    e = cert.document()["controllers"]["smc"]
    assert e["design"]["name"] == "certified"
    assert not np.allclose(e["controller"]["Dk"], given.controllers["smc"].Dk)  # not the file's design
    res = check(cert, problem=problem)
    assert res.valid, res.summary()
    assert sum("built from the problem's model and the certificate's S, Phi, L" in c for c in res.checked) == 2
    for field, value in (("S", [[8.0, 0.04]]), ("Phi", [[0.2]])):
        forged = cert.document()
        forged["controllers"]["smc_de"]["controller"][field] = value
        res = check(issue(forged), problem=problem)
        assert not res.valid
        assert any(f.controller == "smc_de" and "is not the problem's law smc_de with the certificate's" in f.what
                   for f in res.failures), res.summary()
