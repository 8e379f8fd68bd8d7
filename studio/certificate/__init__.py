"""Stage *certify* (checker side): the certificate value and its re-verification without any solver.

A certificate (JSON) states, per controller, what is proven over the problem's parameter box
(``strict``, ``rate``, ``complement_rate``, ``gamma``, ``unit_circle_mode``, ``scope``) and carries one
*proof* record per claim: the φ-lift of the plant and its box, the grid and cells, the entrywise remainder
bound per cell, the coordinate transform (scaling, deflation basis, Lyapunov coordinates), the closed-loop
and certificate matrices at the nodes, the Lyapunov matrices ``P`` (and slack ``G``), the row/column
multipliers of the remainder, and the solver's evidence (status, timings, versions). With
``studio certify --synthesize`` each controller entry also carries ``designs`` (hand-picked, pole
placement, synthesised), each an entry of the same form with its own proofs.

:func:`check` trusts none of it. It imports NumPy/SciPy only (never cvxpy; the re-derivation from the
problem file uses CasADi through :mod:`studio.plant`, still no solver) and:

1. parses the whole document first (:func:`validate`): every field has the type, nesting and shape the
   format prescribes and every number is finite, else :class:`CertificateError` (exit 2) naming the
   field; nothing below ever sees a malformed value;
2. rebuilds the closed-loop matrices at every node from the stored lift and controller
   (``[[A + B Dk C, B Ck], [Bk C, Ak]]``, ZOH by ``scipy.linalg.expm``), and, against the problem, also
   through ``studio.loop.closed_loop_matrix``; the stored lift must be the one re-derived from the
   problem's plant over the proof's box (same basis, matrices and exact coefficients) and its φ-box
   must contain the re-derived one;
3. recomputes the grid, the certificate matrices, the deflation and the entrywise remainder bound of every
   cell, which may not exceed the stored one; for each of the k deflated z = 1 directions (one per drive on a
   multi-post rig) it re-derives the exact invariance argument (:mod:`studio.invariance`, cover step 4): on the
   whole φ-box through the exact lift, or on the physical box as a rational identity of the problem's plant
   (without the problem file only its floating-point part, and the check says so);
4. re-checks every LMI at the stated rate with the stored Lyapunov matrices and multipliers: the
   multiplier LMI ``λ_min >= tol`` and the side condition ``λ_min >= 0`` of :mod:`studio.lmi.analysis`
   (docs/methods.md §2.1, §2.2, structured remainder) at every node;
5. re-derives every headline claim from the proofs that passed (for every compared design too):

   - a proof is *of the box scaled by γ* only if its parameter box is the problem's box scaled by
     exactly its γ about the nominal point (the scaled box is recomputed here and compared);
   - ``rate`` needs a proof on the whole box (γ = 1) of the full state (nothing deflated) at that rate,
     and ``strict`` is true exactly when there is one with rate < 1; ``complement_rate`` the same with
     the z = 1 directions deflated (every proof the same number k); ``unit_circle_mode`` and ``scope`` must
     say which of the two it is (and, for k > 1, the subspace of k directions);
   - ``gamma`` is the largest γ of the proofs (None only when the margin was not searched);
   - "no certificate" must be consistent: no rate or γ stated without a proof, ``why_no_rate`` present
     exactly when nothing holds on the whole box, and (against the problem) the stated physical spectral
     radii (``physical``: the corners of the box, the nominal point) are recomputed from the plant; where
     nothing holds on the whole box with a decay margin the record is required, a grid of more than
     :data:`PHYSICAL_GRID_MAX` points is refused (a radius the checker cannot recompute is no claim), and the
     stated largest radius at the cover's nodes (``nodes``) is recomputed when the reason speaks of them;
6. against the problem the certificate names (:class:`ProblemData`, built by
   :func:`studio.pipeline.check`): the problem name and file hash, the sampling time, the box and each
   certified controller (it must be the problem's design of that law).

Nothing the checker prints is text of the certificate: the sentence of each law, its reason why nothing holds
on the whole box (an unstable or not strictly stable point of the box, the nominal point, a non-physical node
of the cover, with the radii computed here on the problem's plant, never the entry's ``why_no_rate``), the
verdict and the failures are its own words and numbers; the names it repeats (laws, designs, parameters, the
problem, the LMI method) must be names the format allows, and a string where a number belongs is named by its
kind, never quoted. Without the problem file the reason is not worded (it needs the plant).

The content digest (SHA-256 of the document) is kept as evidence of *accidental* edits, truncation or
corruption: a file that differs from what ``studio certify`` wrote is reported as such. It proves nothing
against a deliberate forgery, since anyone can recompute a plain SHA-256 after editing; the
re-derivation above is the proof, and a forged claim fails it whatever the digest says.

:func:`check` returns a :class:`CheckResult`: per law one sentence of what is proven (with the numbers
of the entry, rounded in the safe direction: decay rates up, margins down), one verdict line, and the
failures (the failing node, its φ point, the LMI and its eigenvalue when an LMI does not hold). Without
the problem (``studio check --no-rebuild``) the verdict says that only the stored data were checked.

The package has one module per job: :mod:`~studio.certificate.document` (the typed records
:class:`Certificate`, :class:`Entry`, :class:`Proof`, :class:`ControllerData`, their strict parse and
``to_json``; load, digest, issue), :mod:`~studio.certificate.recheck` (the NumPy re-checks of steps 2-4 and the
radii of step 5) and :mod:`~studio.certificate.claims` (step 5: the claims, their words, one rounding, and
:func:`check`). The names below are the public interface; ``from studio.certificate import ...`` is the way in.
"""

from __future__ import annotations

from .claims import CheckResult, LawResult, check, round_down, round_up
from .document import (
    BOX_RTOL,
    CHECK_TOL,
    CONTROLLER_RTOL,
    DESIGNS,
    FORMAT,
    KINDS,
    MATRIX_RTOL,
    METHODS,
    PHYSICAL_GRID_MAX,
    RADIUS_RTOL,
    SCOPE_FULL,
    SCOPE_RELATIVE,
    SOLVER_STATUSES,
    UNIT_TOL,
    Certificate,
    ControllerData,
    Entry,
    Proof,
    digest,
    issue,
    load,
    reaches_unit_circle,
    validate,
)
from .recheck import Failure, ProblemData, drop_unit_eigenvalues

__all__ = [
    "FORMAT",
    "Certificate",
    "Entry",
    "Proof",
    "ControllerData",
    "CheckResult",
    "LawResult",
    "Failure",
    "ProblemData",
    "digest",
    "issue",
    "load",
    "validate",
    "check",
    "CHECK_TOL",
    "UNIT_TOL",
    "MATRIX_RTOL",
    "CONTROLLER_RTOL",
    "RADIUS_RTOL",
    "BOX_RTOL",
    "PHYSICAL_GRID_MAX",
    "SCOPE_FULL",
    "SCOPE_RELATIVE",
    "KINDS",
    "DESIGNS",
    "METHODS",
    "SOLVER_STATUSES",
    "drop_unit_eigenvalues",
    "reaches_unit_circle",
    "round_up",
    "round_down",
]
