"""Choose the surface (M), Φ and L for the largest *certified* parameter margin (methods.md §2.6).

The closed loop is bilinear in (M, Φ, L) and the plant parameters, so the design is a non-smooth
search over the designer's knobs (the movable sliding-eigenvalue radius of the surface, the reaching
law Φ, the observer pole radius), each candidate built by :mod:`studio.smc` and judged by its
certified γ* from :func:`studio.lmi.certify.certify_controller` (sound cover + PDLF LMIs, NumPy
re-check): a search followed by an LMI certificate, never a margin that is not proven.
"""

from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np

from ..errors import DesignError, StructureError
from ..smc import build_controller, design_surface
from .certify import certify_controller

__all__ = ["synthesize"]


def synthesize(
    plant,
    Ts: float,
    box,
    canonical,
    *,
    kind: str = "smc",
    radii: Sequence[float] = (0.3, 0.6, 0.9),
    phis: Sequence[float] = (0.0, 0.5),
    observer_radii: Sequence[float] = (0.3,),
    gamma_max: float = 2.0,
    gamma_tol: float = 0.1,
) -> dict:
    """Search the design knobs of one controller kind for the largest certified γ*.

    Returns ``{"best": {...}, "candidates": [...]}``; each candidate records its knobs, γ*, the
    certified rate (if any) and ``S``, ``Phi``, ``L``.
    """
    m = canonical.m
    cands = []
    obs = observer_radii if kind == "smc_seo" else (None,)
    for r, phi, ro in itertools.product(radii, phis, obs):
        try:
            surf = design_surface(canonical, radius=float(r))
            extra = {"radius": float(ro)} if ro is not None else {}
            K = build_controller(kind, canonical, surf, np.diag([float(phi)] * m), Ts=Ts, **extra)
        except (DesignError, StructureError) as exc:
            cands.append({"radius": r, "phi": phi, "observer_radius": ro, "gamma": None, "error": str(exc)})
            continue
        e = certify_controller(plant, Ts, box, K, gamma_max=gamma_max, gamma_tol=gamma_tol)
        cands.append({
            "radius": r, "phi": phi, "observer_radius": ro, "gamma": e["gamma"], "rate": e["rate"],
            "complement_rate": e["complement_rate"], "strict": e["strict"],
            "S": np.asarray(K.S).tolist(), "Phi": np.asarray(K.Phi).tolist(),
            "L": None if K.L is None else np.asarray(K.L).tolist(),
        })
    ok = [c for c in cands if c.get("gamma") is not None]
    best = max(ok, key=lambda c: c["gamma"]) if ok else None
    return {"kind": kind, "best": best, "candidates": cands}
