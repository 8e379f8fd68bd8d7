"""Synthesis of the surface M, the reaching law Φ and the observer gain L (docs/methods.md §2.4, §3.2, §7).

The LMIs only *propose*; the certificate (:mod:`studio.lmi.certify`, sound cover of the whole box) decides.

* **Surface** (docs/methods.md §1.2, §2.4, §7 step 4): choosing M is a static-output-feedback problem for the
  reduced triples ``(Ã_i, B̃_i, C̃ = [0 I])`` of the vertex plants, taken in the *nominal* canonical
  coordinates. The structured-slack LMI (Dong & Yang 2007 idea) with ``G = [[G11, G12], [0, G22]]``
  (so ``C̃ G = G22 C̃``) and ``W = K G22``::

      [[P_i, ((A_i - cI) G + B_i [0 W]) / r], [(·)ᵀ, G + Gᵀ - P_i]] ≻ 0   for all i,   K = W G22⁻¹

  with ``A_i = Ã_i``, ``B_i = -B̃_i``, ``K = M`` places every sliding eigenvalue of every vertex in the
  disk ``D(c, r)`` (sufficient, by the PDLF argument of §2.2).
* **Observer** (docs/methods.md §3.2): the error dynamics of (23)-(24) are ``A_ξξ + L A_σξ`` in our sign
  convention (:func:`studio.smc.observer_gain`), so the primal extended LMI with ``Y = G L`` reads::

      [[P_i, ((G A_ξξ,i + Y A_σξ,i - cG) / r)ᵀ], [(G A_ξξ,i + Y A_σξ,i - cG) / r, G + Gᵀ - P_i]] ≻ 0

  over the vertex pairs, ``L = G⁻¹ Y`` (docs/methods.md writes ``-Y A_mξ`` for the paper's ``- L`` form).
* **Φ** and the disks are chosen by a small search; every candidate loop is built by :mod:`studio.smc`
  and :func:`studio.loop.closed_loop_matrix`, screened by the spectral radii at the nodes of the same
  cover the certificate uses (a necessary condition), and the best few are certified over the whole box.

Vertex set: the corners of the φ-box of the certificate's lift (a superset of the physical box), so the
designs are robust exactly where the certificate needs them.

Speed (this is meant to be the default design step of ``studio run``): the synthesis LMIs are small
compiled DPP problems (a few ms each); the screening needs only the spectral radii at the cover nodes, which
:func:`node_radius` gets from the closed loops at the φ-box corners without building covers (no remainder
bounds, no lift per candidate); the best proposals are certified in parallel processes
(:func:`studio.lmi.certify.certify_controllers`). :func:`synthesize_design` is the one-law entry point and
raises :class:`~studio.errors.InfeasibleError` when no LMI design exists; :func:`compare_designs` and
:func:`add_designs` (``studio certify --synthesize``) set the three designs side by side. This module uses
:mod:`studio.lmi.certify`, never the reverse.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import cvxpy as cp
import numpy as np

from ..box import grid_cells
from ..certificate import Certificate
from ..errors import DesignError, DimensionError, InfeasibleError, StructureError, StudioError
from ..loop import closed_loop_matrix
from ..paper import HAND_PICKED
from ..smc import build_controller, sigma_coordinates, surface_from_M, surface_from_S
from ..structure import canonical_form
from ._solve import solve
from .certify import Progress, cached_lift, certify_controllers, controller_record, drop_unit_eigenvalues

if TYPE_CHECKING:
    from ..box import Box
    from ..cover import Lift
    from ..discretize import DiscretePlant
    from ..plant import SymbolicPlant
    from ..smc import Controller, Design
    from ..structure import CanonicalForm

__all__ = [
    "sof_structured_slack",
    "robust_observer_gain",
    "vertex_plants",
    "design_plants",
    "reduced_triples",
    "observer_pairs",
    "node_radius",
    "candidate_designs",
    "synthesize_design",
    "compare_designs",
    "add_designs",
    "design_jobs",
    "racing",
]


SURFACE_DISKS = ((0.0, 0.995), (0.5, 0.495), (0.7, 0.295), (0.8, 0.195), (0.88, 0.115), (0.92, 0.075))
"""(centre, radius) of the sliding-eigenvalue disks tried; all reach 0.99 so the near-fixed mode fits."""
PHIS = (0.0, 0.3, 0.5, 0.7, 0.85)
OBSERVER_DISKS = ((0.0, 0.9), (0.0, 0.95), (0.45, 0.5), (0.6, 0.38))
"""Observer-error disks tried (robust over the vertex pairs; small disks are infeasible on the quarter car)."""


def _disk_radii(mats, center, radius):
    return np.array([np.max(np.abs(np.linalg.eigvals(M) - center)) / radius if M.size else 0.0 for M in mats])


_COMPILED: dict = {}


def _sof_problem(N: int, nx: int, m: int, q: int):
    """DPP problem of :func:`sof_structured_slack` for N vertices (parameters ``(A_i - cI)/r``, ``B_i/r``)."""
    key = ("sof", N, nx, m, q)
    if key in _COMPILED:
        return _COMPILED[key]
    n1 = nx - q
    G22 = cp.Variable((q, q))
    W = cp.Variable((m, q))
    if n1:
        G = cp.bmat([[cp.Variable((n1, n1)), cp.Variable((n1, q))], [np.zeros((q, n1)), G22]])
        WC = cp.hstack([np.zeros((m, n1)), W])
    else:
        G, WC = G22, W
    t = cp.Variable()
    A = [cp.Parameter((nx, nx)) for _ in range(N)]
    B = [cp.Parameter((nx, m)) for _ in range(N)]
    cons = [t <= 1.0, cp.bmat([[np.eye(nx), G], [G.T, np.eye(nx)]]) >> 0]
    for Ai, Bi in zip(A, B):
        P = cp.Variable((nx, nx), symmetric=True)
        X = Ai @ G + Bi @ WC
        L = cp.bmat([[P, X], [X.T, G + G.T - P]])
        cons.append(0.5 * (L + L.T) >> t * np.eye(2 * nx))
    prob = cp.Problem(cp.Maximize(t), cons)
    _COMPILED[key] = (prob, A, B, t, G22, W)
    return _COMPILED[key]


def sof_structured_slack(A_list: Sequence[np.ndarray], B_list: Sequence[np.ndarray], q: int, *, center: float = 0.0,
                         radius: float = 1.0, margin: float = 1e-7) -> dict:
    """Robust static output feedback ``A_i + B_i K [0 I_q]`` in the disk ``D(center, radius)`` (docs/methods.md §2.4).

    Parameters
    ----------
    A_list : sequence of (nx, nx) arrays, B_list : sequence of (nx, m) arrays
        Vertices of the polytope (for the surface: ``Ã_i`` and ``-B̃_i``).
    q : int
        Number of measured (last) states, ``C = [0 I_q]``.
    center, radius : float
        The disk.

    Returns
    -------
    dict
        ``K`` (m, q) or None, ``feasible`` (status 'optimal', margin t >= margin and every vertex loop
        inside the disk in NumPy), ``status``, ``t``, ``vertex_radii`` (max |λ - c| / r per vertex).
    """
    A_list = [np.asarray(A, dtype=float) for A in A_list]
    B_list = [np.asarray(B, dtype=float) for B in B_list]
    if not A_list or len(A_list) != len(B_list):
        raise DimensionError("sof_structured_slack needs as many A_i as B_i (at least one vertex)")
    nx, m = B_list[0].shape
    if not 0 <= q <= nx or radius <= 0:
        raise DimensionError(f"sof_structured_slack: need 0 <= q <= {nx} measured states and radius > 0")
    if q == 0:
        rad = _disk_radii(A_list, center, radius)
        return {"K": np.zeros((m, 0)), "feasible": bool(rad.max() < 1), "status": "no freedom", "t": None,
                "vertex_radii": rad.tolist()}
    prob, A, B, t, G22, W = _sof_problem(len(A_list), nx, m, q)
    for par, Ai in zip(A, A_list):
        par.value = (Ai - center * np.eye(nx)) / radius
    for par, Bi in zip(B, B_list):
        par.value = Bi / radius
    rec = solve(prob, canon_backend=cp.CPP_CANON_BACKEND)
    out = {"K": None, "feasible": False, "status": rec.status, "t": None, "vertex_radii": None}
    if not rec.accepted or t.value is None:
        return out
    out["t"] = float(t.value)
    G22v = np.array(G22.value)
    if np.linalg.svd(G22v, compute_uv=False)[-1] < 1e-12:
        return out
    K = np.array(W.value) @ np.linalg.inv(G22v)
    Ct = np.hstack([np.zeros((q, nx - q)), np.eye(q)])
    rad = _disk_radii([Ai + Bi @ K @ Ct for Ai, Bi in zip(A_list, B_list)], center, radius)
    out.update(K=K, vertex_radii=rad.tolist(), feasible=bool(out["t"] >= margin and rad.max() < 1.0))
    return out


def _observer_problem(N: int, k: int, m: int):
    key = ("obs", N, k, m)
    if key in _COMPILED:
        return _COMPILED[key]
    G = cp.Variable((k, k))
    Y = cp.Variable((k, m))
    t = cp.Variable()
    A = [cp.Parameter((k, k)) for _ in range(N)]
    B = [cp.Parameter((m, k)) for _ in range(N)]
    cons = [t <= 1.0, cp.bmat([[np.eye(k), G], [G.T, np.eye(k)]]) >> 0]
    for Ai, Bi in zip(A, B):
        P = cp.Variable((k, k), symmetric=True)
        X = G @ Ai + Y @ Bi
        L = cp.bmat([[P, X.T], [X, G + G.T - P]])
        cons.append(0.5 * (L + L.T) >> t * np.eye(2 * k))
    prob = cp.Problem(cp.Maximize(t), cons)
    _COMPILED[key] = (prob, A, B, t, G, Y)
    return _COMPILED[key]


def robust_observer_gain(Axx_list: Sequence[np.ndarray], Asx_list: Sequence[np.ndarray], *, center: float = 0.0,
                         radius: float = 0.5, margin: float = 1e-7) -> dict:
    """Observer gain L with ``A_ξξ,i + L A_σξ,i`` in ``D(center, radius)`` at every vertex (docs/methods.md §3.2).

    Returns ``{"L", "feasible", "status", "t", "vertex_radii"}`` (``feasible``: status 'optimal', margin
    and the NumPy check of every vertex).
    """
    Axx_list = [np.asarray(A, dtype=float) for A in Axx_list]
    Asx_list = [np.asarray(A, dtype=float) for A in Asx_list]
    k = Axx_list[0].shape[0]
    m = Asx_list[0].shape[0]
    if k == 0:
        return {"L": np.zeros((0, m)), "feasible": True, "status": "no observer", "t": None, "vertex_radii": []}
    prob, A, B, t, G, Y = _observer_problem(len(Axx_list), k, m)
    for par, Ai in zip(A, Axx_list):
        par.value = (Ai - center * np.eye(k)) / radius
    for par, Bi in zip(B, Asx_list):
        par.value = Bi / radius
    rec = solve(prob)
    out = {"L": None, "feasible": False, "status": rec.status, "t": None, "vertex_radii": None}
    if not rec.accepted or t.value is None:
        return out
    out["t"] = float(t.value)
    Gv = np.array(G.value)
    if np.linalg.svd(Gv, compute_uv=False)[-1] < 1e-12:
        return out
    Lg = np.linalg.solve(Gv, np.array(Y.value))
    rad = _disk_radii([Axx + Lg @ Asx for Axx, Asx in zip(Axx_list, Asx_list)], center, radius)
    out.update(L=Lg, vertex_radii=rad.tolist(), feasible=bool(out["t"] >= margin and rad.max() < 1.0))
    return out


# ------------------------------------------------------------------------------------------ vertex data


def vertex_plants(lift: Lift, Ts: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(A_d, B_d, C)`` at the corners of the lift's φ-box (exact ZOH)."""
    from ..discretize import zoh

    nodes, _, _, _ = grid_cells(lift.box, [2] * lift.box.d)
    out = []
    for ph in nodes:
        Ac, Bc, C = lift.matrices(ph)
        Ad, Bd = zoh(Ac, Bc, Ts)
        out.append((Ad, Bd, C))
    return out


