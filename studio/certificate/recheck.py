"""The NumPy re-checks of a certificate's proofs (steps 2-4 of :mod:`studio.certificate`), without any solver.

Per proof: the set it is about (the box scaled by its γ), the lift against its exact coefficients (and, against
the problem, against the lift re-derived from the plant), the grid and cells, the closed loop rebuilt at every
node, the transform and the deflated z = 1 directions (the exact invariance argument of :mod:`studio.invariance`
re-run), the entrywise remainder bound recomputed, and every multiplier LMI at the stated rate. Per entry: the
physical spectral radii recomputed on the problem's plant (:class:`Radii`) and the largest radius at the nodes
of its cover, and the certified controller against the problem's design. What the proofs then prove is
:mod:`studio.certificate.claims`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg as sla

from ..box import Box, grid_cells
from ..cover import Lift, affine_lift, entry_bounds, remainder_maps
from ..errors import ExpressionError, StudioError
from ..invariance import physical_points, prove_invariance, prove_invariance_on_box, rational_basis
from ..symbolic import interval_eval
from .document import (
    BOX_RTOL,
    CHECK_TOL,
    CONTROLLER_RTOL,
    MATRIX_RTOL,
    PHYSICAL_GRID_MAX,
    RADIUS_RTOL,
    SOLVER_STATUSES,
    UNIT_TOL,
    Certificate,
    ControllerData,
    Entry,
    Proof,
    box_dict,
)

if TYPE_CHECKING:
    from ..smc import Controller


@dataclass(frozen=True)
class Failure:
    """One thing that does not hold."""

    controller: str
    proof: int | None
    what: str
    node: int | None = None
    point: list | None = None
    eigenvalue: float | None = None

    def __str__(self) -> str:
        s = f"[{self.controller}" + (f", proof {self.proof}" if self.proof is not None else "") + f"] {self.what}"
        if self.node is not None:
            s += f" at node {self.node}"
        if self.point is not None:
            s += f" (phi = {np.round(self.point, 6).tolist()})"
        if self.eigenvalue is not None:
            s += f": eigenvalue {self.eigenvalue:.6g}"
        return s


@dataclass(frozen=True)
class ProblemData:
    """The problem a certificate is checked against, as :func:`studio.pipeline.check` derives it.

    Attributes
    ----------
    name : str
        ``[problem].name``.
    file : str or None
        The problem file (absolute path).
    file_hash : str
        SHA-256 of the problem file's bytes.
    ts : float
        Sampling time in s.
    box : Mapping
        The problem's parameter box (``Box.to_dict()``: names, lo, hi, nominal, fixed; SI units).
    plant : SymbolicPlant
        The CasADi plant of the problem.
    controllers : Mapping
        kind -> the :class:`~studio.smc.Controller` the problem file designs now.
    rebuild : callable or None
        Where the problem's laws are the certified design of ``studio run`` (chosen by LMI synthesis and
        simulation over the box, which needs a solver): ``rebuild(kind, S, Phi, L, Ak)`` builds the law of that
        kind on the problem's model from a certificate's design data (surface S, Φ, observer gain L, and for
        the estimator law its leak, read from ``Ak``), without a solver; the certified controller must equal it.
        None: the certified controller must be ``controllers[kind]``.
    """

    name: str
    file: str | None
    file_hash: str
    ts: float
    box: Mapping
    plant: Any
    controllers: Mapping
    rebuild: Any = None


# ------------------------------------------------------------------------------------------ helpers


def _close(a, b, rtol=MATRIX_RTOL) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max(initial=0.0)))
    return a.shape == b.shape and float(np.abs(a - b).max(initial=0.0)) <= rtol * scale


def _zoh(Ac, Bc, Ts):
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Ac, Bc
    E = sla.expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def _loop(A, B, C, Ak, Bk, Ck, Dk):
    """The closed loop, written out here independently of studio.loop."""
    return np.block([[A + B @ Dk @ C, B @ Ck], [Bk @ C, Ak]])


def _structured_slack(method, A, rate, P, G, U, V, D, ell, lam):
    """``(λ_min(big), λ_min(side))`` of one node's multiplier LMIs (structured remainder, docs/methods.md §2.1-2.2).

    PDLF: ``[[M - Ū diag(ℓ) Ūᵀ, V̄ᵀ], [V̄, diag(λ)]]`` with ``M = [[ρP, AG], [GᵀAᵀ, ρ(G+Gᵀ-P)]]``,
    ``Ū = [U; 0]``, ``V̄ = [0, V G]`` and ``diag(ℓ) - D diag(λ) Dᵀ``; QS: ``[[M - V̄ᵀ diag(λ) V̄, Ū], [Ūᵀ,
    diag(ℓ)]]`` with ``M = [[ρP, AᵀP], [PA, ρP]]``, ``Ū = [0; P U]``, ``V̄ = [V, 0]`` and
    ``diag(λ) - Dᵀ diag(ℓ) D``. Written out here, independently of the solver side.
    """
    n = A.shape[0]
    nu, nv = D.shape
    if method == "pdlf":
        M = np.block([[rate * P, A @ G], [G.T @ A.T, rate * (G + G.T - P)]])
        Ub = np.vstack([U, np.zeros((n, nu))])
        Vb = np.hstack([np.zeros((nv, n)), V @ G])
        big = np.block([[M - Ub @ np.diag(ell) @ Ub.T, Vb.T], [Vb, np.diag(lam)]])
        side = np.diag(ell) - D @ np.diag(lam) @ D.T
    else:
        M = np.block([[rate * P, A.T @ P], [P @ A, rate * P]])
        Ub = np.vstack([np.zeros((n, nu)), P @ U])
        Vb = np.hstack([V, np.zeros((nv, n))])
        big = np.block([[M - Vb.T @ np.diag(lam) @ Vb, Ub], [Ub.T, np.diag(ell)]])
        side = np.diag(lam) - D.T @ np.diag(ell) @ D
    return float(np.linalg.eigvalsh(0.5 * (big + big.T))[0]), float(np.linalg.eigvalsh(0.5 * (side + side.T))[0])


def _scaled_box(box: Mapping, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` of the box scaled by γ about its nominal point (γ = 1: the box itself)."""
    if gamma == 1.0:
        return box["lo"], box["hi"]
    nom = box["nominal"]
    return nom + gamma * (box["lo"] - nom), nom + gamma * (box["hi"] - nom)


