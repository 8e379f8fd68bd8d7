"""The claims of a certificate re-derived from the proofs that hold, and their words (step 5 of
:mod:`studio.certificate`), and :func:`check`, which runs the whole re-verification.

Per law one :class:`LawResult`: one plain sentence of what is proven (``statement``), why nothing holds on the
whole box where that is so (``reason``, with the radii the checker computed on the problem's plant), and what to
try (``next_step``: the option of ``studio certify`` and its value, or the problem file's section). Numbers are
stated with one rounding, :func:`round_up` for upper bounds (decay rates) and :func:`round_down` for lower bounds
(margins γ, radii of instability), which the progress lines of ``studio certify`` use too. No word of the
certificate file is ever printed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CertificateError, StudioError
from ..invariance import relative_scope
from .document import (
    SCOPE_FULL,
    SCOPE_RELATIVE,
    UNIT_TOL,
    Certificate,
    ControllerData,
    Entry,
    box_dict,
    digest,
    load,
    parse_box,
    reaches_unit_circle,
    value_kind,
)
from .recheck import (
    Failure,
    ProblemData,
    Radii,
    check_proof,
    deflated_directions,
    derive_radii,
    dropped_unit,
    node_radius,
    rebuild_context,
    same_controller,
)


@dataclass(frozen=True)
class LawResult:
    """What one controller entry proves, re-derived from its proofs (one line of :meth:`CheckResult.summary`).

    ``status``: ``"strict"`` (whole box, full state, rate < 1), ``"relative"`` (whole box, relative to the
    invariant z = 1 line, rate < 1), ``"stable"`` (whole box at rate 1 only), ``"scaled"`` (only a box
    scaled by γ < 1), ``"none"`` (nothing proven), ``"failed"`` (a claim does not hold). ``rate``,
    ``complement_rate`` and ``gamma`` are the entry's numbers (re-derived when the status is not failed);
    ``method`` the proofs' LMI method (None without a proof), ``strict`` the status ``"strict"``, ``deflated``
    whether the proofs deflate z = 1 directions. ``"absent"``: a compared design the certificate does not hold.
    ``statement`` is one plain sentence of what holds, ``reason`` (where nothing holds on the whole box) why,
    with the radii the checker computed, ``next_step`` what to try (the option of ``studio certify`` and its
    value, or the problem file's section), ``design`` the S, Phi, L of a compared design. All hold only the
    checker's own words and numbers (never a text of the certificate): what a report shows of a checked
    certificate is this value.
    """

    label: str
    status: str
    statement: str
    rate: float | None = None
    complement_rate: float | None = None
    gamma: float | None = None
    method: str | None = None
    strict: bool = False
    deflated: bool = False
    reason: str = ""
    next_step: str = ""
    design: str = ""

    def lines(self) -> list[str]:
        """The statement, then (indented) the reason, the design data and what to try, where there are any."""
        out = [self.statement]
        out += [f"  why: {self.reason}"] if self.reason else []
        out += [f"  design: {self.design}"] if self.design else []
        out += [f"  try: {self.next_step}"] if self.next_step else []
        return out


@dataclass(frozen=True)
class CheckResult:
    """Outcome of :func:`check`: ``valid`` iff no failure.

    ``verdict`` is one line saying what was checked and what holds; ``laws`` one :class:`LawResult` per
    controller entry (and per compared design); ``checked`` lists what was verified; ``rebuilt`` is True
    when the plant, box and controllers were re-derived from the problem file.
    """

    valid: bool
    failures: tuple = ()
    checked: tuple = ()
    rebuilt: bool = False
    laws: tuple = ()
    verdict: str = ""
    problem_file: str | None = None

    def summary(self) -> str:
        lines = [self.verdict or ("VALID" if self.valid else "INVALID")]
        lines += ["  " + line for law in self.laws for line in law.lines()]
        lines += ["  ok: " + c for c in self.checked]
        lines += ["  FAIL: " + str(f) for f in self.failures]
        return "\n".join(lines)


def _sig(x: float, digits: int, rounding: str) -> str:
    """``x`` to ``digits`` significant digits, rounded up (``ROUND_CEILING``) or down (``ROUND_FLOOR``)."""
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    d = Decimal(x)
    q = d.quantize(Decimal(1).scaleb(d.adjusted() - digits + 1), rounding=rounding)
    return format(q.normalize(), "f")


def round_up(x: float, digits: int = 5) -> str:
    """An upper bound stated safely (decay rates): ``x`` to ``digits`` significant digits, rounded up (exact
    decimal rounding of the binary value). The one rounding of every upper bound printed, by the checker and by
    the progress lines of ``studio certify`` alike."""
    return _sig(x, digits, ROUND_CEILING)


def round_down(x: float, digits: int = 4) -> str:
    """A lower bound stated safely (margins γ, radii of instability): rounded down (see :func:`round_up`)."""
    return _sig(x, digits, ROUND_FLOOR)


def point_text(at: Mapping) -> str:
    return ", ".join(f"{k} = {v:.6g}" for k, v in at.items())


def _radius_words(rho: float) -> tuple[str, str]:
    """``(word, radius)``: "unstable" above 1, "not strictly stable" for a radius 1 (an eigenvalue on the unit
    circle, within :data:`UNIT_TOL`)."""
    if rho > 1.0 + UNIT_TOL:
        return "unstable", f"spectral radius {round_down(rho, 5)}"
    return "not strictly stable", "spectral radius 1 (eigenvalue on the unit circle)"


REASONS = ("no problem", "nominal", "nominal-unit", "point", "point-unit", "node", "budget")
"""The kinds of reason why nothing holds on the whole box (:func:`_reason`): not derived (no problem file), the
nominal point or a point of the box unstable (or, ``-unit``, with an eigenvalue on the unit circle), a
non-physical node of the cover, the LMI with the remainder bound not feasible although every point is stable
(the cover's node budget)."""


def _reason(radii: Radii | None, k: int, node: float | None) -> tuple[str, str]:
    """``(kind, reason)``: why nothing holds on the whole box (kind of :data:`REASONS`), in the checker's own words
    and numbers (:class:`Radii`, computed on the problem's plant; ``k`` z = 1 eigenvalues left out, one per
    direction the proofs deflate); the entry's own text (``why_no_rate``) is never used."""
    if radii is None:
        return "no problem", "the reason is derived only against the problem file"
    rel = ("" if not k else " (motion relative to the z = 1 line)" if k == 1 else
           f" (motion relative to the invariant z = 1 subspace, {k} directions)")
    worst, at = radii.worst(k)
    nominal = radii.at_nominal(k)
    # unstable (clearly above 1) outranks the unit circle; a radius 1 at the nominal point is structural, so the
    # nominal sentence outranks a grid point that reaches 1 only to rounding (reaches_unit_circle: UNIT_TOL)
    if nominal > 1.0 + UNIT_TOL:
        word, radius = _radius_words(nominal)
        return "nominal", f"{word} already at the nominal point: {radius}{rel}"
    if worst > 1.0 + UNIT_TOL:
        word, radius = _radius_words(worst)
        return "point", f"{word} at {point_text(at)}: {radius}{rel}"
    if reaches_unit_circle(nominal):
        word, radius = _radius_words(nominal)
        return "nominal-unit", f"{word} already at the nominal point: {radius}{rel}"
    if reaches_unit_circle(worst):
        word, radius = _radius_words(worst)
        return "point-unit", f"{word} at {point_text(at)}: {radius}{rel}"
    grid = "the box corners reach" if radii.grid == 2 else f"the {radii.grid}-point grid of the box reaches"
    if node is not None and node >= 1.0:
        return "node", (f"a node of the cover's phi-box, the interval hull of the box in the lifted ratios, has "
                        f"spectral radius {round_down(node, 5)}{rel} but is no physical plant: {grid} only "
                        f"{round_up(worst)}")
    return "budget", (f"{grid} at most spectral radius {round_up(worst)}{rel} and the nominal point "
                      f"{round_up(nominal)}, yet the LMI with the cover's remainder bound does not hold on its nodes")


def _why_not_whole(e: Entry | None, radii: Radii | None, k: int, node: float | None) -> str:
    """The reason of :func:`_reason`, without its kind."""
    return _reason(radii, k, node)[1]


def _node_count(e: Entry) -> int | None:
    """The number of nodes of the entry's cover (the product of its stated grid counts), or None."""
    raw = e.raw.get("nodes")
    counts = raw.get("counts") if isinstance(raw, Mapping) else None
    if isinstance(counts, list) and counts and all(isinstance(c, int) and not isinstance(c, bool) and c >= 1
                                                   for c in counts):
        return math.prod(counts)
    return None


def _next_step(e: Entry, status: str, kind: str, method: str | None) -> str:
    """What to try next, as the option and its value (``studio certify``) or the problem file's section."""
    searched = "gamma_search" in e.raw
    if status in ("strict", "relative"):
        return "" if e.gamma is not None else ("search the parameter margin: run `studio certify` without "
                                               "--no-gamma")
    if kind == "no problem":
        return "check the certificate against its problem file: `studio check CERTIFICATE` without --no-rebuild"
    margin = "" if searched else "; without --no-gamma `studio certify` also finds the largest scaled box certified"
    shrink = (f"narrow the ranges in [parameters.box] of the problem file (the box scaled by {round_down(e.gamma)} "
              f"is certified)" if e.gamma is not None else "narrow the ranges in [parameters.box] of the problem file")
    redesign = "or compare LMI-synthesised designs with `studio certify --synthesize`"
    if kind.startswith("nominal"):
        return (f"the law itself has no decay margin at the nominal plant: change its design ([controller] of the "
                f"problem file: the poles, the surface) {redesign}")
    if kind.startswith("point"):
        return (f"no proof of a decay margin can exist for this law on this box (a plant of the box has none): "
                f"{shrink}, {redesign}{margin}")
    if method == "qs":
        return ("use a Lyapunov matrix per node of the cover: `studio certify --method pdlf` (less conservative than "
                "--method qs)")
    if kind == "node":
        return (f"the cover over-approximates the box by combinations of the lifted ratios that no plant has, and a "
                f"finer grid does not remove them: {shrink}, {redesign}{margin}")
    nodes = _node_count(e)
    more = 4 * nodes if nodes is not None else 4 * 64
    now = f" (this cover has {nodes} nodes)" if nodes is not None else ""
    return (f"a finer cover: `studio certify --max-nodes {more}`{now}; each node adds one LMI block, so it takes "
            f"longer{margin}")


def _gamma_text(e: Entry) -> str:
    if e.gamma is None:
        return "parameter margin not searched"
    if e.gamma > 1.0:
        return (f"parameter margin gamma >= {round_down(e.gamma)} (the box enlarged by that factor about the nominal "
                f"point is certified too)")
    return "parameter margin gamma >= 1 (no larger box certified)"


_TAIL_RELATIVE = ("for the motion relative to the invariant z = 1 line (no strict margin: the z = 1 mode is shared "
                  "by every plant of the box)")


def _tail_relative(scope: str | None) -> str:
    """The statement's words for a claim relative to the deflated z = 1 directions (``scope`` of the proofs)."""
    if scope is None or scope == SCOPE_RELATIVE:
        return _TAIL_RELATIVE
    return f"for {scope} (no strict margin: the z = 1 modes are shared by every plant of the box)"


_PLAIN = {"no problem": "the reason needs the problem file", "nominal": "the law is unstable at the nominal plant",
          "nominal-unit": "the loop has an eigenvalue on the unit circle already at the nominal plant",
          "point": "a plant of the box is unstable with this law",
          "point-unit": "a plant of the box has a loop eigenvalue on the unit circle with this law",
          "node": "the proof's cover of the box reaches combinations of the parameters that no plant has",
          "budget": "every plant tried is stable, but the proof does not close within the cover's node budget"}
"""The reason kinds of :func:`_reason` in plain words (the first sentence says which; the reason gives numbers)."""


def _statement(e: Entry, status: str, scaled_deflated: bool, scope: str | None = None, kind: str = "") -> str:
    """One plain sentence of what the entry proves (its numbers rounded in the safe direction)."""
    if status == "strict":
        return (f"{e.label}: certified strictly stable on the whole box with decay <= {round_up(e.rate)} per step; "
                f"{_gamma_text(e)}")
    if status == "relative":
        return (f"{e.label}: certified on the whole box {_tail_relative(scope)}, decay <= "
                f"{round_up(e.complement_rate)} per step; {_gamma_text(e)}")
    plain = _PLAIN.get(kind, "")
    if status == "stable":
        tail = f" {_tail_relative(scope)}" if scaled_deflated else ""
        return (f"{e.label}: certified stable on the whole box{tail}, without a decay margin below 1 ({plain}); "
                f"{_gamma_text(e)}")
    if status == "scaled":
        tail = f" for {scope or SCOPE_RELATIVE}" if scaled_deflated else ""
        return (f"{e.label}: not certified on the whole box ({plain}); certified on the box scaled by "
                f"{round_down(e.gamma)} about the nominal point{tail}, i.e. with every parameter range shrunk to "
                f"{round_down(100 * e.gamma, 4)} % of its width")
    search = "no box scaled about the nominal point is certified either" if "gamma_search" in e.raw else \
        "parameter margin not searched"
    return f"{e.label}: not certified on the whole box ({plain}); {search}"


def _design_text(c: ControllerData) -> str:
    """The design data of a compared design, as numbers: ``S``, ``Phi`` and ``L`` (rounded for reading)."""
    S = ", ".join(f"{x:.5g}" for x in c.S.reshape(-1))
    Phi = ", ".join(f"{x:.4g}" for x in c.Phi.reshape(-1))
    L = "" if c.L is None else "; L = [" + ", ".join(f"{x:.4g}" for x in c.L.reshape(-1)) + "]"
    return f"S = [{S}]; Phi = [{Phi}]{L}"


def _headline(e: Entry, good: list, fails: list, done: list) -> tuple[str, bool, str | None]:
    """Re-derive the entry's claims from the proofs that hold; ``(status, deflated, relative scope or None)``."""
    n0 = len(fails)

    def fail(what):
        fails.append(Failure(e.label, None, what))

    whole = [p for p in good if p.gamma == 1.0]
    full = [p for p in whole if not p.deflated and p.rate < 1.0]
    rel = [p for p in whole if p.deflated and p.rate < 1.0]
    deflated = {p.deflated for p in e.proofs}
    if len(deflated) > 1:
        fail("some proofs deflate the z = 1 mode and others do not: the claims have no single scope")
    is_rel = deflated == {True}
    counts = {p.V0.shape[1] for p in e.proofs}
    if len(counts) > 1:
        fail(f"the proofs deflate different numbers of z = 1 directions ({sorted(counts)}): the claims have no "
             f"single scope")
    k = max(counts, default=0)
    scope_rel = None
    if is_rel:
        drives = {deflated_directions(p, e.controller)[2] for p in e.proofs}
        scope_rel = relative_scope(k, per_drive=drives == {True})
    dropped = dropped_unit(e)
    if (dropped > 0) != (e.unit_circle_mode is not None):
        fail(f"the physical spectral radii leave out {dropped} unit eigenvalue(s), which does not agree with the "
             f"stated unit_circle_mode ({'none' if e.unit_circle_mode is None else 'stated'})")
    elif e.proofs and is_rel and dropped != k:
        fail(f"the physical spectral radii leave out {dropped} unit eigenvalue(s), the proofs deflate {k} z = 1 "
             f"direction(s)")
    # strict and rate
    if e.strict and not full:
        fail("'strict' is true but no proof of the full state on the whole box (gamma = 1, nothing deflated) "
             "with rate < 1 holds")
    if not e.strict and full:
        fail(f"'strict' is false although proof {full[0].index} proves the full state on the whole box at rate "
             f"{full[0].rate:.8g}")
    for key, val, backing, what in (("rate", e.rate, full, "of the full state"),
                                    ("complement_rate", e.complement_rate, rel, "relative to the z = 1 line")):
        if val is not None:
            if val >= 1.0:
                fail(f"the stated {key} {val:.8g} is not < 1: no decay margin")
            elif not any(p.rate == val for p in backing):
                have = ", ".join(f"{p.rate:.8g} (proof {p.index})" for p in backing) or "none"
                fail(f"the stated {key} {val:.8g} is not the rate of any proof {what} on the whole box "
                     f"(gamma = 1) that holds; proven: {have}")
        elif backing:
            fail(f"no {key} is stated although proof {backing[0].index} proves rate {backing[0].rate:.8g} "
                 f"{what} on the whole box")
    if e.rate is not None and e.complement_rate is not None:
        fail("both a full-state rate and a complement rate are stated; a z = 1 mode is either deflated or not")
    # gamma
    gammas = [p.gamma for p in good]
    if e.gamma is not None:
        if not gammas:
            fail(f"the stated gamma {e.gamma:.10g} has no proof: no proof of this entry holds")
        elif e.gamma > max(gammas):
            best = max(good, key=lambda p: p.gamma)
            fail(f"the stated gamma {e.gamma:.10g} is not proven: the largest box proven is the box scaled by "
                 f"gamma = {best.gamma:.10g} (proof {best.index})")
        elif e.gamma < max(gammas):
            fail(f"the stated gamma {e.gamma:.10g} understates the proofs (gamma = {max(gammas):.10g} holds)")
    # scope and the unit-circle mode
    if e.proofs:
        want = scope_rel if is_rel else SCOPE_FULL
        if e.scope is not None and e.scope != want:
            fail(f"the stated scope is not the proofs' ({want!r})")
        if is_rel and not e.unit_circle_mode:
            fail("the proofs deflate a z = 1 mode but the entry states no unit_circle_mode")
        if not is_rel and e.unit_circle_mode:
            fail("the entry states a unit_circle_mode but no proof deflates one")
    elif e.scope is not None:
        allowed = ({SCOPE_FULL} if e.unit_circle_mode is None else
                   {relative_scope(max(dropped, 1), per_drive=pd) for pd in (False, True)})
        if e.scope not in allowed:
            fail("the stated scope does not agree with the stated unit_circle_mode")
    # 'no certificate' must be consistent
    if not whole and not e.why_no_rate:
        fail("nothing is proven on the whole box but the entry gives no why_no_rate")
    if full or rel:
        if e.why_no_rate:
            fail("a why_no_rate is given although a rate on the whole box is proven")
        if e.physical is not None and e.physical["max_spectral_radius"] >= 1.0:
            fail(f"the whole box is proven stable, yet the entry states spectral radius "
                 f"{e.physical['max_spectral_radius']:.6g} >= 1 at {e.physical['at']}")
    if e.method is not None and any(p.method != e.method for p in e.proofs):
        fail(f"the stated method {e.method!r} is not the method of every proof")
    if len(fails) > n0 or any(f.controller == e.label for f in fails):
        return "failed", is_rel, scope_rel
    done.append(f"{e.label}: strict, rate, complement_rate, gamma and scope re-derived from {len(good)} proof(s)")
    if full:
        return "strict", False, None
    if rel:
        return "relative", True, scope_rel
    if whole:
        return "stable", is_rel, scope_rel
    if good:
        return "scaled", is_rel, scope_rel
    return "none", is_rel, scope_rel


def _check_entry(doc: Certificate, e: Entry, fails, done, laws, ref, *, design_of_problem=None):
    def fail(what):
        fails.append(Failure(e.label, None, what))

    ctx = rebuild_context(doc, e.kind, e.controller) if ref is not None else None
    good = []
    for pr in e.proofs:
        try:
            ok = check_proof(e.label, pr, e.controller, doc, fails, done, ref, ctx)
        except StudioError as exc:
            if isinstance(exc, CertificateError):
                raise
            raise CertificateError(f"malformed certificate: {pr.path} cannot be re-checked: {exc}") from None
        except (ValueError, TypeError, IndexError, KeyError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise CertificateError(f"malformed certificate: {pr.path} cannot be re-checked "
                                   f"({type(exc).__name__}: {exc}); re-issue it with `studio certify`") from None
        if ok:
            good.append(pr)
    if ref is not None and ref.rebuild is not None:
        c = e.controller
        try:
            K = ref.rebuild(e.kind, c.S, c.Phi, c.L, c.Ak)
        except (StudioError, ValueError, IndexError, np.linalg.LinAlgError) as exc:
            K, why = None, f"{type(exc).__name__}: {exc}" if not isinstance(exc, StudioError) else str(exc)
        diff = same_controller(c, K) if K is not None else f"it cannot be built from the stored S, Phi, L ({why})"
        if diff is not None:
            fail(f"the certified controller is not the problem's law {e.kind} with the certificate's surface S, "
                 f"Phi and L ({diff}): the certificate is about another controller")
        else:
            done.append(f"{e.label}: the certified controller is the problem's law {e.kind} built from the problem's "
                        f"model and the certificate's S, Phi, L (the certified design of studio run; its choice over "
                        f"the box by synthesis and simulation is not re-run here)")
    elif design_of_problem is not None:
        diff = same_controller(e.controller, design_of_problem)
        if diff is not None:
            fail(f"the certified controller is not the problem's design of {e.kind} ({diff}): the certificate is "
                 f"about another controller")
        else:
            done.append(f"{e.label}: the certified controller is the problem's design, re-computed from the "
                        f"problem file")
    radii = derive_radii(e, doc, ref, fail, done) if ref is not None else None
    status, defl, scope = _headline(e, good, fails, done)
    why, kind = "", ""
    if status in ("stable", "scaled", "none"):
        k = e.proofs[0].V0.shape[1] if defl and e.proofs else 0
        if ref is not None and e.physical is None:
            fail("nothing is proven on the whole box with a decay margin, yet the entry states no physical spectral "
                 "radii ('physical'), which the reason needs; re-issue the certificate with `studio certify`")
            status = "failed"
        elif radii is not None:
            worst, _ = radii.worst(k)
            node = (node_radius(e, doc, ref, k, fail) if max(worst, radii.at_nominal(k)) < 1.0 - UNIT_TOL
                    else None)
            kind, why = _reason(radii, k, node)
            if any(f.controller == e.label for f in fails):
                status = "failed"
        else:
            kind, why = _reason(None, k, None)
    methods = {p.method for p in e.proofs}
    method = methods.pop() if len(methods) == 1 else e.method
    if status == "failed":
        statement = f"{e.label}: NOT VERIFIED: " + "; ".join(f.what for f in fails if f.controller == e.label)[:400]
        why, step = "", "re-issue the certificate with `studio certify` (the failures say what does not hold)"
    else:
        statement = _statement(e, status, defl, scope, kind)
        step = _next_step(e, status, kind, method)
    laws.append(LawResult(e.label, status, statement, e.rate, e.complement_rate, e.gamma,
                          method=method if e.proofs else None, strict=status == "strict",
                          deflated=bool(defl and e.proofs), reason=why, next_step=step,
                          design=_design_text(e.controller) if "/" in e.label else ""))
    # compared designs (studio certify --synthesize)
    p, m = e.controller.Dk.shape[1], e.controller.Dk.shape[0]
    for name, d in e.designs.items():
        if d is None:
            what = (f"the paper's hand-picked surface is for plants with p = 2 outputs and m = 1 input, this one has "
                    f"p = {p}, m = {m}" if name == "hand_picked" else "the certificate holds no such design")
            step = "" if name == "hand_picked" else (
                "the synthesis found no design certified on the box: narrow the ranges in [parameters.box] of the "
                "problem file")
            laws.append(LawResult(f"{e.label}/{name}", "absent", f"{e.label}/{name}: no design ({what})",
                                  next_step=step))
        if isinstance(d, Entry):
            if name == "pole_placement":
                diff = same_controller(d.controller, e.controller)
                if diff is not None:
                    fails.append(Failure(d.label, None, f"the pole-placement design is not the entry's controller "
                                                        f"({diff})"))
            _check_entry(doc, d, fails, done, laws, ref)
    if e.summary is not None:
        for name, row in e.summary.items():
            d = e.designs.get(name)
            if not isinstance(d, Entry):
                fails.append(Failure(e.label, None, f"the design summary lists {name!r}, which is no design entry"))
                continue
            for key in ("strict", "rate", "complement_rate", "gamma", "S", "Phi", "L"):
                src = d.controller.raw if key in ("S", "Phi", "L") else d.raw
                have = src.get(key)
                if row.get(key) != have:
                    fails.append(Failure(d.label, None, f"the design summary states {key} = "
                                                        f"{value_kind(row.get(key))}, the design entry "
                                                        f"{value_kind(have)}"))


# ------------------------------------------------------------------------------------------- check


def _same_file(a, b) -> bool:
    try:
        return a is not None and b is not None and Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def _check_problem(doc: Certificate, ref: ProblemData, fails, done) -> None:
    def fail(what):
        fails.append(Failure("certificate", None, what))

    if doc.problem_hash != ref.file_hash:
        if _same_file(doc.problem_file, ref.file) or (doc.problem == ref.name and doc.problem_file is None):
            fail(f"stale: the problem file {ref.file} changed since the certificate was issued (hash "
                 f"{str(doc.problem_hash)[:12]}... in the certificate, {ref.file_hash[:12]}... now); re-run "
                 f"`studio certify` on it")
        else:
            fail(f"foreign: the certificate was issued for the problem {doc.problem!r} (hash "
                 f"{str(doc.problem_hash)[:12]}...), not for {ref.name!r} ({ref.file}, hash {ref.file_hash[:12]}...)")
    else:
        done.append(f"problem file {ref.file}: hash {ref.file_hash[:12]}... matches the certificate")
    if doc.problem != ref.name:
        fail(f"the certificate names the problem {doc.problem!r}, the problem file is {ref.name!r}")
    if doc.ts != float(ref.ts):
        fail(f"the certificate's sampling time {doc.ts:g} s is not the problem's {float(ref.ts):g} s")
    pb = parse_box(ref.box, "the problem's box")
    if pb["names"] != doc.box["names"] or pb["fixed"] != doc.box["fixed"] or not all(
            np.array_equal(pb[k], doc.box[k]) for k in ("lo", "hi", "nominal")):
        fail(f"the certificate's box {box_dict(doc.box)} is not the problem's box {box_dict(pb)}")
    else:
        done.append("the certificate's box is the problem's [parameters.box] (names, bounds, nominal, fixed values)")
    extra = [k for k in doc.entries if k not in ref.controllers]
    if extra:
        fail(f"the certificate certifies {extra}, which the problem does not design (it designs "
             f"{list(ref.controllers)})")


def _count(laws) -> str:
    names = {"strict": "certified strictly", "relative": "relative to z = 1",
             "stable": "stable on the whole box without a rate margin", "scaled": "only on a scaled box",
             "none": "not certified"}
    parts = []
    for st, text in names.items():
        k = sum(1 for law in laws if law.status == st)
        if k:
            parts.append(f"{k} {text}")
    if parts:
        parts[0] = parts[0].replace(" ", " law " if parts[0].split()[0] == "1" else " laws ", 1)
    return ", ".join(parts)


def _verdict(doc, laws, fails, ref, problem_unavailable) -> str:
    top = [law for law in laws if "/" not in law.label]
    designs = sum(1 for law in laws if "/" in law.label and law.status != "absent")
    kinds = ", ".join(law.label for law in top)
    what = f"{len(top)} law{'s' if len(top) != 1 else ''} ({kinds})"
    if designs:
        what += f" and {designs} compared design{'s' if designs != 1 else ''}"
    if fails:
        head = f"INVALID: {len(fails)} failure{'s' if len(fails) != 1 else ''}"
        if problem_unavailable is not None:
            return (f"{head}; {problem_unavailable}; only the stored data could be checked, and no claim may be "
                    f"relied on")
        if ref is None:
            return (f"{head} in the stored data (the plant was NOT re-derived from the problem file); no claim of this "
                    f"certificate may be relied on")
        return f"{head} against the problem file {ref.file}; no claim of this certificate may be relied on"
    counts = _count(top)
    if ref is None:
        return (f"VALID for the stored data only: every claim of {what} re-derived from the proofs the certificate "
                f"holds; the plant was NOT re-derived from the problem file (--no-rebuild), so the verdict is about "
                f"the stored data only, not about the problem; {counts}")
    missing = [k for k in ref.controllers if k not in doc.entries]
    tail = f"; the problem also designs {', '.join(missing)}, which this certificate does not cover" if missing else ""
    return (f"VALID: every claim of {what} re-derived from the proofs and the problem file {ref.file} (hash matches; "
            f"plant lift, closed loop, box and controllers rebuilt from it); {counts}{tail}")


def check(cert: Mapping[str, Any] | Certificate | str | Path, *, problem: ProblemData | None = None,
          problem_unavailable: str | None = None) -> CheckResult:
    """Re-verify a certificate without any solver (module docstring).

    Parameters
    ----------
    cert : dict, Certificate or path
    problem : ProblemData, optional
        The problem the certificate names, derived from its problem file by :func:`studio.pipeline.check`.
        Given, the plant lift, the closed loop (through ``studio.loop.closed_loop_matrix``), the box, the
        sampling time, the controllers and the physical spectral radii are re-derived from it. Without it
        only the stored data are checked, and the verdict says so.
    problem_unavailable : str, optional
        Why the problem could not be used (missing, unreadable problem file): the check then fails with
        this reason, after checking the stored data.

    Returns
    -------
    CheckResult
        ``valid`` False with the failures (controller, proof, node, φ point, eigenvalue) otherwise.

    Raises
    ------
    CertificateError
        The certificate is malformed (wrong type, nesting or shape, a non-finite number), or unreadable.
    """
    if isinstance(cert, Certificate):
        doc = cert
        cert = doc.document()
    else:
        if not isinstance(cert, Mapping):
            cert = load(cert)
        doc = Certificate.parse(cert)
    fails: list[Failure] = []
    done: list[str] = []
    laws: list[LawResult] = []
    if problem_unavailable is not None:
        fails.append(Failure("certificate", None, problem_unavailable))
    if cert.get("digest") != digest(cert):
        fails.append(Failure("certificate", None, "content digest mismatch: the certificate was edited after it was "
                                                  "issued (the digest detects accidental edits only)"))
    if problem is not None:
        _check_problem(doc, problem, fails, done)
    if not doc.entries:
        fails.append(Failure("certificate", None, "the certificate certifies no controller ('controllers' is empty)"
                             + (f"; the problem designs {list(problem.controllers)}" if problem is not None
                                and problem.controllers else "")))
    for kind, e in doc.entries.items():
        K = problem.controllers.get(kind) if problem is not None else None
        _check_entry(doc, e, fails, done, laws, problem, design_of_problem=K)
    verdict = _verdict(doc, laws, fails, problem, problem_unavailable)
    return CheckResult(valid=not fails, failures=tuple(fails), checked=tuple(done), rebuilt=problem is not None,
                       laws=tuple(laws), verdict=verdict, problem_file=problem.file if problem is not None else
                       doc.problem_file)
