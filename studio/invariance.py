"""Exact invariance proofs of the z = 1 directions (docs/methods.md §2.8, step 4 of :mod:`studio.cover`).

Both sides of a certificate prove the same thing with the same code: the cover builder (:mod:`studio.cover`),
when it deflates a unit-circle mode, and the independent checker (:mod:`studio.certificate`), when it re-runs
that argument from the stored data. This module sits below both (NumPy, CasADi and exact rationals; no solver).

A direction ``v = [x0; xc0]`` of the closed loop with plant part ``[x0; u0]`` (``u0 = Ck xc0 + Dk C0 x0``) is an
eigenvector for z = 1 at a plant exactly when ``A_c x0 + B_c u0 = 0`` and ``C x0 = 0`` (then ``e^X [x0; u0] =
[x0; u0]``) and the controller holds ``u0`` at its steady state (``Ak xc0 = xc0``). Two exact arguments:

* on the whole φ-box (:func:`prove_invariance`): each term of the exact affine lift annihilates a small
  rational basis of the plant parts (:func:`rational_basis`);
* on the physical box (:func:`prove_invariance_on_box`): the identity as a rational function of the box
  parameters, with the fixed ones at their decimal values, proven by :func:`rational_identity` (exact
  evaluations on a product grid, the product-grid Schwartz-Zippel lemma).

A ``lift`` argument is a :class:`studio.cover.Lift` (its ``n``, ``m``, ``p``, ``C0`` and exact
``coefficients`` are read); it is not imported here (:class:`ExactLift` names what is read), so that the
module stays below the cover.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from fractions import Fraction
from typing import Protocol

import casadi as ca
import numpy as np

from .box import Box
from .errors import ProblemError
from .plant import SymbolicPlant, refuse_delay
from .symbolic import IntervalUnsupported, degree_bounds, program, rational_eval

__all__ = [
    "rational_identity",
    "unit_circle_subspace",
    "plant_parts",
    "rational_basis",
    "vector_text",
    "directions",
    "controller_residual",
    "offsets_text",
    "relative_scope",
    "prove_invariance",
    "prove_invariance_on_box",
    "physical_points",
    "ExactLift",
]


class ExactLift(Protocol):
    """What the proofs read of a lift (:class:`studio.cover.Lift`): the orders and the exact coefficients of
    ``[vec A_c; vec B_c; vec C]`` in ``[1, φ_1, ..., φ_r]`` (strings of fractions), and ``C0``."""

    n: int
    m: int
    p: int
    C0: np.ndarray
    coefficients: list



def exact_grid(degs: dict, box: Box, *, max_points: int) -> tuple[np.ndarray, list | None, str]:
    """``(nmax, axes, why)``: the per-parameter numerator degree bounds ``nmax`` of the outputs (``degs`` of
    :func:`studio.symbolic.degree_bounds`) and the exact product grid of ``nmax_j + 1`` interior points per
    parameter on which a rational function that vanishes vanishes identically (:func:`rational_identity`);
    ``axes`` None with ``why`` when the grid needs more than ``max_points`` evaluations."""
    d = box.d
    nmax = np.zeros(d, dtype=int)
    for num, _ in degs.values():
        nmax = np.maximum(nmax, num[:d])
    npts = int(np.prod(nmax + 1))
    if npts > max_points:
        return nmax, None, f"degree bound needs {npts} exact evaluations (> {max_points})"
    axes = []
    for j in range(d):
        lo = Fraction(box.lo[j]).limit_denominator(10**6)
        hi = Fraction(box.hi[j]).limit_denominator(10**6)
        if hi == lo:
            hi = lo + 1
        k = int(nmax[j]) + 1
        # interior points (avoids poles at box ends such as a zero mass)
        axes.append([lo + (hi - lo) * Fraction(i + 1, k + 1) for i in range(k)])
    return nmax, axes, ""


def rational_identity(fun: ca.Function, box: Box, *, max_points: int = 20000,
                      fixed: Sequence[Fraction] = ()) -> tuple[bool, str]:
    """Prove ``fun(θ) ≡ 0`` for a rational SX function (exactly, not by sampling).

    Each output is a rational function ``N/D`` whose per-variable degrees are bounded by walking the
    expression graph (:func:`studio.symbolic.degree_bounds`). It is evaluated in exact rational arithmetic
    (:func:`studio.symbolic.rational_eval`) on a
    product grid with ``deg_j(N) + 1`` points per variable inside the box; where no division by zero
    occurs, ``D ≠ 0`` there, so a zero value means ``N = 0``; a polynomial vanishing on such a grid is
    identically zero (the product-grid form of the Schwartz–Zippel lemma). Returns ``(proven, detail)``.

    ``fixed``: exact values of further inputs of ``fun`` after the box parameters (``fun`` then takes
    ``box.d + len(fixed)`` entries). The identity is proven in the box parameters with these held at their
    values: substituting constants does not raise the degree in the other variables.
    """
    fixed = [Fraction(x) for x in fixed]
    try:
        prog = program(fun)
        degs = degree_bounds(prog)
    except IntervalUnsupported as exc:
        return False, f"not a rational expression ({exc})"
    nmax, axes, why = exact_grid(degs, box, max_points=max_points)
    if axes is None:
        return False, why
    npts = int(np.prod(nmax + 1))
    for point in itertools.product(*axes):
        try:
            vals = rational_eval(prog, list(point) + fixed)
        except ZeroDivisionError:
            return False, f"division by zero at the exact grid point {[float(x) for x in point]}"
        bad = [i for i, v in enumerate(vals) if v != 0]
        if bad:
            return False, f"entry {bad[0]} is {float(vals[bad[0]]):.3g} at {[float(x) for x in point]}"
    return True, (
        f"rational identity proven exactly: numerator degrees {nmax.tolist()} per parameter, "
        f"{npts} exact evaluations on a product grid"
    )



def unit_circle_subspace(mats: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis of the common eigenvectors of all ``mats`` for the eigenvalue 1."""
    ncl = mats.shape[1]
    stacked = (mats - np.eye(ncl)[None]).reshape(-1, ncl)
    _, s, Vt = np.linalg.svd(stacked)
    scale = max(1.0, float(np.abs(mats).max()))
    k = int(np.sum(s < tol * scale * math.sqrt(mats.shape[0])))
    return Vt[ncl - k :].T if k else np.zeros((ncl, 0))