MAX_SYNTHESIS_VERTICES = 64
"""Vertices the synthesis LMIs take at most (each adds one LMI block): beyond, the φ-images of the physical box's
corners (a seeded sample of them if those are more) stand for the 2^r corners of the φ-box."""
MAX_SCREEN_NODES = 4096
"""Cover nodes the screening takes at most (a spectral radius each, no solver): beyond, the physical corners and a
seeded sample of the φ-box corners."""


def _corner_sample(d: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """``k`` distinct corners of the unit d-cube (0/1 rows): all of them if ``2^d <= k``, else the lowest and the
    highest corner and a seeded random sample."""
    if d < 31 and 2**d <= k:
        return np.array(list(itertools.product((0, 1), repeat=d)), dtype=float).reshape(-1, d)
    rows = {tuple([0] * d), tuple([1] * d)}
    while len(rows) < k:
        rows.add(tuple(int(x) for x in rng.integers(0, 2, size=d)))
    return np.array(sorted(rows), dtype=float)


def _plants_at(lift: Lift, Ts: float, phis: Sequence[np.ndarray]) -> list:
    from ..discretize import zoh

    out = []
    for ph in phis:
        Ac, Bc, C = lift.matrices(ph)
        Ad, Bd = zoh(Ac, Bc, Ts)
        out.append((Ad, Bd, C))
    return out


def design_plants(lift: Lift, Ts: float, *, max_vertices: int = MAX_SYNTHESIS_VERTICES,
                  max_screen: int = MAX_SCREEN_NODES, seed: int = 0) -> tuple[list, list, str]:
    """``(synthesis plants, screening plants, what they are)`` with a cost bounded in the number of ratios r.

    Up to ``max_vertices`` φ-box corners both are :func:`vertex_plants` (the nodes of the default cover). Beyond,
    the synthesis takes the plants at the physical box's corners (their φ-images, at most ``max_vertices``: a seeded
    sample of the 2^d corners) and the screening the φ-box corners if they are at most ``max_screen``, else those
    physical plants and a seeded sample of ``max_screen`` φ-box corners. The LMIs only propose and the screening
    is a necessary condition: the certificate decides on the whole box.
    """
    r = lift.box.d
    if r < 31 and 2**r <= max_vertices:
        plants = vertex_plants(lift, Ts)
        return plants, plants, f"the {len(plants)} corners of the phi-box"
    rng = np.random.default_rng(seed)
    tb = lift.theta_box
    U = _corner_sample(tb.d, max_vertices, rng)
    phys = _plants_at(lift, Ts, [lift.phi(tb.lo + u * tb.widths) for u in U])
    if r < 31 and 2**r <= max_screen:
        screen = vertex_plants(lift, Ts)
        what = f"{len(phys)} physical corners (synthesis), the {len(screen)} phi-box corners (screening)"
    else:
        V = _corner_sample(r, max_screen, rng)
        screen = phys + _plants_at(lift, Ts, lift.box.lo + V * lift.box.widths)
        what = (f"{len(phys)} physical corners (synthesis), those and {len(V)} of the 2^{r} phi-box corners "
                f"(screening)")
    return phys, screen, what


def reduced_triples(cf: CanonicalForm, plants: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                    ) -> tuple[list, list]:
    """``(Ã_i, B̃_i)`` of each vertex plant in the nominal canonical coordinates ``T_can``.

    docs/methods.md §7, step 4.
    """
    r, n1, q, m = cf.sizes
    s = slice(r, r + n1 + q)
    At, Bt = [], []
    for A, _B, _ in plants:
        Ac = cf.T_can @ A @ cf.T_can_inv
        At.append(Ac[s, s])
        Bt.append(Ac[s, r + n1 + q :])
    return At, Bt


def observer_pairs(cf: CanonicalForm, S: np.ndarray, plants: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                   ) -> tuple[list, list]:
    """``(A_ξξ,i, A_σξ,i)`` of each vertex plant in the nominal M–S coordinates of the surface S."""
    T_z = sigma_coordinates(cf, S).T_z
    Tzi = np.linalg.inv(T_z)
    n, p, m = cf.n, cf.p, cf.m
    Axx, Asx = [], []
    for A, _, _ in plants:
        Az = T_z @ A @ Tzi
        Axx.append(Az[: n - p, : n - p])
        Asx.append(Az[n - m :, : n - p])
    return Axx, Asx


# ------------------------------------------------------------------------------------------- candidates


def node_radius(plants: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], K: Controller, *,
                unit_tol: float = 1e-9) -> float:
    """Largest spectral radius of the loops at the cover nodes, without the common z = 1 modes (no solver).

    ``plants``: the ``(A_d, B_d, C)`` at the nodes of the default cover (the φ-box corners,
    :func:`vertex_plants`). If every node loop has k >= 1 eigenvalues within ``unit_tol`` of 1 (the invariant
    zero z = 1 met by an integrator, once per drive on a multi-post rig, which the cover deflates when it
    proves the directions invariant), the k nearest to 1 are left out at every node: the spectrum of the
    quotient the certificate sees. Where the directions are invariant at the nodes this equals the largest
    node radius of the certificate matrices of :func:`studio.cover.cover_box` (a similarity and the quotient by
    an invariant subspace do not move the other eigenvalues) at a fraction of the cost: no remainder bounds, no
    lift (``tests/test_lmi.py`` checks the two against each other). Where they are proven on the physical box
    only (a node of the φ-box that no physical plant reaches), the cover's quotient at that node is a
    compression, not a quotient, and its radius may differ slightly.
    """
    lams = [np.linalg.eigvals(closed_loop_matrix(A, B, C, K)) for A, B, C in plants]
    k = min((int(np.sum(np.abs(lam - 1.0) < unit_tol)) for lam in lams), default=0)
    if k:
        lams = [drop_unit_eigenvalues(lam, k, tol=unit_tol) for lam in lams]
    return float(max((np.abs(lam).max() if lam.size else 0.0) for lam in lams))


