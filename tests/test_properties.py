"""Property-based tests (hypothesis): problem files, target files and certificates mutated at random.

Whatever the mutation, the package answers with a result or with an error of the StudioError family (never
another exception), and never with a result made from nonsense: a certificate whose headline claims were
improved never checks as valid."""

from __future__ import annotations

import json
import math
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import PROBLEMS
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from studio.certificate import issue
from studio.errors import StudioError
from studio.io.csv import read_csv
from studio.pipeline import check, design_of, plant_of, plants_of
from studio.problem import parse_problem

PAPER = PROBLEMS / "quarter_car_paper.toml"
BASE = tomllib.loads(PAPER.read_text())
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None,
                    derandomize=True)

weird = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _leaves(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, path + (k,))
    else:
        yield path


LEAVES = list(_leaves(BASE))


def _replace(data, path, value):
    node = data
    for k in path[:-1]:
        node = node[k]
    if value is None:
        node.pop(path[-1])
    else:
        node[path[-1]] = value


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(LEAVES), weird), min_size=1, max_size=3))
def test_mutated_problem_gives_a_design_or_a_studio_error(edits):
    data = json.loads(json.dumps(BASE))
    for path, value in edits:
        try:
            _replace(data, path, value)
        except (KeyError, TypeError):
            continue
    try:
        problem = parse_problem(data, path=PAPER)
        sp = plant_of(problem)
        model, _ = plants_of(problem, sp)
        design = design_of(problem, model)
    except StudioError:
        return
    # a result: it is made of finite numbers only
    assert np.isfinite(model.A).all()
    if design is not None:
        for c in design.controllers.values():
            assert all(np.isfinite(getattr(c, k)).all() for k in ("Ak", "Bk", "Ck", "Dk"))


csv_rows = st.lists(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=5)),
                             min_size=0, max_size=4), max_size=80)


@SETTINGS
@given(csv_rows, st.booleans(), st.binary(max_size=40))
def test_random_csv_gives_finite_columns_or_a_studio_error(rows, header_ok, garbage):
    head = "t,body_velocity,body_acceleration" if header_ok else "t,body_velocity"
    text = head + "\n" + "\n".join(",".join(r) for r in rows) + "\n"
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.csv"
        p.write_bytes(text.encode("utf-8", "surrogatepass") + (garbage if len(rows) % 3 == 0 else b""))
        try:
            t, r, ts = read_csv(p, ("body_velocity", "body_acceleration"), ts=0.005)
        except StudioError:
            return
    assert np.isfinite(t).all() and np.isfinite(r).all() and r.shape[1] == 2 and math.isclose(ts, 0.005)


@pytest.fixture(scope="module")
def certificate():
    from studio.pipeline import certify
    from studio.problem import load_problem

    return certify(load_problem(PAPER), kinds=["smc"], find_gamma=False).document()


def _numeric_leaves(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _numeric_leaves(v, path + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d[:6]):
            yield from _numeric_leaves(v, path + (i,))
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        yield path


def test_property_leaves_cover_the_proofs(certificate):
    leaves = list(_numeric_leaves(certificate))
    assert any("proofs" in p for p in leaves) and any(p[-1] == "rate" for p in leaves)


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_mutated_certificate_is_checked_or_refused(certificate, data):
    leaves = list(_numeric_leaves(certificate))
    path = data.draw(st.sampled_from(leaves))
    value = data.draw(st.one_of(st.floats(allow_nan=False, allow_infinity=False, width=32), st.text(max_size=4),
                                st.none()))
    cert = json.loads(json.dumps(certificate))
    node = cert
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    cert = issue({k: v for k, v in cert.items() if k not in ("format", "digest")})  # the digest recomputed
    with tempfile.TemporaryDirectory() as d:
        if not _json_ok(cert):
            return
        p = Path(d) / "certificate.json"
        p.write_text(json.dumps(cert, indent=1))  # as written, whatever the parse would say of it
        try:
            res = check(p)
        except StudioError:
            return
    old = _get(certificate, path)
    if path[-1] in ("rate",) and isinstance(value, float) and value < old:
        assert not res.valid, f"an improved claim {path} = {value} < {old} checked as valid"


@SETTINGS
@given(st.floats(0.0, 0.99999))
def test_improved_headline_rate_never_checks(certificate, factor):
    cert = json.loads(json.dumps(certificate))
    entry = cert["controllers"]["smc"]
    if entry.get("rate") is None:
        pytest.skip("no rate to improve")
    entry["rate"] = entry["rate"] * factor
    cert = issue({k: v for k, v in cert.items() if k not in ("format", "digest")})
    assert not check(cert).valid


def _get(d, path):
    for k in path:
        d = d[k]
    return d


def _json_ok(cert) -> bool:
    try:
        json.dumps(cert, allow_nan=False)
    except ValueError:
        return False
    return True