def _box_is_scaled(pbox: Mapping, box: Mapping, gamma: float) -> str | None:
    """None if ``pbox`` is ``box`` scaled by exactly ``gamma`` about the nominal point, else why not."""
    if pbox["names"] != box["names"] or not np.array_equal(pbox["nominal"], box["nominal"]) \
            or pbox["fixed"] != box["fixed"]:
        return "its parameter names, nominal point or fixed parameters are not the certificate box's"
    lo, hi = _scaled_box(box, gamma)
    tol = BOX_RTOL * np.maximum(np.abs(box["hi"] - box["lo"]), np.abs(box["nominal"]) * 1e-3)
    if (np.abs(pbox["lo"] - lo) > tol).any() or (np.abs(pbox["hi"] - hi) > tol).any():
        j = int(np.argmax(np.maximum(np.abs(pbox["lo"] - lo), np.abs(pbox["hi"] - hi)) / np.maximum(tol, 1e-300)))
        return (f"{box['names'][j]} spans [{pbox['lo'][j]:.10g}, {pbox['hi'][j]:.10g}] in the proof, the box scaled by "
                f"gamma = {gamma:.10g} spans [{lo[j]:.10g}, {hi[j]:.10g}]")
    return None


def _coefficient_matrices(coefficients, n, m, p, Ts):
    """``(X (1+r, q, q), C (1+r, p, n))`` of the lift from its exact coefficients (vec order as the lift)."""
    F = np.array([[float(Fraction(s)) for s in row] for row in coefficients], dtype=float)
    q = n + m
    X = np.zeros((F.shape[1], q, q))
    C = np.zeros((F.shape[1], p, n))
    for k in range(F.shape[1]):
        col = F[:, k]
        X[k, :n, :n] = col[: n * n].reshape(n, n, order="F")
        X[k, :n, n:] = col[n * n : n * n + n * m].reshape(n, m, order="F")
        C[k] = col[n * n + n * m :].reshape(p, n, order="F")
    return X * float(Ts), C


# -------------------------------------------------------------------------------------------- proofs