def candidate_designs(plant: SymbolicPlant, Ts: float, box: Box, kind: str, *, nominal: DiscretePlant,
                      lift: Lift | None = None, surface_disks: Sequence = SURFACE_DISKS, phis: Sequence = PHIS,
                      observer_disks: Sequence = OBSERVER_DISKS, progress: Progress = None) -> dict:
    """LMI proposals for one controller kind, screened at the cover nodes (module docstring).

    Parameters
    ----------
    plant : SymbolicPlant; Ts : float; box : Box (physical)
    kind : ``"smc"``, ``"smc_de"`` or ``"smc_seo"``
    nominal : DiscretePlant
        The nominal physical model the canonical form (and the controllers) are built on.
    progress : callable, optional
        Receives a short status string when the proposals are screened.

    Returns
    -------
    dict
        ``candidates`` (list, best screened first: surface disk, Φ, observer disk, S, M, L, node radius,
        the Controller under ``"controller"``), ``lmi`` (statuses of every synthesis LMI), ``time``.
    """
    t0 = time.perf_counter()
    lift = lift if lift is not None else cached_lift(plant, box, Ts)
    cf = canonical_form(nominal.A, nominal.B, nominal.C)
    plants, screen, _ = design_plants(lift, Ts)  # the nodes of the default cover (2 per φ) where they are few
    At, Bt = reduced_triples(cf, plants)
    r, n1, q, m = cf.sizes
    lmi_log, cands = [], []
    surfaces = []
    for c, rad in surface_disks:
        res = sof_structured_slack(At, [-B for B in Bt], q, center=c, radius=rad)
        lmi_log.append({"what": "surface (methods §2.4)", "disk": [c, rad], "status": res["status"],
                        "feasible": res["feasible"], "t": res["t"]})
        if res["feasible"]:
            try:
                surfaces.append(((c, rad), surface_from_M(cf, res["K"], how="lmi")))
            except (DesignError, StructureError):
                continue
    observers: dict = {}
    for (disk, surf), phi in itertools.product(surfaces, phis):
        Phi = np.diag([float(phi)] * m)
        obs_list = [(None, None)]
        if kind == "smc_seo":
            key = tuple(disk)
            if key not in observers:
                observers[key] = []
                Axx, Asx = observer_pairs(cf, surf.S, plants)
                for oc, orad in observer_disks:
                    ores = robust_observer_gain(Axx, Asx, center=oc, radius=orad)
                    lmi_log.append({"what": "observer (methods §3.2)", "surface_disk": list(disk), "disk": [oc, orad],
                                    "status": ores["status"], "feasible": ores["feasible"], "t": ores["t"]})
                    if ores["feasible"]:
                        observers[key].append(((oc, orad), ores["L"]))
            obs_list = observers[key]
        for odisk, L in obs_list:
            try:
                extra = {"L": L} if kind == "smc_seo" else {}
                K = build_controller(kind, cf, surf, Phi, Ts=Ts, **extra)
                rad = node_radius(screen, K)
            except (DesignError, StructureError, StudioError, np.linalg.LinAlgError):
                continue
            cands.append({"surface_disk": list(disk), "Phi": float(phi), "observer_disk": None if odisk is None
                          else list(odisk), "node_radius": rad, "controller": K,
                          "S": np.asarray(surf.S).tolist(), "M": np.asarray(surf.M).tolist(),
                          "L": None if K.L is None else np.asarray(K.L).tolist()})
    cands.sort(key=lambda d: d["node_radius"])
    if progress is not None:
        progress(f"{len(cands)} LMI proposals screened ({len(lmi_log)} synthesis LMIs)")
    return {"candidates": cands, "lmi": lmi_log, "time": time.perf_counter() - t0}


