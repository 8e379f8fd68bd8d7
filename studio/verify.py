"""Stage *verify* over the box: every controller simulated on the rig at many points of the parameter box.

Takes the verifier's settings (:class:`studio.problem.VerifySpec`, the problem's ``[verify]`` section); owns the
points it simulates (the model point, the system point, and vertices / a grid / random samples of the box,
:func:`studio.box.box_points`), the closed loops at those points (:func:`loops_at_points`: exact ZOH and
:func:`studio.loop.closed_loop`, the same loop the certificate is about, docs/methods.md §3.3) and the
result, :class:`BoxVerification`: tracking, comfort and drive metrics and the closed-loop spectral
radius at every point, with the worst case and the distribution over the box.

The rig effects (actuator limits, noise, nonlinear terms) are one :class:`studio.rig.Rig`; the
simulation is :func:`studio.kernels.simulate_loops`. A run that diverges (an unstable loop at some point)
counts as the worst case there, not as an error.

:func:`pick_design` chooses among candidate controllers (LMI proposals, bandwidth designs of
:mod:`studio.noise`) the one with the best worst-case tracking over the box among the certified ones,
with :func:`worst_case_evaluator` as the way to evaluate them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .box import box_points
from .certificate import UNIT_TOL
from .comfort import TrackingMetrics, default_band, tracking_metrics, wk_rms
from .discretize import discretize
from .errors import DimensionError
from .kernels import LoopStack, run_statistics, simulate_loops, stack_loops
from .loop import closed_loop
from .metrics import vaf_from_variances
from .problem import VerifySpec
from .rig import Rig, rig_from_settings, zoh_gamma

__all__ = [
    "BoxVerification",
    "is_unstable",
    "unstable_words",
    "plants_at_points",
    "loops_at_points",
    "verify_over_box",
    "worst_case_evaluator",
    "DesignChoice",
    "pick_design",
]

def is_unstable(rho) -> np.ndarray | bool:
    """Whether a closed-loop spectral radius (of :func:`studio.loop.closed_loop` at a parameter point) is a
    growing mode: above ``1 + UNIT_TOL`` (:data:`studio.certificate.UNIT_TOL`, the same line the certificate
    draws between "unstable" and "not strictly stable").

    Why 1e-9 is the right magnitude: the invariant z = 1 mode of the dynamic laws (disturbance estimator,
    observer of the zeros block) is computed by ``eigvals`` to rounding, |λ| - 1 ~ 1e-15 on the paper's loops,
    so it is never called unstable; a radius 1 + 1e-9 would grow by exp(1e-9 N) <= 1.0072 over the longest
    record a problem may hold (``studio.problem.MAX_SAMPLES`` = 7.2e6 samples): a mode the record cannot show.
    Everything above grows visibly and is unstable (1.00095 grows by 1e4 in 10^4 samples)."""
    rho = np.asarray(rho, dtype=float)
    out = ~(rho <= 1.0 + UNIT_TOL)  # NaN (a loop whose eigenvalues cannot be computed) counts as unstable
    return bool(out) if out.ndim == 0 else out


def unstable_words(rho: float) -> str:
    """``"UNSTABLE (spectral radius 1.00095)"``: what every table, page and figure shows instead of a VAF where the
    loop is unstable (:func:`is_unstable`), the radius with enough digits to show it is above 1."""
    rho = float(rho)
    if not np.isfinite(rho):
        return "UNSTABLE (spectral radius not finite)"
    digits = max(6, int(np.ceil(-np.log10(max(rho - 1.0, 1e-15)))) + 3)
    return f"UNSTABLE (spectral radius {rho:.{digits}g})"


@dataclass(frozen=True)
class BoxVerification:
    """The verifier's view of every controller at every point of the box.

    points : the parameter sets; labels : "model", "system", "vertex", "grid" or "random" per point
    metrics : kind -> :class:`studio.comfort.TrackingMetrics` over the points (leading axis S); the band figures
        and the response's W_k only where :func:`verify_over_box` computed them (``spectra``), NaN elsewhere
    spectral_radius, limited : kind -> (S,) arrays; output_names; settings : VerifySpec
    """

    points: tuple
    labels: tuple
    metrics: Mapping
    spectral_radius: Mapping
    limited: Mapping
    output_names: tuple
    settings: VerifySpec
    steps: int

    def unstable(self, kind) -> np.ndarray:
        """(S,) bool: the points where the law's closed loop is unstable (:func:`is_unstable`); their VAF is NaN."""
        return np.asarray(is_unstable(self.spectral_radius[kind]), dtype=bool).reshape(-1)

    def worst(self, kind) -> dict:
        """Worst case over the box for one controller: per output the lowest VAF (and where), the
        largest RMS / peak error; the largest band error and error PSD ratio over the ``band_points`` points where
        they are computed (:func:`verify_over_box` ``spectra``: the system point and the worst points, or all);
        the largest drive peak, stroke and velocity; the largest closed-loop spectral radius. A law unstable at
        any point has no worst VAF: ``vaf`` is None per output,
        ``vaf_point`` the point of the largest radius and ``why_no_vaf`` says so."""
        mt = self.metrics[kind]
        rho = np.asarray(self.spectral_radius[kind])
        i_rho = int(np.argmax(np.where(np.isnan(rho), np.inf, rho)))
        bad = self.unstable(kind)
        p = mt.vaf.shape[1]
        if bad.any():
            words = (f"{unstable_words(rho[i_rho])} at {int(bad.sum())} of {bad.size} points of the box "
                     f"(largest at the {self.labels[i_rho]} point): no VAF where the loop grows")
            vaf = {"vaf": [None] * p, "vaf_point": [dict(self.points[i_rho])] * p,
                   "vaf_point_label": [self.labels[i_rho]] * p, "why_no_vaf": words}
        else:
            i_vaf = np.argmin(mt.vaf, axis=0)
            vaf = {"vaf": [float(mt.vaf[i, j]) for j, i in enumerate(i_vaf)],
                   "vaf_point": [dict(self.points[i]) for i in i_vaf],
                   "vaf_point_label": [self.labels[i] for i in i_vaf]}
        return vaf | {
            "rms_error": np.max(mt.rms_error, axis=0).tolist(),
            "peak_error": np.max(mt.peak_error, axis=0).tolist(),
            "relative_rms_error": np.max(mt.relative_rms_error, axis=0).tolist(),
            "band_rms_error": np.nanmax(mt.band_rms_error, axis=0).tolist(),
            "psd_error_db": np.nanmax(mt.psd_error_db, axis=0).tolist(),
            "band_points": int(np.count_nonzero(~np.isnan(mt.band_rms_error[:, 0]))),
            "drive_peak": np.max(mt.drive_peak, axis=0).tolist(),
            "drive_stroke": np.max(mt.drive_stroke, axis=0).tolist(),
            "drive_velocity_peak": np.max(mt.drive_velocity_peak, axis=0).tolist(),
            "spectral_radius": float(rho[i_rho]),
            "spectral_radius_point": dict(self.points[i_rho]),
            "unstable_points": int(bad.sum()),
            "points_limited": int(np.count_nonzero(self.limited[kind])),
        }

    def distribution(self, kind, q=(0, 5, 50, 95, 100)) -> dict:
        """Percentiles over the points of VAF and relative RMS error per output, and of the spectral radius. The
        VAF percentiles are over the points where the loop is stable (``vaf_points`` of them; None if none is)."""
        mt = self.metrics[kind]
        ok = ~self.unstable(kind)
        vaf = (np.percentile(mt.vaf[ok], q, axis=0, method="nearest").T.tolist() if ok.any()
               else [[None] * len(q) for _ in range(mt.vaf.shape[1])])
        return {
            "percentiles": list(q),
            "vaf": vaf,
            "vaf_points": int(ok.sum()),
            "unstable_points": int((~ok).sum()),
            "relative_rms_error": np.percentile(mt.relative_rms_error, q, axis=0, method="nearest").T.tolist(),
            "spectral_radius": np.percentile(self.spectral_radius[kind], q, method="nearest").tolist(),
        }

    def as_dict(self) -> dict:
        return {
            "points": len(self.points),
            "labels": {lab: self.labels.count(lab) for lab in sorted(set(self.labels))},
            "steps": self.steps,
            "outputs": list(self.output_names),
            "settings": self.settings.as_dict(),
            "worst": {k: self.worst(k) for k in self.metrics},
            "distribution": {k: self.distribution(k) for k in self.metrics},
        }