def check_proof(label: str, pr: Proof, ctrl: ControllerData, doc: Certificate, fails: list[Failure], done: list[str],
                ref: ProblemData | None, ctx: Mapping | None) -> bool:
    """Re-check one proof record; True if everything holds (failures appended otherwise)."""
    i = pr.index
    nfail = len(fails)

    def fail(what, **kw):
        fails.append(Failure(label, i, what, **kw))

    n, m, Ts = pr.n, pr.m, pr.Ts
    Ak, Bk, Ckc, Dk = ctrl.Ak, ctrl.Bk, ctrl.Ck, ctrl.Dk
    nc = ctrl.nc
    # 0. the set the proof is about: the certificate's box scaled by the proof's gamma, sampled at ts
    why = _box_is_scaled(pr.box, doc.box, pr.gamma)
    if why is not None:
        fail(f"the proof's box is not the certificate's box scaled by its gamma = {pr.gamma:.10g} about the nominal "
             f"point: {why}")
    if Ts != doc.ts:
        fail(f"the proof's lift is sampled at Ts = {Ts:g} s, the certificate at ts = {doc.ts:g} s")
    if pr.rate > 1.0:
        fail(f"the proof is at rate {pr.rate:.8g} > 1, which proves no stability")
    X, C = _coefficient_matrices(pr.coefficients, n, m, pr.p, Ts)
    if not (_close(X[0], pr.X0) and _close(X[1:], pr.Xk) and _close(C[0], pr.C0) and _close(C[1:], pr.Ck)):
        fail("the lift matrices X0, Xk, C0, Ck are not those of its exact coefficients")
        return False
    if len(fails) > nfail:
        return False
    pbox = Box.from_dict(box_dict(pr.phi_box))
    image = _phi_image(pr)
    if image is None:
        done.append(f"{label}/{i}: the lift's ratios are not parseable expressions; the phi-box is compared with the "
                    f"problem's plant only")
    else:
        lo, hi = image
        if (lo < pbox.lo - 1e-9 * np.abs(pbox.lo)).any() or (hi > pbox.hi + 1e-9 * np.abs(pbox.hi)).any():
            j = int(np.argmax(np.maximum(pbox.lo - lo, hi - pbox.hi)))
            fail(f"the phi-box does not contain the image of the proof's box: ratio {j} of the lift ranges over "
                 f"[{lo[j]:.8g}, {hi[j]:.8g}] on the box, the phi-box only over [{pbox.lo[j]:.8g}, {pbox.hi[j]:.8g}]")
            return False
        done.append(f"{label}/{i}: the phi-box contains the interval image of the proof's box under the lift's ratios")
    lift = Lift(pr.basis, pbox, Box.from_dict(box_dict(pr.box)), pr.X0, pr.Xk, pr.C0, pr.Ck,
                   pr.coefficients, n, m, pr.p, Ts, pr.lift_proof, pr.monomials)
    # 1. grid
    nodes, cells, clo, chi = grid_cells(pbox, pr.counts)
    if not _close(nodes, pr.nodes) or [list(c) for c in cells] != pr.cells:
        fail("the grid nodes/cells are not the grid of the stated phi-box and counts")
        return False
    done.append(f"{label}/{i}: grid of {len(nodes)} nodes and {len(cells)} cells over the phi-box")
    # 2. closed loop at the nodes, rebuilt
    fulls = []
    for a, ph in enumerate(nodes):
        Ac, Bc, Cn = lift.matrices(ph)
        Ad, Bd = _zoh(Ac, Bc, Ts)
        fulls.append(_loop(Ad, Bd, Cn, Ak, Bk, Ckc, Dk))
        if ctx is not None:
            Acl = ctx["closed_loop"](Ad, Bd, Cn, ctx["controller"])
            if not _close(Acl, fulls[-1]):
                fail("studio.loop.closed_loop_matrix disagrees with the certificate's loop", node=a, point=ph.tolist())
                return False
    fulls = np.array(fulls)
    if not _close(fulls, pr.closed_loop):
        fail("the stored closed-loop matrices are not those of the stored plant lift and controller")
        return False
    done.append(f"{label}/{i}: closed-loop matrices rebuilt at every node")
    # 3. transform and deflation
    T, V, R, V0 = pr.T, pr.V, pr.R, pr.V0
    if (T <= 0).any():
        fail("the scaling is not a positive vector of the closed-loop size")
        return False
    if not _close(V.T @ V, np.eye(V.shape[1])) or (
            V0.size and not _close(V.T @ V0, np.zeros((V.shape[1], V0.shape[1])))):
        fail("the deflation basis is not orthonormal and orthogonal to the removed direction")
        return False
    if V0.shape[1] and not _close(V0.T @ V0, np.eye(V0.shape[1])):
        fail(f"the {V0.shape[1]} removed directions are not orthonormal (a direction repeated or not independent)")
        return False
    if V.shape[1] + V0.shape[1] != n + nc:
        fail(f"the deflation basis ({V.shape[1]} columns) and the removed directions ({V0.shape[1]}) do not span "
             f"the closed-loop state ({n + nc})")
        return False
    if abs(np.linalg.det(R)) < 1e-300 or not np.isfinite(np.linalg.cond(R)) or np.linalg.cond(R) > 1e12:
        fail("the Lyapunov transform R is singular or too badly conditioned to be inverted")
        return False
    scaled = T[None, :, None] * fulls / T[None, None, :]
    if V0.shape[1]:
        why = _check_deflation(label, pr, ctrl, lift, scaled, ref, done)
        if why is not None:
            fail(why)
            return False
    mats = R[None] @ np.einsum("ji,njk,kl->nil", V, scaled, V) @ np.linalg.inv(R)[None]
    if not _close(mats, pr.matrices):
        fail("the certificate matrices are not R V⊥ᵀ T A_cl T⁻¹ V⊥ R⁻¹ of the rebuilt closed loop")
        return False
    # 4. entrywise remainder bound
    K = {"Ak": Ak, "Bk": Bk, "Ck": Ckc, "Dk": Dk}
    if pr.remainder_kind != "entrywise":
        fail("the proof has no entrywise remainder bound (format studio-certificate/2)")
        return False
    ent_re, _ = entry_bounds(lift, clo, chi, K)
    ent = pr.entries
    if ent.shape != ent_re.shape or (ent < ent_re * (1 - 1e-9)).any():
        if ent.shape != ent_re.shape:
            fail(f"the stored remainder bounds have shape {ent.shape}, expected {ent_re.shape}")
        else:
            c, a_, b_ = np.unravel_index(int(np.argmax(ent_re - ent)), ent.shape)
            fail(f"the stored remainder bound of cell {c}, entry ({a_}, {b_}) is smaller than the bound "
                 f"recomputed ({ent_re[c, a_, b_]:.3g})")
        return False
    done.append(f"{label}/{i}: entrywise remainder bound recomputed for all {len(cells)} cells (max {ent.max():.3g})")
    # 5. LMIs with the multipliers
    method, rate, P, G, ell, lam = pr.method, pr.rate, pr.P, pr.G, pr.ell, pr.lam
    if any(not _close(Pi, Pi.T, 1e-12) for Pi in P):
        fail("a Lyapunov matrix P is not symmetric")
        return False
    if (method == "qs" and len(P) != 1) or (method == "pdlf" and (len(P) != len(nodes) or G is None)):
        fail("the Lyapunov data do not match the method and the number of nodes")
        return False
    if ell.shape != (len(nodes), n) or lam.shape != (len(nodes), n + nc) or (ell < 0).any() or (lam < 0).any():
        fail("the multipliers are not non-negative arrays of shape (nodes, n) and (nodes, n + nc)")
        return False
    U, Vr = remainder_maps(n, T, V, R)
    Dn = np.zeros((len(nodes), n, n + nc))
    for c, cell in enumerate(cells):
        Dn[list(cell)] = np.maximum(Dn[list(cell)], ent[c][None])
    worst = np.inf
    for a in range(len(nodes)):
        Pi = P[0] if method == "qs" else P[a]
        lo, side = _structured_slack(method, mats[a], rate, Pi, G, U, Vr, Dn[a], ell[a], lam[a])
        worst = min(worst, lo)
        if side < 0.0:
            fail(f"the multiplier side condition ({method}) does not hold: lambda_min = {side:.3g}",
                 node=a, point=nodes[a].tolist(), eigenvalue=side)
            return False
        if lo < CHECK_TOL:
            fail(f"LMI ({method}) at rate {rate:.8g} does not hold: lambda_min = {lo:.3g}",
                 node=a, point=nodes[a].tolist(), eigenvalue=lo)
            return False
    done.append(f"{label}/{i}: {len(nodes)} {method} multiplier LMIs hold at rate {rate:.8g} (min {worst:.3g})")
    if pr.status != "optimal":
        status = repr(pr.status) if pr.status in SOLVER_STATUSES else "a string that is no solver status"
        fail(f"the proof records the solver status {status}, not 'optimal' (only 'optimal' counts)")
        return False
    # 6. lift against the problem file
    if ref is not None:
        try:
            lg = affine_lift(ref.plant, Box.from_dict(box_dict(ref.box)).scaled(pr.gamma), Ts)
        except (StudioError, ValueError, RuntimeError) as exc:
            fail(f"the lift of the problem's plant over the box scaled by gamma = {pr.gamma:.6g} cannot be "
                 f"derived: {exc}")
            return False
        if (tuple(lg.basis) != lift.basis or not _close(lg.X0, pr.X0) or not _close(lg.Xk, pr.Xk)
                or not _close(lg.C0, pr.C0) or not _close(lg.Ck, pr.Ck)
                or [list(r) for r in lg.coefficients] != pr.coefficients
                or (lg.monomials is None) != (pr.monomials is None)
                or (lg.monomials is not None and not np.array_equal(lg.monomials, pr.monomials))
                or (lg.box.lo < pbox.lo - 1e-9 * np.abs(pbox.lo)).any()
                or (lg.box.hi > pbox.hi + 1e-9 * np.abs(pbox.hi)).any()):
            fail(f"the stored lift or phi-box is not that of the problem's plant over its box scaled by gamma = "
                 f"{pr.gamma:.6g} (re-derived from the problem file)")
            return False
        done.append(f"{label}/{i}: lift re-derived from the problem file (exact identity) and its phi-box contains "
                    f"the box scaled by gamma = {pr.gamma:.6g}")
    return len(fails) == nfail