def _margin_key(e: dict):
    """Order of certified results: strict rate, then complement rate, then γ (larger is better)."""
    if e.get("strict") and e.get("rate") is not None:
        return (3, -e["rate"], e.get("gamma") or 0.0)
    if e.get("complement_rate") is not None:
        return (2, -e["complement_rate"], e.get("gamma") or 0.0)
    return (1, e.get("gamma") or 0.0, 0.0)


def _summary(e: dict) -> dict:
    c = e.get("controller", {})
    return {"strict": e.get("strict"), "rate": e.get("rate"), "complement_rate": e.get("complement_rate"),
            "gamma": e.get("gamma"), "S": c.get("S"), "Phi": c.get("Phi"), "L": c.get("L")}


def _infeasible_text(kind: str, cand: dict) -> str:
    """What was tried and what would make a synthesis feasible (for :class:`~studio.errors.InfeasibleError`)."""
    surf = [e for e in cand["lmi"] if e["what"].startswith("surface")]
    obs = [e for e in cand["lmi"] if e["what"].startswith("observer")]
    n_s = sum(1 for e in surf if e["feasible"])
    txt = (f"no LMI design for {kind!r}: the surface LMI (docs/methods.md §2.4, robust over the {2}^d corners of the "
           f"phi-box) was feasible for {n_s} of {len(surf)} sliding-eigenvalue disks")
    if kind == "smc_seo":
        feasible = sum(1 for e in obs if e["feasible"])
        txt += f", the observer LMI (docs/methods.md §3.2) for {feasible} of {len(obs)} disks"
    return txt + (
        "; to make it feasible: shrink the parameter box ([parameters.box]; the certificate's gamma of the "
        "problem file's design tells how far it is robust), allow larger disks (search={'surface_disks': ..., "
        "'observer_disks': ...} with radii closer to 1), or measure an output that makes the reduced plant "
        "better conditioned"
    )


