"""Stage *certify* (checker side): the certificate value and its re-verification without any solver.

A certificate (JSON) states, per controller, what is proven over the problem's parameter box
(``strict``, ``rate``, ``gamma``, ``argument``, ``unit_circle_mode``) and carries one *proof* record per
claim: the φ-lift of the plant and its box, the grid and cells, the entrywise remainder bound per cell,
the coordinate transform (scaling, deflation basis, Lyapunov coordinates), the closed-loop and certificate
matrices at the nodes, the Lyapunov matrices ``P`` (and slack ``G``), the row/column multipliers of the
remainder, and the solver's evidence (status, timings, versions). With ``studio certify --synthesize``
each controller entry also carries ``designs`` (hand-picked, pole placement, synthesised), each an entry
of the same form with its own proofs.

:func:`check` trusts none of it. It imports NumPy/SciPy only (never cvxpy; the optional re-derivation
from the problem file uses CasADi through :mod:`studio.plant`, still no solver) and:

1. rebuilds the closed-loop matrices at every node from the stored lift and controller
   (``[[A + B Dk C, B Ck], [Bk C, Ak]]``, ZOH by ``scipy.linalg.expm``), and, with ``rebuild``, also
   through ``studio.loop.closed_loop_matrix`` from the problem file, whose lift must match;
2. recomputes the grid, the certificate matrices, the deflation (exact invariance argument) and the
   entrywise remainder bound of every cell, which may not exceed the stored one;
3. re-checks every LMI at the stated rate with the stored Lyapunov matrices and multipliers: the
   multiplier LMI ``λ_min >= tol`` and the side condition ``λ_min >= 0`` of :mod:`studio.lmi.analysis`
   (methods.md §2.1, §2.2, structured remainder) at every node;
4. checks that the headline numbers are backed by a proof (also for every compared design of
   ``studio certify --synthesize``), and the content digest.

It returns the failing node (its φ point), the LMI and its eigenvalue when something does not hold.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla

from .box import Box, grid_cells
from .errors import CertificateError

__all__ = ["FORMAT", "Certificate", "CheckResult", "Failure", "digest", "issue", "load", "check", "CHECK_TOL"]

FORMAT = "studio-certificate/2"
CHECK_TOL = 1e-9
"""Required positive slack of every LMI in a NumPy re-check, by the solver side (:mod:`studio.lmi`) and by
:func:`check` alike: ``λ_min(M_i) - δ_i ‖G‖₂ >= CHECK_TOL``; well below the solver margin
(``studio.lmi.analysis.DEFAULT_MARGIN = 1e-7``), well above rounding of the O(1) normalised blocks."""
MATRIX_RTOL = 1e-9


def _canonical(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def digest(cert: Mapping) -> str:
    """SHA-256 of the certificate content (every key except ``digest`` itself)."""
    body = {k: v for k, v in cert.items() if k != "digest"}
    return hashlib.sha256(_canonical(body)).hexdigest()


def issue(cert: Mapping) -> dict:
    """Stamp a certificate dict with its format and digest (makes later edits evident)."""
    out = dict(cert)
    out["format"] = FORMAT
    out["digest"] = digest(out)
    return out


@dataclass(frozen=True)
class Certificate:
    """A certificate value: the JSON document, with I/O. ``data`` is the dict written to disk."""

    data: Mapping[str, Any]

    @property
    def problem(self) -> str:
        return str(self.data.get("problem"))

    @property
    def controllers(self) -> Mapping[str, Any]:
        return self.data.get("controllers", {})

    def to_json(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.data, indent=1, allow_nan=False))
        return path

    @classmethod
    def from_json(cls, path) -> Certificate:
        return cls(load(path))


def load(path) -> dict:
    """Read a certificate file; raise :class:`CertificateError` if it is not one."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CertificateError(f"certificate file {path} does not exist; write one with `studio certify`") from None
    except json.JSONDecodeError as exc:
        raise CertificateError(f"{path} is not valid JSON ({exc}); it is not a certificate") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or "controllers" not in data:
        raise CertificateError(
            f"{path} is not a {FORMAT} certificate (missing 'format' or 'controllers'); write one with `studio certify`"
        )
    return data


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
class CheckResult:
    """Outcome of :func:`check`: ``valid`` iff no failure; ``checked`` lists what was verified."""

    valid: bool
    failures: tuple = ()
    checked: tuple = ()
    rebuilt: bool = False

    def summary(self) -> str:
        head = "VALID" if self.valid else "INVALID"
        lines = [f"certificate {head} ({'re-derived from the problem file' if self.rebuilt else 'stored data'})"]
        lines += ["  ok: " + c for c in self.checked]
        lines += ["  FAIL: " + str(f) for f in self.failures]
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------ helpers