def _phi_function(pr: Proof):
    """The lift's ratios φ (its basis, parsed as expressions) as a CasADi function of the proof's box parameters.

    None when a ratio is not an expression :func:`studio.plant.parse_expression` reads, or holds a number
    that is not an integer (CasADi prints constants to 6 digits, so such a name is not the exact ratio).
    Only the names are used: that the ratios are the plant's is shown against the problem file (step 6 of
    the module docstring).
    """
    import ast

    import casadi as ca

    from ..plant import parse_expression

    syms = {nm: ca.SX.sym(nm) for nm in pr.box["names"]}
    known = {**{k: ca.SX(v) for k, v in pr.box["fixed"].items()}, **syms}
    try:
        if any(len(b) > 2000 for b in pr.basis):
            return None
        for b in pr.basis:
            for node in ast.walk(ast.parse(b.strip(), mode="eval")):
                if isinstance(node, ast.Constant) and not (isinstance(node.value, int | float)
                                                           and float(node.value).is_integer()):
                    return None
        exprs = [parse_expression(b, known, where="lift basis") for b in pr.basis]
        th = ca.vertcat(*syms.values()) if syms else ca.SX(0, 1)
        return ca.Function("phi", [th], [ca.densify(ca.vertcat(*exprs)) if exprs else ca.SX(0, 1)])
    except (ExpressionError, StudioError, SyntaxError, ValueError, RecursionError, RuntimeError):
        return None