def plants_at_points(symbolic_plant, points: Sequence[Mapping[str, float]], *, ts) -> list:
    """The plant sampled (exact ZOH, :func:`studio.discretize.discretize`) at each point."""
    return [discretize(symbolic_plant, pt, ts) for pt in points]


def loops_at_points(symbolic_plant, points: Sequence[Mapping[str, float]], controller, *, ts,
                    with_gamma: bool = False, plants=None) -> LoopStack:
    """Closed loops of one controller at many parameter points, stacked.

    Each point's plant is sampled with :func:`studio.discretize.discretize` (exact ZOH; or taken from
    ``plants``, :func:`plants_at_points`) and closed with :func:`studio.loop.closed_loop`, the one
    interconnection of the package; ``controller=None`` gives the open loop (feed-forward only).
    ``with_gamma`` adds :func:`studio.rig.zoh_gamma` of each point's continuous A (for a nonlinear state
    term).
    """
    plants = plants if plants is not None else plants_at_points(symbolic_plant, points, ts=ts)
    if len(plants) != len(points):
        raise DimensionError(f"{len(plants)} plants given for {len(points)} points; give one per point")
    loops, gammas = [], []
    for pt, d in zip(points, plants):
        loops.append(closed_loop(d.A, d.B, d.C, controller))
        if with_gamma:
            gammas.append(zoh_gamma(symbolic_plant.matrices(pt)[0], ts))
    return stack_loops(loops, params=[dict(p) for p in points], Gamma=gammas if with_gamma else None)