def _arr(x, name, ndim=None) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise CertificateError(f"certificate field {name!r} is not a numeric array") from None
    if ndim is not None and a.ndim != ndim:
        raise CertificateError(f"certificate field {name!r} has {a.ndim} dimensions, expected {ndim}")
    if not np.isfinite(a).all():
        raise CertificateError(f"certificate field {name!r} contains NaN or inf")
    return a


def _close(a, b, rtol=MATRIX_RTOL) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and float(np.abs(a - b).max(initial=0.0)) <= rtol * max(1.0, float(np.abs(b).max(initial=0.0)))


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
    """``(λ_min(big), λ_min(side))`` of one node's multiplier LMIs (structured remainder, methods.md §2.1-2.2).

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
    elif method == "qs":
        M = np.block([[rate * P, A.T @ P], [P @ A, rate * P]])
        Ub = np.vstack([np.zeros((n, nu)), P @ U])
        Vb = np.hstack([V, np.zeros((nv, n))])
        big = np.block([[M - Vb.T @ np.diag(lam) @ Vb, Ub], [Ub.T, np.diag(ell)]])
        side = np.diag(lam) - D.T @ np.diag(ell) @ D
    else:
        raise CertificateError(f"unknown LMI method {method!r} in the certificate (expected 'qs' or 'pdlf')")
    return float(np.linalg.eigvalsh(0.5 * (big + big.T))[0]), float(np.linalg.eigvalsh(0.5 * (side + side.T))[0])


# -------------------------------------------------------------------------------------------- check


def _check_proof(kind, i, pr, ctrl, fails, done, rebuild_ctx):
    from . import cover as cv  # NumPy/SciPy/CasADi only; importing it never imports cvxpy

    def fail(what, **kw):
        fails.append(Failure(kind, i, what, **kw))

    lift_d = pr["lift"]
    n, m, p, Ts = int(lift_d["n"]), int(lift_d["m"]), int(lift_d["p"]), float(lift_d["Ts"])
    X0 = _arr(lift_d["X0"], "X0", 2)
    Xk = _arr(lift_d["Xk"], "Xk").reshape(-1, n + m, n + m)
    C0 = _arr(lift_d["C0"], "C0", 2)
    Ck_l = _arr(lift_d["Ck"], "Ck").reshape(-1, p, n)
    pbox = Box.from_dict(lift_d["phi_box"])
    lift = cv.Lift(tuple(lift_d["basis"]), pbox, Box.from_dict(pr["box"]), X0, Xk, C0, Ck_l,
                   lift_d["coefficients"], n, m, p, Ts, lift_d.get("proof", ""))
    nc = len(ctrl["Ak"])
    Ak = _arr(ctrl["Ak"], "Ak").reshape(nc, nc)
    Bk = _arr(ctrl["Bk"], "Bk").reshape(nc, p)
    Ckc = _arr(ctrl["Ck"], "Ck").reshape(m, nc)
    Dk = _arr(ctrl["Dk"], "Dk", 2)
    # 1. grid
    counts = [int(k) for k in pr["grid"]["counts"]]
    nodes, cells, clo, chi = grid_cells(pbox, counts)
    if not _close(nodes, _arr(pr["grid"]["nodes"], "nodes")) or [list(c) for c in cells] != pr["grid"]["cells"]:
        fail("the grid nodes/cells are not the grid of the stated phi-box and counts")
        return
    done.append(f"{kind}/{i}: grid of {len(nodes)} nodes and {len(cells)} cells over the phi-box")
    # 2. closed loop at the nodes, rebuilt
    fulls = []
    for a, ph in enumerate(nodes):
        Ac, Bc, C = lift.matrices(ph)
        Ad, Bd = _zoh(Ac, Bc, Ts)
        fulls.append(_loop(Ad, Bd, C, Ak, Bk, Ckc, Dk))
        if rebuild_ctx is not None:
            Acl = rebuild_ctx["closed_loop"](Ad, Bd, C, rebuild_ctx["controller"])
            if not _close(Acl, fulls[-1]):
                fail("studio.loop.closed_loop_matrix disagrees with the certificate's loop", node=a, point=ph.tolist())
                return
    fulls = np.array(fulls)
    if not _close(fulls, _arr(pr["closed_loop"], "closed_loop")):
        fail("the stored closed-loop matrices are not those of the stored plant lift and controller")
        return
    done.append(f"{kind}/{i}: closed-loop matrices rebuilt at every node")
    # 3. transform and deflation
    tr = pr["transform"]
    T = _arr(tr["scaling"], "scaling", 1)
    V = _arr(tr["basis"], "basis", 2)
    R = _arr(tr.get("lyapunov_transform", np.eye(V.shape[1])), "lyapunov_transform", 2)
    V0 = _arr(tr["deflated"], "deflated").reshape(n + nc, -1)
    if T.shape != (n + nc,) or (T <= 0).any():
        fail("the scaling is not a positive vector of the closed-loop size")
        return
    if not _close(V.T @ V, np.eye(V.shape[1])) or (V0.size and not _close(V.T @ V0, np.zeros((V.shape[1], V0.shape[1])))):
        fail("the deflation basis is not orthonormal and orthogonal to the removed direction")
        return
    scaled = T[None, :, None] * fulls / T[None, None, :]
    if V0.shape[1]:
        if V0.shape[1] != 1:
            fail("more than one deflated direction (the exact argument covers one)")
            return
        res = max(float(np.linalg.norm(M @ V0 - V0)) for M in scaled)
        if res > 1e-9 * max(1.0, float(np.abs(scaled).max())):
            fail(f"the deflated direction is not an eigenvector for z = 1 at the nodes (residual {res:.2e})")
            return
        ok, why = cv._prove_invariance(lift, V0[:, 0] / T, Ak, Ckc, Dk)
        if not ok:
            fail("the invariance of the deflated direction over the box is not proven: " + why)
            return
        done.append(f"{kind}/{i}: z = 1 direction invariant on the whole box (exact lift argument re-run)")
    mats = R[None] @ np.einsum("ji,njk,kl->nil", V, scaled, V) @ np.linalg.inv(R)[None]
    if not _close(mats, _arr(pr["matrices"], "matrices")):
        fail("the certificate matrices are not R V⊥ᵀ T A_cl T⁻¹ V⊥ R⁻¹ of the rebuilt closed loop")
        return
    # 4. entrywise remainder bound
    K = {"Ak": Ak, "Bk": Bk, "Ck": Ckc, "Dk": Dk}
    if pr.get("remainder", {}).get("kind") != "entrywise":
        fail("the proof has no entrywise remainder bound (format studio-certificate/2)")
        return
    ent_re, _ = cv.entry_bounds(lift, clo, chi, K)
    ent = _arr(pr["remainder"]["entries"], "remainder.entries")
    if ent.shape != ent_re.shape or (ent < ent_re * (1 - 1e-9)).any():
        if ent.shape != ent_re.shape:
            fail(f"the stored remainder bounds have shape {ent.shape}, expected {ent_re.shape}")
        else:
            c, a_, b_ = np.unravel_index(int(np.argmax(ent_re - ent)), ent.shape)
            fail(f"the stored remainder bound of cell {c}, entry ({a_}, {b_}) is smaller than the bound "
                 f"recomputed ({ent_re[c, a_, b_]:.3g})")
        return
    done.append(f"{kind}/{i}: entrywise remainder bound recomputed for all {len(cells)} cells (max {ent.max():.3g})")
    # 5. LMIs with the multipliers
    method, rate = pr["method"], float(pr["rate"])
    P = [_arr(x, "P", 2) for x in pr["P"]]
    G = None if pr.get("G") is None else _arr(pr["G"], "G", 2)
    ell = _arr(pr["multipliers"]["ell"], "multipliers.ell", 2)
    lam = _arr(pr["multipliers"]["lam"], "multipliers.lam", 2)
    if any(not _close(Pi, Pi.T, 1e-12) for Pi in P):
        fail("a Lyapunov matrix P is not symmetric")
        return
    if (method == "qs" and len(P) != 1) or (method == "pdlf" and (len(P) != len(nodes) or G is None)):
        fail("the Lyapunov data do not match the method and the number of nodes")
        return
    if ell.shape != (len(nodes), n) or lam.shape != (len(nodes), n + nc) or (ell < 0).any() or (lam < 0).any():
        fail("the multipliers are not non-negative arrays of shape (nodes, n) and (nodes, n + nc)")
        return
    U, Vr = cv.remainder_maps(n, T, V, R)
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
            return
        if lo < CHECK_TOL:
            fail(f"LMI ({method}) at rate {rate:.8g} does not hold: lambda_min = {lo:.3g}",
                 node=a, point=nodes[a].tolist(), eigenvalue=lo)
            return
    done.append(f"{kind}/{i}: {len(nodes)} {method} multiplier LMIs hold at rate {rate:.8g} (min {worst:.3g})")
    if pr["solver"].get("status") != "optimal":
        fail(f"the solver status {pr['solver'].get('status')!r} was recorded as a proof (only 'optimal' counts)")
    # 6. lift against the problem file
    if rebuild_ctx is not None:
        lg = cv.affine_lift(rebuild_ctx["plant"], rebuild_ctx["box"].scaled(float(pr["gamma"])), Ts)
        if (tuple(lg.basis) != lift.basis or not _close(lg.X0, X0) or not _close(lg.Xk, Xk) or not _close(lg.C0, C0)
                or not _close(lg.Ck, Ck_l) or (lg.box.lo < pbox.lo - 1e-9 * np.abs(pbox.lo)).any()
                or (lg.box.hi > pbox.hi + 1e-9 * np.abs(pbox.hi)).any()):
            fail("the stored lift or phi-box does not contain the problem's box scaled by gamma")
            return
        done.append(f"{kind}/{i}: lift re-derived from the problem file (exact identity) and its phi-box contains the box")


def _rebuild_context(cert, kind, ctrl, plant):
    from .box import Box
    from .loop import closed_loop_matrix
    from .smc import Controller

    m, p = len(ctrl["Dk"]), len(ctrl["Dk"][0])
    nc = len(ctrl["Ak"])
    K = Controller(kind=kind, Ak=np.asarray(ctrl["Ak"], float).reshape(nc, nc),
                   Bk=np.asarray(ctrl["Bk"], float).reshape(nc, p), Ck=np.asarray(ctrl["Ck"], float).reshape(m, nc),
                   Dk=np.asarray(ctrl["Dk"], float), Ts=float(cert["ts"]), S=np.asarray(ctrl["S"], float),
                   Phi=np.asarray(ctrl["Phi"], float))
    return {"plant": plant, "box": Box.from_dict(cert["box"]), "closed_loop": closed_loop_matrix,
            "controller": K}


def _check_entry(cert, label, kind, entry, fails, done, plant):
    try:
        ctx = _rebuild_context(cert, kind, entry["controller"], plant) if plant is not None else None
        proofs = entry.get("proofs", [])
        for i, pr in enumerate(proofs):
            _check_proof(label, i, pr, entry["controller"], fails, done, ctx)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        fails.append(Failure(label, None, f"malformed certificate entry ({type(exc).__name__}: {exc})"))
        return
    # headline claims must be backed by a proof
    rates = {round(float(p["rate"]), 12) for p in proofs if float(p["gamma"]) == 1.0}
    gammas = {round(float(p["gamma"]), 12) for p in proofs if float(p["rate"]) <= 1.0}
    deflated = any(np.size(p["transform"]["deflated"]) for p in proofs)
    for key in ("rate", "complement_rate"):
        val = entry.get(key)
        if val is not None and round(float(val), 12) not in rates:
            fails.append(Failure(label, None, f"the stated {key} {val} is not the rate of any proof on the box"))
    if entry.get("rate") is not None and deflated:
        fails.append(Failure(label, None, "a full-state rate is stated although a unit-circle mode was deflated"))
    if entry.get("rate") is not None and float(entry["rate"]) >= 1.0:
        fails.append(Failure(label, None, "a rate >= 1 is not a strict margin"))
    if entry.get("strict") and (entry.get("rate") is None or deflated):
        fails.append(Failure(label, None, "'strict' is true but no full-state rate < 1 is proven"))
    g = entry.get("gamma")
    if g is not None and float(g) != 1.0 and round(float(g), 12) not in gammas:
        fails.append(Failure(label, None, f"the stated gamma {g} is not the gamma of any proof"))
    if g is not None and float(g) == 1.0 and not (rates or gammas):
        fails.append(Failure(label, None, "gamma = 1 is stated without a proof on the box"))


def check(cert, *, plant=None) -> CheckResult:
    """Re-verify a certificate without any solver (module docstring).

    Parameters
    ----------
    cert : dict, Certificate or path
    plant : SymbolicPlant or None
        The plant of the problem file the certificate names (the orchestration layer loads it:
        :func:`studio.pipeline.check`). Given, the plant lift and the closed loop are also re-derived from
        it through ``studio.loop.closed_loop_matrix``; None checks the stored data alone.

    Returns
    -------
    CheckResult
        ``valid`` False with the failures (controller, proof, node, φ point, eigenvalue) otherwise.
    """
    if isinstance(cert, Certificate):
        cert = dict(cert.data)
    elif not isinstance(cert, Mapping):
        cert = load(cert)
    fails: list[Failure] = []
    done: list[str] = []
    if cert.get("digest") != digest(cert):
        fails.append(Failure("*", None, "content digest mismatch: the certificate was edited after it was issued"))
    for kind, entry in cert.get("controllers", {}).items():
        _check_entry(cert, kind, kind, entry, fails, done, plant)
        for name, d in (entry.get("designs") or {}).items():
            if isinstance(d, Mapping) and "controller" in d:
                _check_entry(cert, f"{kind}/{name}", kind, d, fails, done, plant)
    return CheckResult(valid=not fails, failures=tuple(fails), checked=tuple(done), rebuilt=plant is not None)