def _phi_image(pr: Proof) -> tuple[np.ndarray, np.ndarray] | None:
    """Interval enclosure of the lift's ratios φ (:func:`_phi_function`) over the proof's box, or None."""
    if not pr.basis:
        return np.zeros(0), np.zeros(0)
    fun = _phi_function(pr)
    if fun is None:
        return None
    try:
        lo, hi = interval_eval(fun, pr.box["lo"][None], pr.box["hi"][None])
    except (StudioError, ValueError, RecursionError, RuntimeError):
        return None
    return lo[0], hi[0]


def deflated_directions(pr: Proof, ctrl: ControllerData) -> tuple[list | None, str, bool]:
    """The rational basis of the plant parts of the proof's deflated directions (:func:`studio.invariance.directions`,
    re-derived from ``V0`` and the scaling), why there is none, and whether they are one per drive."""
    P = pr.V0 / pr.T[:, None]
    n = pr.n
    if np.linalg.svd(P[:n], compute_uv=False).min(initial=np.inf) < 1e-9 * np.linalg.norm(P):
        return None, "a deflated direction has no plant part", False
    parts = np.vstack([P[:n], ctrl.Ck @ P[n:] + ctrl.Dk @ (pr.C0 @ P[:n])])
    return rational_basis(parts, pr.m)


def _physical_loops(pr: Proof, ctrl: ControllerData, lift, ref) -> tuple[np.ndarray | None, str]:
    """Closed loops (scaled by T) at the physical points of the proof's box (:func:`studio.invariance.physical_points`):
    from the problem's plant when it is given, else from the stored lift at the ratios of the parsed basis."""
    box = Box.from_dict(box_dict(pr.box))
    pts = physical_points(box)
    fun = None
    if ref is None:
        fun = _phi_function(pr)
        if fun is None:
            return None, ("the deflated directions are proven on the physical box, whose points the stored lift "
                          "reaches only through its ratios, and these are not parseable expressions; check the "
                          "certificate against its problem file")
    mats = []
    for th in pts:
        if ref is None:
            Ac, Bc, C = lift.matrices(np.asarray(fun(th), dtype=float).reshape(-1))
        else:
            Ac, Bc, C = ref.plant.matrices(box.params(th))
        Ad, Bd = _zoh(Ac, Bc, pr.Ts)
        mats.append(_loop(Ad, Bd, C, ctrl.Ak, ctrl.Bk, ctrl.Ck, ctrl.Dk))
    T = pr.T
    return T[None, :, None] * np.array(mats) / T[None, None, :], ""


