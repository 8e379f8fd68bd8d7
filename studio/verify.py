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

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .box import box_points
from .certificate import UNIT_TOL
from .comfort import TrackingMetrics, default_band, tracking_metrics, wk_rms
from .discretize import discretize
from .errors import DimensionError
from .kernels import LoopStack, run_statistics, stack_loops
from .loop import closed_loop, closed_loop_matrix
from .metrics import vaf_from_variances
from .problem import VerifyActuatorSpec, VerifySpec
from .rig import Rig, rig_from_settings, zoh_gamma

if TYPE_CHECKING:
    from .discretize import DiscretePlant
    from .plant import SymbolicPlant
    from .smc import Controller

__all__ = [
    "rig_plant",
    "actuator_margin",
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

def is_unstable(rho: ArrayLike) -> np.ndarray | bool:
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

    def unstable(self, kind: str) -> np.ndarray:
        """(S,) bool: the points where the law's closed loop is unstable (:func:`is_unstable`); their VAF is NaN."""
        return np.asarray(is_unstable(self.spectral_radius[kind]), dtype=bool).reshape(-1)

    def worst(self, kind: str) -> dict:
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

    def distribution(self, kind: str, q: Sequence[float] = (0, 5, 50, 95, 100)) -> dict:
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


def rig_plant(symbolic_plant: SymbolicPlant, settings: VerifySpec | None) -> tuple[SymbolicPlant, dict[str, float]]:
    """``(plant, overrides)``: the plant the verifier's rig simulates and the parameter values it fixes.

    Without ``[verify.actuator]`` the plant itself and no overrides. With it, a servo of the given ``f_act`` and
    ``zeta_act`` in front of every drive: a plant without one gets it (:func:`studio.plant.with_actuator`,
    shared parameters), a plant with one gets its servo parameters (shared or per drive) set to these values
    at every point; the rig's computation delay is ``delay_samples`` of the section. The design model, the
    target and the box stay as they are: the actuator is what the model leaves out (or gets wrong).
    """
    from .plant import with_actuator

    spec = getattr(settings, "actuator", None) if settings is not None else None
    if spec is None:
        return symbolic_plant, {}
    names = [k for k in symbolic_plant.param_names if k.startswith(("f_act", "zeta_act"))]
    plant = symbolic_plant if names else with_actuator(symbolic_plant)
    names = names or ["f_act", "zeta_act"]
    over = {k: float(spec.f_act if k.startswith("f_act") else spec.zeta_act) for k in names}
    return dataclasses.replace(plant, delay_samples=int(spec.delay_samples)), over


def plants_at_points(symbolic_plant: SymbolicPlant, points: Sequence[Mapping[str, float]], *,
                     ts: float) -> list[DiscretePlant]:
    """The plant sampled (exact ZOH, :func:`studio.discretize.discretize`) at each point."""
    return [discretize(symbolic_plant, pt, ts) for pt in points]


def loops_at_points(symbolic_plant: SymbolicPlant, points: Sequence[Mapping[str, float]],
                    controller: Controller | None, *, ts: float, with_gamma: bool = False,
                    plants: Sequence[DiscretePlant] | None = None) -> LoopStack:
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
        if with_gamma:  # the delay's shift states (after the plant's) get no continuous term
            g = zoh_gamma(symbolic_plant.matrices(pt)[0], ts)
            G = np.zeros((d.n, d.n))
            G[: g.shape[0], : g.shape[1]] = g
            gammas.append(G)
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


def verify_over_box(symbolic_plant: SymbolicPlant, controllers: Mapping[str, Controller | None], u_ff: ArrayLike,
                    r: ArrayLike, *, ts: float, box: Mapping[str, tuple[float, float]],
                    model_params: Mapping[str, float], system_params: Mapping[str, float],
                    settings: VerifySpec | None = None, rig: Rig | None = None,
                    wk_channels: Sequence[int] = (), spectra: str = "shown") -> BoxVerification:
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
    symbolic_plant, over = rig_plant(symbolic_plant, settings)
    rig = rig if rig is not None else rig_from_settings(settings, symbolic_plant)
    points = [dict(model_params), dict(system_params)]
    labels = ["model", "system"]
    for kind in settings.points:
        pts = box_points(box, model_params, kind=kind, n=settings.samples if kind == "random" else settings.grid,
                         seed=settings.seed)
        points += pts
        labels += ["vertex" if kind == "vertices" else kind] * len(pts)
    points = [p | over for p in points]
    u_ff = np.asarray(u_ff, dtype=float)
    r = np.asarray(r, dtype=float)
    metrics, rho, limited = {}, {}, {}
    plants = plants_at_points(symbolic_plant, points, ts=ts)
    for kind, ctrl in controllers.items():
        stack = loops_at_points(symbolic_plant, points, ctrl, ts=ts, with_gamma=rig.nonlinear is not None,
                                plants=plants)
        sim = rig.simulate(stack, u_ff, r, ts=ts, points=points)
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


def worst_case_evaluator(symbolic_plant: SymbolicPlant, u_ff: ArrayLike, r: ArrayLike, *, ts: float,
                         box: Mapping[str, tuple[float, float]], model_params: Mapping[str, float],
                         system_params: Mapping[str, float], settings: VerifySpec | None = None,
                         rig: Rig | None = None, wk_channels: Sequence[int] = (),
                         ) -> Callable[[Mapping[str, Controller | None]], dict[str, dict]]:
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


def pick_design(candidates: Mapping[str, Controller],
                worst_case: Callable[[Mapping[str, Controller]], Mapping[str, Mapping]], *,
                certified: Callable[[str, Controller], bool] | Mapping[str, bool] | None = None,
                nominal: Callable[[Controller], ArrayLike] | Mapping[str, ArrayLike] | None = None,
                nominal_floor: ArrayLike | None = None,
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


# ------------------------------------------------------------------------------------------ actuator margin

#: bandwidths (Hz) between which :func:`actuator_margin` searches, and its resolution (relative)
MARGIN_F_RANGE = (1.0, 1000.0)
MARGIN_F_RTOL = 0.01
#: bandwidths of the log grid :func:`actuator_margin` walks down before it bisects
MARGIN_GRID = 13
#: the largest computation delay (samples) :func:`actuator_margin` tries
MARGIN_MAX_DELAY = 10


def _loops_stable(symbolic_plant, points, controller, *, ts, f_act, zetas, delay) -> bool:
    for zeta in zetas:
        spec = VerifySpec(points=(), actuator=VerifyActuatorSpec(f_act=float(f_act), zeta_act=float(zeta),
                                                                 delay_samples=int(delay)))
        plant, over = rig_plant(symbolic_plant, spec)
        for pt in points:
            if not _stable(discretize(plant, dict(pt) | over, ts), controller):
                return False
    return True


def actuator_margin(symbolic_plant: SymbolicPlant, controller: Controller, points: Sequence[Mapping[str, float]], *,
                    ts: float, zetas: Sequence[float] = (0.5, 0.9),
                    delay: int = 0, f_anchor: float | None = None) -> dict:
    """How slow a servo and how long a delay the loop carries, at every point given (the run passes the model,
    the system and the box corners).

    ``f_min``: the lowest servo bandwidth (Hz) down to which the loop stays stable (spectral radius <= 1 + 1e-9,
    the z = 1 modes counted as stable) at every point for each damping ratio of ``zetas``, with ``delay`` samples
    of computation delay, going down from ``f_anchor``: the bandwidth the design is known to carry (a plant
    with a servo: the lowest of its box, or its model value; without one: 1000 Hz, next to ideal). A log grid
    of :data:`MARGIN_GRID` bandwidths from ``f_anchor`` down to 1 Hz finds the first unstable one, then
    bisection on log f between it and the stable one above to :data:`MARGIN_F_RTOL`. None when the loop is
    unstable at ``f_anchor``; 1.0 when it is stable at every grid point. A loop designed for a servo may also
    fail at bandwidths far *above* its own (the servo's outputs change with it): the margin says nothing there.

    ``max_delay``: the largest computation delay (samples, up to :data:`MARGIN_MAX_DELAY`) at which the loop is
    stable at every point with the plant's own actuator (ideal or as modelled). Both are necessary conditions at
    these points, not proofs between them.
    """
    lo = MARGIN_F_RANGE[0]
    f_top = float(MARGIN_F_RANGE[1] if f_anchor is None else f_anchor)
    kw = {"ts": ts, "zetas": tuple(zetas), "delay": delay}
    out: dict = {"zetas": [float(z) for z in zetas], "delay_samples": int(delay), "points": len(points),
                 "f_anchor": f_top}

    def ok(f):
        return _loops_stable(symbolic_plant, points, controller, f_act=float(f), **kw)

    if not ok(f_top):
        out["f_min"] = None
    else:
        out["f_min"] = lo
        grid = np.geomspace(f_top, lo, MARGIN_GRID)
        for above, f in zip(grid[:-1], grid[1:]):
            if not ok(f):
                a, b = np.log(f), np.log(above)  # unstable at a, stable at b
                while b - a > np.log1p(MARGIN_F_RTOL):
                    c = 0.5 * (a + b)
                    a, b = (a, c) if ok(np.exp(c)) else (c, b)
                out["f_min"] = float(np.exp(b))
                break
    k_ok = -1
    for k in range(MARGIN_MAX_DELAY + 1):
        plant = replace(symbolic_plant, delay_samples=k)
        if not all(_stable(discretize(plant, pt, ts), controller) for pt in points):
            break
        k_ok = k
    out["max_delay"] = k_ok if k_ok >= 0 else None
    return out


def _stable(d, controller) -> bool:
    return bool(np.abs(np.linalg.eigvals(closed_loop_matrix(d.A, d.B, d.C, controller))).max() <= 1.0 + 1e-9)