def _design_entry(c: dict, e: dict) -> dict:
    e["controller"] = controller_record(c["controller"])
    e["design"] = {"name": "synthesised", "source": "LMI proposals (methods §2.4 surface, §3.2 observer) + Phi "
                   "search, screened at the cover nodes, certified over the box",
                   "surface_disk": c["surface_disk"], "Phi": c["Phi"], "observer_disk": c["observer_disk"],
                   "M": c["M"], "node_radius": c["node_radius"]}
    return e


def _pick(cand: dict, entries: Sequence[dict]) -> tuple[dict | None, list]:
    """The best certified of the certified candidates (``_margin_key``; ties: the better screened)."""
    tried, best = [], None
    for c, e in zip(cand["candidates"], entries):
        e = _design_entry(c, e)
        tried.append(_summary(e) | {"surface_disk": c["surface_disk"], "Phi": c["Phi"],
                                    "observer_disk": c["observer_disk"]})
        if best is None or _margin_key(e) > _margin_key(best):
            best = e
    if best is not None:
        best["design"]["synthesis"] = {"lmi": cand["lmi"], "screened": len(cand["candidates"]),
                                       "certified": tried, "time": cand["time"]}
    return best, tried


def _certify_racing(plant, Ts, box, jobs: dict, *, workers, progress, opts) -> dict:
    """Certify ``jobs`` (name -> Controller; proposals named ``<kind>/synthesised/<i>``, best screened first):
    the first proposal of each kind with everything else, each other one racing it as soon as it is done.

    A later proposal only matters if it beats the first one's rate, so it is certified with that rate as
    ``rate_target`` (:func:`studio.lmi.certify.certify_controller`): one solve at the rate to beat, and the
    searches stop there if it gives no proof. The choice is the one that certifying all in full would make.
    """
    entries = certify_controllers(plant, Ts, box, jobs, workers=workers, progress=progress, after=racing(jobs),
                                  **opts)
    return {name: entries[name] for name in jobs}