def _nice(v: np.ndarray) -> list:
    v = v / v[np.argmax(np.abs(v))]
    out = []
    for x in v:
        f = Fraction(float(x)).limit_denominator(1000)
        out.append(f if abs(float(f) - x) < 1e-9 else None)
    return out


def plant_parts(lift: ExactLift, V: np.ndarray, Ck: np.ndarray, Dk: np.ndarray) -> np.ndarray:
    """``[x0; u0]`` (n + m, k) of closed-loop directions ``V = [x0; xc0]`` (ncl, k), with ``u0 = Ck xc0 + Dk C0 x0``."""
    n = lift.n
    return np.vstack([V[:n], Ck @ V[n:] + Dk @ (lift.C0 @ V[:n])])


def rational_basis(P: np.ndarray, m: int) -> tuple[list | None, str, bool]:
    """A basis of small rational vectors of the column span of ``P`` (plant parts, (n + m, k)).

    k = 1: the vector scaled to a largest entry of 1 (:func:`_nice`). k > 1: the reduced row echelon form of
    ``Pᵀ`` with the pivots sought in the input rows first, so that a direction is the constant offset of one
    drive (``u0 = e_j``) wherever the subspace allows it. Entries are accepted as fractions with denominators
    up to 1000 that match to 1e-9. Returns ``(basis or None, why not, per_drive)``; ``per_drive``: k = m and
    every pivot is an input (one direction per drive).
    """
    nm, k = P.shape
    if k == 1:
        w = _nice(P[:, 0])
        if any(f is None for f in w):
            return None, "the plant part [x0; u0] of the unit-circle direction is not a small rational vector", False
        return [w], "", False
    M = np.array(P, dtype=float).T.copy()
    scale = float(np.abs(M).max())
    pivots: list[int] = []
    for c in list(range(nm - m, nm)) + list(range(nm - m)):
        r = len(pivots)
        if r == k:
            break
        i = r + int(np.argmax(np.abs(M[r:, c])))
        if abs(M[i, c]) <= 1e-8 * scale:
            continue
        M[[r, i]] = M[[i, r]]
        M[r] /= M[r, c]
        for j in range(k):
            if j != r:
                M[j] -= M[j, c] * M[r]
        pivots.append(c)
    if len(pivots) < k:
        return None, f"the plant parts [x0; u0] of the {k} unit-circle directions are not independent", False
    basis = []
    for row in M:
        w = []
        for x in row:
            f = Fraction(float(x)).limit_denominator(1000)
            if abs(float(f) - x) >= 1e-9 * max(1.0, abs(x)):
                return None, (f"the plant parts [x0; u0] of the {k} unit-circle directions have no basis of small "
                              f"rational vectors (reduced row echelon form)"), False
            w.append(f)
        basis.append(w)
    return basis, "", k == m and all(c >= nm - m for c in pivots)