def _check_deflation(label, pr: Proof, ctrl: ControllerData, lift, scaled, ref, done) -> str | None:
    """Re-derive the exact argument for each of the k deflated directions (cover.py, step 4); None if it holds.

    Either each direction is an eigenvector for 1 at every node and each vector of the rational basis of their
    plant parts is annihilated by every term of the exact lift (invariant on the whole φ-box), or each is an
    eigenvector at the physical points of the box and each basis vector satisfies the rational identity over
    the physical box (re-derived from the problem's plant; without it only the floating-point part is checked
    and the check says so).
    """
    V0, T = pr.V0, pr.T
    k = V0.shape[1]
    what = "direction" if k == 1 else f"{k} directions"
    tol = 1e-9 * max(1.0, float(np.abs(scaled).max()))
    res = [max(float(np.linalg.norm(M @ V0[:, j] - V0[:, j])) for M in scaled) for j in range(k)]
    bad_lift = None
    if max(res) <= tol:
        ok, bad_lift = prove_invariance(lift, V0[:, 0] / T if k == 1 else V0 / T[:, None], ctrl.Ak, ctrl.Ck,
                                            ctrl.Dk)
        if ok:
            done.append(f"{label}/{pr.index}: {'z = 1 direction' if k == 1 else f'{k} z = 1 directions'} "
                        f"invariant on the whole box (exact lift argument re-run"
                        f"{'' if k == 1 else ' for each'})")
            return None
    else:
        j = int(np.argmax(res))
        bad_lift = (f"deflated direction {j} is not an eigenvector for z = 1 at the nodes (residual {res[j]:.2e})"
                    if k > 1 else f"the deflated direction is not an eigenvector for z = 1 at the nodes (residual "
                                  f"{res[j]:.2e})")
    # the physical box
    phys, why = _physical_loops(pr, ctrl, lift, ref)
    if phys is None:
        return f"the invariance of the deflated {what} is not proven on the phi-box ({bad_lift}); {why}"
    tol = 1e-9 * max(1.0, float(np.abs(phys).max()))
    res = [max(float(np.linalg.norm(M @ V0[:, j] - V0[:, j])) for M in phys) for j in range(k)]
    if max(res) > tol:
        j = int(np.argmax(res))
        return (f"the deflated {'direction' if k == 1 else f'direction {j}'} is not an eigenvector for z = 1, "
                f"neither at the nodes ({bad_lift}) nor at the physical points of the box (residual {res[j]:.2e})")
    if ref is None:
        verb = "is a z = 1 eigenvector" if k == 1 else "are z = 1 eigenvectors"
        done.append(f"{label}/{pr.index}: the deflated {what} {verb} at the {len(phys)} physical points of the box "
                    f"(floating point); the exact argument over the box needs the problem's plant and was not re-run "
                    f"(--no-rebuild)")
        return None
    box = Box.from_dict(box_dict(pr.box))
    W, results, why, _ = prove_invariance_on_box(ref.plant, box, lift, V0[:, 0] / T if k == 1 else
                                                     V0 / T[:, None], ctrl.Ak, ctrl.Ck, ctrl.Dk)
    if W is None:
        return f"the invariance of the deflated {what} over the box is not proven: {why}"
    for j, (ok, detail) in enumerate(results):
        if not ok:
            return (f"the invariance of the deflated {'direction' if k == 1 else f'direction {j}'} over the box is "
                    f"not proven: not on the phi-box ({bad_lift}), and not on the physical box: {detail}")
    done.append(f"{label}/{pr.index}: {'z = 1 direction' if k == 1 else f'{k} z = 1 directions'} invariant on the "
                f"physical box (rational identity re-run on the problem's plant{'' if k == 1 else ' for each'})")
    return None


def rebuild_context(doc: Certificate, kind: str, ctrl: ControllerData) -> dict:
    from ..loop import closed_loop_matrix
    from ..smc import Controller

    K = Controller(kind=kind, Ak=ctrl.Ak, Bk=ctrl.Bk, Ck=ctrl.Ck, Dk=ctrl.Dk, Ts=doc.ts, S=ctrl.S, Phi=ctrl.Phi)
    return {"closed_loop": closed_loop_matrix, "controller": K}


# ----------------------------------------------------------------------------------------- headline


def drop_unit_eigenvalues(lam: np.ndarray, count: int, *, tol: float = UNIT_TOL) -> np.ndarray:
    """``lam`` without its ``count`` eigenvalues nearest to 1, each removed only if within ``tol`` of 1 (the
    proven invariant z = 1 directions: the spectrum is {1 (count times)} ∪ λ(Ã))."""
    lam = np.asarray(lam)
    for _ in range(int(count)):
        if not lam.size:
            break
        j = int(np.argmin(abs(lam - 1.0)))
        if abs(lam[j] - 1.0) >= tol:
            break
        lam = np.delete(lam, j)
    return lam