def racing(jobs: Mapping[str, Controller]) -> dict:
    """The ``after`` argument of :func:`studio.lmi.certify.certify_controllers` for proposals named
    ``<kind>/synthesised/<i>``: each later proposal waits for (and races) the first one of its kind."""
    later = [name for name in jobs if "/synthesised/" in name and not name.endswith("/synthesised/0")]
    return {name: (name.rsplit("/", 1)[0] + "/0", _race) for name in later}


def _race(e0: dict) -> dict:
    """Options of a later proposal racing the first one's certified rate (none if it has no rate)."""
    target = e0.get("rate") if e0.get("strict") else e0.get("complement_rate")
    if target is None:
        return {}
    return {"rate_target": float(target), "target_strict": bool(e0.get("strict"))}


def synthesize_design(plant: SymbolicPlant, Ts: float, box: Box, kind: str, *, nominal: DiscretePlant,
                      lift: Lift | None = None, n_certify: int = 2, search: Mapping | None = None,
                      workers: int | None = None, progress: Progress = None, **opts: object) -> dict:
    """Synthesise, screen and certify one controller kind: the design :func:`compare_designs` calls
    ``synthesised`` (docs/methods.md §2.4, §3.2, §7).

    Parameters
    ----------
    plant : SymbolicPlant; Ts : float; box : Box (physical); kind : controller kind
    nominal : DiscretePlant
        The nominal physical model (canonical form, controllers).
    n_certify : int
        How many of the best-screened proposals are certified over the box: the first in full, the others
        racing its rate (:func:`_certify_racing`; in parallel across ``workers`` where possible).
    search : dict, optional
        Narrows ``surface_disks``, ``phis``, ``observer_disks`` of :func:`candidate_designs`.
    progress : callable, optional
        Short status strings.
    **opts
        Options of :func:`studio.lmi.certify.certify_controller` (``method``, ``find_gamma``, ...).

    Returns
    -------
    dict
        ``controller`` (the chosen :class:`~studio.smc.Controller`), ``entry`` (its certificate entry, with
        ``design``), ``certified`` (summaries of the certified proposals), ``time``.

    Raises
    ------
    InfeasibleError
        If no LMI proposal exists (every surface or observer LMI infeasible); the message says what was
        tried and what would make it feasible.
    """
    t0 = time.perf_counter()
    cand = candidate_designs(plant, Ts, box, kind, nominal=nominal, lift=lift, progress=progress, **(search or {}))
    if not cand["candidates"]:
        raise InfeasibleError(_infeasible_text(kind, cand))
    top = cand["candidates"][:n_certify]
    entries = _certify_racing(plant, Ts, box, {f"{kind}/synthesised/{i}": c["controller"]
                                                      for i, c in enumerate(top)},
                                     workers=workers, progress=progress, opts=opts)
    best, tried = _pick({**cand, "candidates": top}, list(entries.values()))
    best["design"]["synthesis"]["screened"] = len(cand["candidates"])
    chosen = top[[e is best for e in entries.values()].index(True)]["controller"]
    return {"controller": chosen, "entry": best, "certified": tried, "time": time.perf_counter() - t0}