def vector_text(w: Sequence[Fraction]) -> str:
    return "[" + ", ".join(str(f) for f in w) + "]"


def _lift_annihilates(lift: ExactLift, w: list) -> str | None:
    """None if every term of the exact lift annihilates ``w = [x0; u0]`` (``X_k w = 0``, ``C_k x0 = 0``), else where
    it does not."""
    n, m, p = lift.n, lift.m, lift.p
    txt = vector_text(w)
    # exact: X0 w = 0, Xk w = 0, C0 x0 = 0, Ck x0 = 0 with the exact lift coefficients (×Ts irrelevant)
    coeffs = [[Fraction(s) for s in row] for row in lift.coefficients]
    for k in range(len(coeffs[0])):
        col = [row[k] for row in coeffs]
        a = [col[: n * n][j * n : (j + 1) * n] for j in range(n)]  # a[j][i] = A[i, j]
        b = [col[n * n : n * n + n * m][j * n : (j + 1) * n] for j in range(m)]
        c = [col[n * n + n * m :][j * p : (j + 1) * p] for j in range(n)]
        for i in range(n):
            val = sum(a[j][i] * w[j] for j in range(n)) + sum(b[j][i] * w[n + j] for j in range(m))
            if val != 0:
                return f"A_c x0 + B_c u0 != 0 (row {i}, term {k}) for [x0; u0] = {txt}"
        for i in range(p):
            if sum(c[j][i] * w[j] for j in range(n)) != 0:
                return f"C x0 != 0 (row {i}, term {k}) for [x0; u0] = {txt}"
    return None


def directions(lift: ExactLift, V: np.ndarray, Ck: np.ndarray, Dk: np.ndarray) -> tuple[list | None, str, bool]:
    """The rational plant parts of closed-loop directions ``V`` (original coordinates, (ncl,) or (ncl, k)):
    :func:`rational_basis` after checking that no combination of them lies in the controller alone."""
    V = np.asarray(V, dtype=float)
    V = V.reshape(V.shape[0], -1)
    n, k = lift.n, V.shape[1]
    if np.linalg.svd(V[:n], compute_uv=False).min(initial=np.inf) < 1e-9 * np.linalg.norm(V):
        return None, ("the unit-circle direction has no plant part" if k == 1 else
                      f"a combination of the {k} unit-circle directions has no plant part"), False
    return rational_basis(plant_parts(lift, V, Ck, Dk), lift.m)


def controller_residual(lift: ExactLift, V: np.ndarray, Ak: np.ndarray) -> float:
    """``max_j |Ak xc0_j - xc0_j|`` of the controller parts of the directions ``V`` (original coordinates)."""
    V = np.asarray(V, dtype=float)
    Xc = V.reshape(V.shape[0], -1)[lift.n :]
    return float(max(np.linalg.norm(Ak @ x - x) for x in Xc.T)) if Xc.size else 0.0


def offsets_text(per_drive: bool) -> str:
    return "one per drive" if per_drive else "independent"


def relative_scope(k: int, *, per_drive: bool = False) -> str:
    """What a certificate with ``k`` deflated z = 1 directions is about (the ``scope`` of its entry)."""
    if k == 1:
        return "the motion relative to the invariant z = 1 line"
    tail = ", one per drive" if per_drive else ""
    return f"the motion relative to the invariant z = 1 subspace ({k} directions{tail})"


def prove_invariance(lift: ExactLift, V: np.ndarray, Ak: np.ndarray, Ck: np.ndarray,
                     Dk: np.ndarray) -> tuple[bool, str]:
    """Exact argument that span(V) is invariant for every point of the φ-box (module docstring, step 4).

    ``V``: the direction (ncl,) or the k directions (ncl, k), original coordinates.
    """
    W, why, per_drive = directions(lift, V, Ck, Dk)
    if W is None:
        return False, why
    for w in W:
        bad = _lift_annihilates(lift, w)
        if bad is not None:
            return False, bad
    res_c = controller_residual(lift, V, Ak)
    if len(W) == 1:
        return True, (
            f"A_c(phi) x0 + B_c(phi) u0 = 0 and C(phi) x0 = 0 exactly for every phi (each term of the exact affine "
            f"lift annihilates [x0; u0] = {vector_text(W[0])}), so e^(X) [x0; u0] = [x0; u0] on the whole box: the "
            f"invariant zero z = 1 (a constant offset that no sensor sees). The controller holds u0 with zero error "
            f"at the steady state xc0 (residual |Ak xc0 - xc0| = {res_c:.1e}), so v = [x0; xc0] is an eigenvector "
            f"for z = 1 at every parameter point and span(v) is invariant"
        )
    k = len(W)
    return True, (
        f"A_c(phi) x0 + B_c(phi) u0 = 0 and C(phi) x0 = 0 exactly for every phi and each of {k} directions (each term "
        f"of the exact affine lift annihilates every [x0; u0] of {', '.join(vector_text(w) for w in W)}), so "
        f"e^(X) [x0; u0] = [x0; u0] on the whole box for each: the invariant zero z = 1 {k} times ({k} constant "
        f"offsets, {offsets_text(per_drive)}, that no sensor sees). The controller holds each u0 with zero "
        f"error at its steady state xc0 (residual max |Ak xc0 - xc0| = {res_c:.1e}), so the {k} directions "
        f"v = [x0; xc0] are independent eigenvectors for z = 1 at every parameter point, span(V0) is invariant "
        f"and z = 1 is semisimple on it"
    )