def dropped_unit(e: Entry) -> int:
    """How many unit eigenvalues the entry's physical radii leave out (older certificates: one per stated mode)."""
    ph = e.physical
    if ph is not None and ph.get("dropped_unit") is not None:
        return ph["dropped_unit"]
    return 1 if e.unit_circle_mode is not None else 0


@dataclass(frozen=True)
class Radii:
    """The checker's own closed-loop eigenvalues of an entry's law on the problem's plant: at the points of a
    ``grid``-point tensor grid of the physical box and at the nominal point (:meth:`worst` leaves out the
    proven z = 1 eigenvalues), and the largest spectral radius at the nodes of the entry's cover when derived."""

    grid: int
    points: tuple
    eigenvalues: tuple
    nominal: np.ndarray
    names: tuple

    def radius(self, lam: np.ndarray, drop: int) -> float:
        lam = drop_unit_eigenvalues(lam, drop)
        return float(abs(lam).max()) if lam.size else 0.0

    def worst(self, drop: int) -> tuple[float, dict]:
        """``(radius, point)``: the largest radius over the grid and its point; when it is 1 (within
        :data:`UNIT_TOL`), the first grid point of radius 1, so that which of several points on the unit circle
        is named does not depend on rounding (the last bits of equal radii differ between BLAS builds)."""
        radii = [self.radius(lam, drop) for lam in self.eigenvalues]
        j = int(np.argmax(radii))
        if abs(radii[j] - 1.0) <= UNIT_TOL:
            j = next(i for i, r in enumerate(radii) if r >= 1.0 - UNIT_TOL)
        return radii[j], dict(zip(self.names, map(float, self.points[j])))

    def largest(self, drop: int) -> float:
        return max(self.radius(lam, drop) for lam in self.eigenvalues)

    def at_nominal(self, drop: int) -> float:
        return self.radius(self.nominal, drop)


def _loop_eigenvalues(plant, params, ts, ctrl: ControllerData) -> np.ndarray:
    Ac, Bc, C = plant.matrices(params)
    Ad, Bd = _zoh(Ac, Bc, ts)
    return np.linalg.eigvals(_loop(Ad, Bd, C, ctrl.Ak, ctrl.Bk, ctrl.Ck, ctrl.Dk))


def derive_radii(e: Entry, doc: Certificate, ref: ProblemData, fail: Callable[[str], None],
                 done: list[str]) -> Radii | None:
    """The checker's own physical spectral radii of the entry (:class:`Radii`), and the stated ``physical``
    record held against them. The grid is the stated one (``studio certify`` writes the corners, 2 points
    per parameter), or the corners when none is stated; a grid of more than :data:`PHYSICAL_GRID_MAX` points
    is not recomputed and the certificate is refused: a stated radius the checker cannot confirm is no claim
    it prints, and a sample of its own would not be the stated one. None when nothing could be derived (the
    failure says why)."""
    ph = e.physical
    box = doc.box
    d = len(box["names"])
    k = ph["grid"] if ph is not None else 2
    if k**d > PHYSICAL_GRID_MAX:
        fail(f"the stated physical spectral radii are on a grid of {k}^{d} points, more than the "
             f"{PHYSICAL_GRID_MAX} the checker recomputes: they cannot be confirmed (studio certify samples the "
             f"box corners); re-issue the certificate with `studio certify`")
        return None

    def eig(theta):
        return _loop_eigenvalues(ref.plant, {**box["fixed"], **dict(zip(box["names"], map(float, theta)))}, doc.ts,
                                 e.controller)

    axes = [np.linspace(lo, hi, k) if hi > lo else np.array([lo]) for lo, hi in zip(box["lo"], box["hi"])]
    points = tuple(np.array(th, dtype=float) for th in itertools.product(*axes))
    try:
        radii = Radii(k, points, tuple(eig(th) for th in points), eig(box["nominal"]), tuple(box["names"]))
    except (StudioError, ValueError, np.linalg.LinAlgError) as exc:
        fail(f"the physical spectral radii cannot be computed on the problem's plant: {exc}")
        return None
    if ph is None:
        return radii
    drop = dropped_unit(e)
    worst = radii.largest(drop)
    nominal = radii.at_nominal(drop)
    stated = ph["max_spectral_radius"]
    if abs(worst - stated) > RADIUS_RTOL * max(1.0, abs(worst)):
        fail(f"the stated largest spectral radius on the {k}-point grid of the box, {stated:.8g}, is not the one "
             f"recomputed from the problem's plant ({worst:.8g})")
    if abs(nominal - ph["nominal_radius"]) > RADIUS_RTOL * max(1.0, abs(nominal)):
        fail(f"the stated spectral radius at the nominal point, {ph['nominal_radius']:.8g}, is not the one recomputed "
             f"from the problem's plant ({nominal:.8g})")
    at = None if ph["at"] is None else np.array([ph["at"][nm] for nm in box["names"]])
    if at is not None and ((at < box["lo"]).any() or (at > box["hi"]).any()):
        fail("the stated worst point of the physical grid is outside the box")
    elif at is not None:
        try:
            r_at = radii.radius(eig(at), drop)
        except (StudioError, ValueError, np.linalg.LinAlgError) as exc:
            fail(f"the spectral radius at the stated worst point cannot be computed on the problem's plant: {exc}")
            return None
        if abs(r_at - stated) > RADIUS_RTOL * max(1.0, abs(r_at)):
            fail(f"the spectral radius at the stated worst point is {r_at:.8g}, not the stated {stated:.8g}")
    done.append(f"{e.label}: physical spectral radii recomputed from the problem's plant (grid {k}^{d}: "
                f"max {worst:.6g}; nominal {nominal:.6g})")
    return radii