def _design_jobs(plant, Ts, nominal_params, model, design, box, kind, *, n_certify, search, progress):
    """The controllers to certify for :func:`compare_designs` of one kind, and what they came from."""
    from ..discretize import discretize

    jobs, meta = {}, {"kind": kind, "hand_picked": None, "cand": None, "note": None}
    cf_model = design.canonical
    if cf_model.m == 1 and cf_model.p == 2:
        surf = surface_from_S(cf_model, [list(r) for r in HAND_PICKED["S"]], model.C, model.B)
        extra = {"poles": "deadbeat"} if kind == "smc_seo" else {}
        jobs[f"{kind}/hand_picked"] = build_controller(kind, cf_model, surf, np.diag(HAND_PICKED["Phi"]), Ts=Ts,
                                                       **extra)
        meta["hand_picked"] = f"{kind}/hand_picked"
    else:
        meta["note"] = (f"the paper's S is for p = 2, m = 1; this plant has p = {cf_model.p}, "
                        f"m = {cf_model.m}")
    nominal = discretize(plant, dict(nominal_params), Ts)
    cand = candidate_designs(plant, Ts, box, kind, nominal=nominal, progress=progress, **(search or {}))
    cand = {**cand, "candidates_all": len(cand["candidates"]), "candidates": cand["candidates"][:n_certify]}
    for i, c in enumerate(cand["candidates"]):
        jobs[f"{kind}/synthesised/{i}"] = c["controller"]
    meta["cand"] = cand
    return jobs, meta


def _assemble(meta, baseline, design, entries, jobs) -> dict:
    """The ``designs`` of one kind (see :func:`compare_designs`) from the certified jobs."""
    kind = meta["kind"]
    pp = {k: v for k, v in baseline.items() if k != "designs"}
    if "controller" not in pp and kind in design.controllers:
        pp["controller"] = controller_record(design.controllers[kind])
        pp["design"] = {"name": "pole_placement", "source": "the problem file's [controller] section"}
    out: dict = {"pole_placement": pp}
    if meta["hand_picked"] is not None:
        name = meta["hand_picked"]
        e = entries[name]
        e["controller"] = controller_record(jobs[name])
        e["design"] = {"name": "hand_picked", "source": "docs/paper.md: S = [0.123, 0.00058], Phi = 0, dead-beat L"}
        out["hand_picked"] = e
    else:
        out["hand_picked"] = {"note": meta["note"]}
    cand = meta["cand"]
    best, _ = _pick(cand, [entries[f"{kind}/synthesised/{i}"] for i in range(len(cand["candidates"]))])
    if best is None:
        out["synthesised"] = {"note": _infeasible_text(kind, cand), "lmi": cand["lmi"]}
    else:
        best["design"]["synthesis"]["screened"] = cand["candidates_all"]
        out["synthesised"] = best
    out["summary"] = {name: _summary(e) for name, e in out.items() if isinstance(e, dict) and "controller" in e}
    return out