#: which points of the box get the spectral and comfort figures (:func:`verify_over_box` ``spectra``)
SPECTRA_AT = ("shown", "all")


def _shown_points(vaf, rho, system_index) -> list[int]:
    """The points whose figures a page shows one by one for a law: the system point, the point of lowest VAF per
    output (where the law is stable everywhere; :meth:`BoxVerification.worst`) and the point of largest spectral
    radius."""
    rho = np.asarray(rho, dtype=float)
    shown = {int(system_index), int(np.argmax(np.where(np.isnan(rho), np.inf, rho)))}
    if not np.any(is_unstable(rho)):
        shown.update(int(i) for i in np.argmin(vaf, axis=0))
    return sorted(shown)


def _box_metrics(y, r, u, ts, *, band, wk_channels, rho, system_index, spectra="shown") -> TrackingMetrics:
    """:class:`studio.comfort.TrackingMetrics` of a batch: what the tables need at every point (VAF, RMS and peak
    error, drive figures: :func:`studio.kernels.run_statistics`, one pass over the records), the band figures
    (Welch spectra) and the W_k weighting of the response (:func:`studio.comfort.tracking_metrics`) at the points
    shown one by one (:func:`_shown_points`; ``spectra="all"``: at every point), NaN elsewhere. A diverged run
    (non-finite, or beyond 1e100: an unstable loop at that point) gets VAF -inf and error/drive figures +inf, so
    it is the worst case wherever it occurs; no VAF (NaN) where the loop is unstable (``rho``)."""
    if spectra not in SPECTRA_AT:
        raise DimensionError(f"spectra must be one of {SPECTRA_AT}; got {spectra!r}")
    st = run_statistics(y, r, u, ts=ts)
    S, _, p = y.shape
    ok = st.finite & np.all(st.peak_y < 1e100, axis=1)
    rms_r = np.sqrt(np.mean(r**2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(rms_r > 0, st.rms_error / np.where(rms_r > 0, rms_r, 1.0), np.inf)
    fields = {"vaf": vaf_from_variances(st.var_y, st.var_e), "rms_error": st.rms_error,
              "peak_error": st.peak_error, "relative_rms_error": rel, "drive_rms": st.drive_rms,
              "drive_peak": st.drive_peak, "drive_stroke": st.drive_stroke,
              "drive_velocity_rms": st.drive_velocity_rms, "drive_velocity_peak": st.drive_velocity_peak}
    for name, val in fields.items():
        val[~ok] = -np.inf if name == "vaf" else np.inf
    bad = np.asarray(is_unstable(rho), dtype=bool).reshape(-1)
    fields["vaf"][bad] = np.nan  # no VAF where the loop grows, however finite its record stayed
    idx = (np.arange(S) if spectra == "all" else np.array(_shown_points(fields["vaf"], rho, system_index)))
    idx = idx[ok[idx]]
    spectral = ("band_rms_error", "relative_band_error", "psd_error_db", "wk_rms_response")
    for name in spectral:
        fields[name] = np.full((S, p), np.nan)
        fields[name][~ok] = np.inf
    ch = [int(c) for c in wk_channels]
    wk_t = np.full(p, np.nan)
    if idx.size:
        sub = tracking_metrics(y[idx], r, u[idx], ts, band=band, wk_channels=ch)
        for name in spectral:
            fields[name][idx] = getattr(sub, name)
        wk_t = sub.wk_rms_target[0]
        band = sub.band
    else:
        band = default_band(ts) if band is None else tuple(float(b) for b in band)
        if ch:
            wk_t[ch] = wk_rms(r[:, ch], ts)
    return TrackingMetrics(wk_rms_target=np.tile(wk_t, (S, 1)), band=band, **fields)


def verify_over_box(symbolic_plant, controllers: Mapping, u_ff, r, *, ts, box, model_params, system_params,
                    settings: VerifySpec | None = None, rig: Rig | None = None,
                    wk_channels=(), spectra: str = "shown") -> BoxVerification:
    """Simulate every controller (``None`` = feed-forward only) at the model point, the system point
    and the requested points of the box, on the rig, and compute the tracking, comfort and drive metrics
    at every point (:func:`studio.comfort.tracking_metrics`).

    Parameters
    ----------
    symbolic_plant : studio.plant.SymbolicPlant
    controllers : mapping kind -> studio.smc.Controller or None
    u_ff : (N, m) feed-forward drive; r : (N, p) target
    ts : float, sampling time in s
    box : mapping name -> (lo, hi), the problem's parameter box
    model_params, system_params : mappings name -> value
    settings : VerifySpec, optional
        Which points, the band (default :class:`VerifySpec`).
    rig : studio.rig.Rig, optional
        The rig effects; default :func:`studio.rig.rig_from_settings` of ``settings``.
    wk_channels : outputs that get the ISO 2631-1 W_k metrics
    spectra : "shown" (default) or "all"
        Where the Welch band figures and the W_k weighting of the response are computed: at the points a page
        shows one by one (the system point, the worst points of each law: :meth:`BoxVerification.worst`), NaN
        elsewhere; or at every point (``studio sweep``'s table has the band RMS error of every point). VAF, RMS
        and peak error, the drive figures and the spectral radius are computed at every point either way.

    The loops are built by :func:`loops_at_points` (exact ZOH + :func:`studio.loop.closed_loop`).
    """
    settings = settings or VerifySpec()
    rig = rig if rig is not None else rig_from_settings(settings, symbolic_plant)
    points = [dict(model_params), dict(system_params)]
    labels = ["model", "system"]
    for kind in settings.points:
        pts = box_points(box, model_params, kind=kind, n=settings.samples if kind == "random" else settings.grid,
                         seed=settings.seed)
        points += pts
        labels += ["vertex" if kind == "vertices" else kind] * len(pts)
    u_ff = np.asarray(u_ff, dtype=float)
    r = np.asarray(r, dtype=float)
    metrics, rho, limited = {}, {}, {}
    theta = rig.theta(points)
    plants = plants_at_points(symbolic_plant, points, ts=ts)
    for kind, ctrl in controllers.items():
        stack = loops_at_points(symbolic_plant, points, ctrl, ts=ts, with_gamma=rig.nonlinear is not None,
                                plants=plants)
        sim = simulate_loops(stack, u_ff, r, ts=ts, limits=rig.limits, noise=rig.noise, nonlinear=rig.nonlinear,
                             theta=theta)
        y = sim.y_measured if sim.y_measured is not None else sim.y
        rho[kind] = np.array([np.max(np.abs(np.linalg.eigvals(A))) if A.size else 0.0 for A in stack.A])
        metrics[kind] = _box_metrics(y, r, sim.u, ts, band=settings.band, wk_channels=wk_channels, rho=rho[kind],
                                     system_index=1, spectra=spectra)
        limited[kind] = sim.limited
        del sim
    return BoxVerification(points=tuple(points), labels=tuple(labels), metrics=metrics, spectral_radius=rho,
                           limited=limited, output_names=tuple(symbolic_plant.output_names), settings=settings,
                           steps=int(r.shape[0]))


# ------------------------------------------------------------------------------------------ design choice


def worst_case_evaluator(symbolic_plant, u_ff, r, *, ts, box, model_params, system_params,
                         settings: VerifySpec | None = None, rig: Rig | None = None, wk_channels=()):
    """A function ``controllers -> {name: worst case}`` running :func:`verify_over_box` with these settings.

    The worst case of each controller is :meth:`BoxVerification.worst` (per output the lowest VAF over the
    box, the largest spectral radius, the drive). For :func:`pick_design`.
    """
    def evaluate(controllers: Mapping) -> dict:
        ver = verify_over_box(symbolic_plant, controllers, u_ff, r, ts=ts, box=box, model_params=model_params,
                              system_params=system_params, settings=settings, rig=rig, wk_channels=wk_channels)
        return {k: ver.worst(k) for k in controllers}

    return evaluate


@dataclass(frozen=True)
class DesignChoice:
    """Which candidate controller tracks best in the worst case over the box among the certified ones.

    Attributes
    ----------
    name : the chosen candidate's name, None if no candidate qualified
    controller : the chosen Controller or None
    table : tuple of dicts, one per candidate in rank order: ``name``, ``worst_vaf`` (per output),
        ``score`` (lowest of them), ``spectral_radius`` (largest over the box), ``growing`` (a mode
        outside the unit circle somewhere), ``nominal_vaf`` and ``nominal_ok`` (if a nominal check was
        given), ``certified`` (True / False, or None where it was not needed), ``meets_goal``, ``worst``
        (the worst case as ``worst_case`` returned it)
    rule : str, how the choice was made
    """

    name: str | None
    controller: object
    table: tuple
    rule: str


def pick_design(candidates: Mapping, worst_case, *, certified=None, nominal=None, nominal_floor=None,
                goal: float = 99.5, radius_tol: float = 1e-9) -> DesignChoice:
    """Pick the candidate with the best worst-case tracking over the box among the certified ones.

    Parameters
    ----------
    candidates : mapping name -> Controller
    worst_case : callable ``{name: Controller} -> {name: worst case}`` (e.g. :func:`worst_case_evaluator`),
        each worst case a mapping with ``"vaf"`` (per output, percent) and ``"spectral_radius"``
    certified : callable ``(name, Controller) -> bool``, a mapping name -> bool, or None (no certificate
        required). A callable is called lazily, best-ranked first, until one candidate is certified (a
        certificate over the box takes tens of seconds; only the winner and those ranked above it need one).
    nominal : callable ``Controller -> VAF per output`` or mapping name -> VAF (e.g. the ideal-system run),
        with ``nominal_floor`` (per output): candidates below it rank after those above
    goal : VAF (percent) every output should reach in the worst case; reported per candidate
    radius_tol : a spectral radius above ``1 + radius_tol`` at a box point is a growing mode (the z = 1
        mode of the dynamic laws is exact to rounding)

    Ranking: no growing mode anywhere in the box; then those reaching ``goal`` on every output and keeping
    the nominal floor, then those reaching the goal only, then the rest; inside each group the lowest
    worst-case VAF over the outputs, larger first (a law that collapses somewhere in the box never wins by
    its nominal figure). The first certified candidate in this order is chosen.
    """
    candidates = dict(candidates)
    if not candidates:
        raise DimensionError("pick_design needs at least one candidate controller")
    worst = worst_case(candidates)
    rows = []
    for name, K in candidates.items():
        w = worst[name]
        vaf = np.asarray([np.nan if v is None else v for v in w["vaf"]], dtype=float)
        rho = float(w["spectral_radius"])
        score = float(np.min(vaf)) if vaf.size and not np.isnan(vaf).any() else -np.inf  # unstable: no VAF
        row = {"name": name, "worst_vaf": list(w["vaf"]), "score": score,
               "spectral_radius": rho, "growing": bool(not rho <= 1.0 + radius_tol),
               "meets_goal": bool(vaf.size and np.all(vaf >= goal) and rho <= 1.0 + radius_tol),
               "certified": None, "worst": dict(w)}
        if nominal is not None:
            nv = np.asarray(nominal(K) if callable(nominal) else nominal[name], dtype=float)
            row["nominal_vaf"] = nv.tolist()
            row["nominal_ok"] = bool(nominal_floor is None or np.all(nv >= np.asarray(nominal_floor, dtype=float)))
        rows.append(row)
    # tiers: the goal and the nominal floor met, the goal only, neither; inside a tier the best worst case
    rows.sort(key=lambda r: (r["growing"], (not r["meets_goal"], not r.get("nominal_ok", True))
                             if r["meets_goal"] else (True, True), -r["score"]))
    chosen = None
    for row in rows:
        if row["growing"]:
            break
        if certified is None:
            ok = True
        elif callable(certified):
            ok = bool(certified(row["name"], candidates[row["name"]]))
            row["certified"] = ok
        else:
            ok = bool(certified.get(row["name"], False))
            row["certified"] = ok
        if ok:
            chosen = row["name"]
            break
    n_ok = sum(1 for r in rows if r["meets_goal"])
    rule = (f"{len(rows)} candidates ranked by: no growing mode over the box, the goal {goal:g} % "
            + ("with the nominal floor, the goal alone, " if nominal is not None and nominal_floor is not None
               else "")
            + "then the lowest worst-case VAF over the outputs; "
            + ("no certificate required" if certified is None else "the first certified is chosen")
            + f"; {n_ok} reach {goal:g} % on every output")
    if chosen is None:
        rule += "; none qualified"
    return DesignChoice(name=chosen, controller=candidates.get(chosen) if chosen is not None else None,
                        table=tuple(rows), rule=rule)