def _plant_sx_exact(plant, box: Box):
    """``(θ, A, B, C, values)``: the plant with every parameter a symbol, θ = [box parameters, fixed parameters],
    and the exact values of the fixed ones: the decimals of the problem file (the shortest decimal that reads
    back as the double, e.g. ``a_f = 11/10``), not the doubles that :func:`_plant_sx` folds into the graph."""
    refuse_delay(plant, "the box certificate")
    syms = {name: ca.SX.sym(name) for name in box.names}
    fixed = []
    for name in plant.param_names:
        if name not in box.names:
            if name not in box.fixed:
                raise ProblemError(f"parameter {name!r} is neither in the box nor fixed; give it a value")
            fixed.append(name)
    syms.update({name: ca.SX.sym(name) for name in fixed})
    theta = ca.vertcat(*[syms[name] for name in plant.param_names])
    th = ca.vertcat(*[syms[name] for name in (*box.names, *fixed)])
    values = [Fraction(repr(float(box.fixed[name]))) for name in fixed]
    return th, plant.A_fun(theta), plant.B_fun(theta), plant.C_fun(theta), values


def _box_identity(plant, box: Box, w: list, n: int) -> tuple[bool, str]:
    """Prove ``A_c(θ) x0 + B_c(θ) u0 ≡ 0`` and ``C(θ) x0 ≡ 0`` over the box for ``w = [x0; u0]`` (exact rationals),
    the fixed parameters at their decimal values (:func:`_plant_sx_exact`, :func:`rational_identity`)."""
    den = math.lcm(*(f.denominator for f in w))
    ints = [int(f * den) for f in w]
    if max(abs(i) for i in ints) >= 2**53:
        return False, f"[x0; u0] = {vector_text(w)} has no exact integer multiple in double precision"
    th, A, B, C, values = _plant_sx_exact(plant, box)
    x, u = ca.DM(ints[:n]), ca.DM(ints[n:])
    res = ca.vertcat(ca.mtimes(A, x) + ca.mtimes(B, u), ca.mtimes(C, x))
    return rational_identity(ca.Function("offset_invariance", [th], [ca.densify(res)]), box, fixed=values)


def prove_invariance_on_box(plant: SymbolicPlant, box: Box, lift: ExactLift, V: np.ndarray, Ak: np.ndarray,
                            Ck: np.ndarray, Dk: np.ndarray) -> tuple[list | None, list, str, bool]:
    """Exact argument that each of the directions ``V`` is invariant at every point of the physical box.

    Unlike :func:`prove_invariance` (every point of the φ-box) this proves ``A_c(θ) x0 + B_c(θ) u0 ≡ 0``,
    ``C(θ) x0 ≡ 0`` as a rational identity in the box parameters with the fixed ones at their decimal values
    (module docstring, step 4). ``V``: (ncl,) or (ncl, k), original coordinates. Returns ``(basis or None,
    [(proven, detail) per basis vector], why no basis, per_drive)``.
    """
    W, why, per_drive = directions(lift, V, Ck, Dk)
    if W is None:
        return None, [], why, False
    return W, [_box_identity(plant, box, w, lift.n) for w in W], "", per_drive




def physical_points(box: Box) -> np.ndarray:
    """Points of the physical box where a common unit-circle eigenspace is sought and checked: the nominal
    point, each parameter alone at its bounds, and the lowest and highest corner."""
    pts = [box.nominal.copy()]
    for j in range(box.d):
        if box.hi[j] > box.lo[j]:
            for x in (box.lo[j], box.hi[j]):
                th = box.nominal.copy()
                th[j] = x
                pts.append(th)
    if box.d > 1:
        pts += [box.lo.copy(), box.hi.copy()]
    return np.array(pts).reshape(len(pts), box.d)