def compare_designs(plant: SymbolicPlant, Ts: float, nominal_params: Mapping[str, float], model: DiscretePlant,
                    design: Design, box: Box, kind: str, *, baseline: dict, method: str = "pdlf",
                    counts: Sequence[int] | None = None, gamma_max: float = 2.0, find_gamma: bool = True,
                    max_nodes: int = 64, n_certify: int = 2, search: Mapping | None = None, rate_tol: float = 1e-4,
                    workers: int | None = None, progress: Progress = None) -> dict:
    """The three designs of one controller kind side by side, each certified over the same box.

    ``plant`` is the SymbolicPlant, ``nominal_params`` its nominal parameter values, ``model`` the design
    model (DiscretePlant) and ``design`` the problem file's Design.

    ``hand_picked``: the paper's S, Φ = 0, dead-beat L (on the problem's design model; only for p = 2,
    m = 1 plants); ``pole_placement``: the problem file's design (``baseline``, already certified);
    ``synthesised``: the best certified of the ``n_certify`` best-screened LMI proposals of
    :func:`candidate_designs` (on the nominal physical model; ``search`` may narrow its ``surface_disks``,
    ``phis``, ``observer_disks``). The hand-picked design and the first proposal are certified in parallel
    (``workers``, :func:`studio.lmi.certify.certify_controllers`), the other proposals then race the first
    (:func:`_certify_racing`). Returns ``{name: entry, ..., "summary"}``.
    """
    opts = dict(method=method, counts=counts, gamma_max=gamma_max, find_gamma=find_gamma, max_nodes=max_nodes,
                rate_tol=rate_tol)
    jobs, meta = _design_jobs(plant, Ts, nominal_params, model, design, box, kind, n_certify=n_certify,
                              search=search, progress=progress)
    entries = _certify_racing(plant, Ts, box, jobs, workers=workers, progress=progress, opts=opts)
    return _assemble(meta, baseline, design, entries, jobs)


def design_jobs(*, plant: SymbolicPlant, Ts: float, nominal_params: Mapping[str, float], model: DiscretePlant,
                design: Design, box: Box, kinds: Sequence[str], n_certify: int = 2, search: Mapping | None = None,
                progress: Progress = None) -> tuple[dict, dict]:
    """The controllers ``studio certify --synthesize`` certifies besides the problem's laws: per kind the
    hand-picked design and the ``n_certify`` best-screened LMI proposals (:func:`candidate_designs`), as
    ``(jobs, metas)``: name -> Controller, and kind -> what :func:`add_designs` assembles them from."""
    jobs, metas = {}, {}
    for kind in kinds:
        j, metas[kind] = _design_jobs(plant, Ts, nominal_params, model, design, box, kind, n_certify=n_certify,
                                      search=search, progress=None if progress is None else
                                      (lambda msg, kind=kind: progress(f"{kind}: {msg}")))
        jobs.update(j)
    return jobs, metas


def add_designs(cert: Certificate, *, plant: SymbolicPlant, Ts: float, nominal_params: Mapping[str, float],
                model: DiscretePlant, design: Design, box: Box, kinds: Sequence[str] | None = None,
                method: str = "pdlf", counts: Sequence[int] | None = None, gamma_max: float = 2.0,
                find_gamma: bool = True, max_nodes: int = 64, n_certify: int = 2, search: Mapping | None = None,
                workers: int | None = None, progress: Progress = None, prepared: tuple | None = None) -> Certificate:
    """``studio certify --synthesize``: add ``designs`` (:func:`compare_designs`) to every controller entry of a
    certificate (:func:`studio.pipeline.certify`), and re-issue it (new digest).

    The hand-picked designs and the first proposals of all kinds are certified in one pool of ``workers``
    processes, each other proposal racing its first one (:func:`racing`). ``prepared``: ``(jobs, metas,
    entries)`` of :func:`design_jobs` already certified (the caller certified them in the same pool as the
    problem's laws). ``cert`` is not modified; the new certificate is returned.
    """
    t0 = time.perf_counter()
    out = {k: v for k, v in cert.document().items() if k != "digest"}
    if design is None:
        return Certificate.issue(out)
    kinds = list(kinds) if kinds else list(out["controllers"])
    if prepared is None:
        jobs, metas = design_jobs(plant=plant, Ts=Ts, nominal_params=nominal_params, model=model, design=design,
                                  box=box, kinds=kinds, n_certify=n_certify, search=search, progress=progress)
        opts = dict(method=method, counts=counts, gamma_max=gamma_max, find_gamma=find_gamma, max_nodes=max_nodes)
        entries = _certify_racing(plant, Ts, box, jobs, workers=workers, progress=progress, opts=opts)
    else:
        jobs, metas, entries = prepared
    for kind in kinds:
        out["controllers"][kind]["designs"] = _assemble(metas[kind], out["controllers"][kind], design, entries, jobs)
    timing = dict(out.get("timing") or {})
    timing["designs"] = time.perf_counter() - t0
    timing["total"] = float(timing.get("total", 0.0)) + timing["designs"]
    out["timing"] = timing
    return Certificate.issue(out)