def node_radius(e: Entry, doc: Certificate, ref: ProblemData, drop: int, fail: Callable[[str], None]) -> float | None:
    """The largest spectral radius at the nodes of the entry's cover (``nodes.counts`` over the φ-box of the exact
    lift of the problem's plant over the box), without the ``drop`` z = 1 eigenvalues, recomputed here; the stated
    one must agree. None when the entry names no cover or the z = 1 eigenvalues are not exactly 1 at every node
    (the reason then does not speak of the nodes)."""
    raw = e.raw.get("nodes")
    counts = raw.get("counts") if isinstance(raw, Mapping) else None
    if not isinstance(counts, list) or not counts or not all(
            isinstance(c, int) and not isinstance(c, bool) and c >= 1 for c in counts):
        return None
    if math.prod(counts) > PHYSICAL_GRID_MAX:
        fail(f"the entry's cover has {math.prod(counts)} nodes, more than the {PHYSICAL_GRID_MAX} the checker "
             f"recomputes")
        return None
    try:
        lift = affine_lift(ref.plant, Box.from_dict(box_dict(doc.box)), doc.ts)
        if len(counts) != len(lift.basis):
            fail(f"the entry's cover has {len(counts)} grid counts, the lift of the problem's plant {len(lift.basis)} "
                 f"ratios")
            return None
        nodes, *_ = grid_cells(lift.box, counts)
        radii = []
        c = e.controller
        for ph in nodes:
            Ac, Bc, C = lift.matrices(ph)
            Ad, Bd = _zoh(Ac, Bc, doc.ts)
            lam = np.linalg.eigvals(_loop(Ad, Bd, C, c.Ak, c.Bk, c.Ck, c.Dk))
            kept = drop_unit_eigenvalues(lam, drop)
            if lam.size - kept.size != drop:
                return None
            radii.append(float(abs(kept).max()) if kept.size else 0.0)
    except (StudioError, ValueError, RuntimeError, np.linalg.LinAlgError):
        return None
    rho = max(radii)
    if e.node_radius is not None and abs(e.node_radius - rho) > 1e-6 * max(1.0, rho):
        fail(f"the stated largest spectral radius at the cover's nodes, {e.node_radius:.8g}, is not the one "
             f"recomputed at the {len(nodes)} nodes from the problem's plant ({rho:.8g})")
    return rho


def same_controller(c: ControllerData, K: Controller | ControllerData) -> str | None:
    """None if the stored controller is ``K`` (the problem's design), else the largest difference."""
    worst, where = 0.0, ""
    for nm in ("Ak", "Bk", "Ck", "Dk", "S", "Phi", "L"):
        a = getattr(c, nm)
        b = getattr(K, nm, None)
        if (a is None) != (b is None):
            return f"{nm} is {'absent' if a is None else 'present'} in the certificate but not in the design"
        if a is None:
            continue
        b = np.asarray(b, dtype=float)
        if a.size == 0 and b.size == 0:
            continue
        if a.shape != b.shape:
            return f"{nm} has shape {a.shape} in the certificate, {b.shape} in the design"
        diff = float(np.abs(a - b).max()) / max(1.0, float(np.abs(b).max()))
        if diff > worst:
            worst, where = diff, nm
    if worst > CONTROLLER_RTOL:
        return f"{where} differs by {worst:.3g} (relative)"
    return None
