"""Stage *design*: sliding surface, reaching law and the three output-based sliding-mode controllers.

Every controller of the paper is linear (docs/methods.md §1.3) and is returned as ONE discrete LTI object
:class:`Controller` from ``e_y = y - r`` (p channels) to ``u_fb`` (m channels)::

    xc[k+1] = Ak xc[k] + Bk e_y[k],      u_fb[k] = Ck xc[k] + Dk e_y[k]

- ``"smc"``: direct linear law (19), static (no state);
- ``"smc_de"``: with disturbance estimator (21)-(22), state ``[d[k-1]; σ[k-1]]`` (2m);
- ``"smc_seo"``: with reduced-order state-error observer (23)-(24), state ``w = ξ̂ + Lσ`` (n - p).

All are built from the nominal design model in the M–S coordinates ``z = T_z e_x = [e_x0; e_x1; e_y1; σ]``
(docs/methods.md §1.2), where the input matrix is ``[0; 0; 0; I_m]``.

On a rig whose actuator saturates (stroke, velocity) the dynamic laws can be fed the drive actually
applied (``anti_windup=True``, docs/methods.md §9): the object gains ``Baw`` and
``xc[k+1] = Ak xc + Bk e_y + Baw (u_applied - u_cmd)``; without a deficit it is the paper's law. The
bandwidth of a law against sensor noise (Φ, leak, observer radius) is designed in :mod:`studio.noise`,
which needs the closed loop of :mod:`studio.loop` (a layer above this one).

**The actuator** (``[plant] actuator = "servo"``, :func:`studio.plant.with_actuator`; measured on the quarter
car of ``problems/quarter_car_rig.toml`` at its model values, Ts = 5 ms, ζ = 0.7 unless stated). A servo
``ẍ_a = ω²(u − x_a) − 2ζω ẋ_a`` in front of the drive raises the relative degree of every body output by two
(acceleration 1 -> 3, velocity 2 -> 4). In the sampled plant this shows three ways:

- ``CB`` shrinks by about ``ω² Ts² / 6`` (the first Markov parameter of a relative-degree-ρ output is
  ``≈ C A_c^{ρ-1} B_c Ts^ρ / ρ!``): ``CB = [0.043, 16.6]`` (velocity, acceleration) without the servo,
  ``[0.0025, 1.83]`` at 30 Hz, ``[0.0049, 3.45]`` at 45 Hz, ``[0.0146, 8.99]`` at 100 Hz. rank(CB) stays m = 1,
  so the canonical form exists (the tolerance of :func:`studio.structure.default_tol` is ~1e-7). A computation
  delay (``[plant] delay_samples = k``, :func:`studio.discretize.delayed`) makes ``CB = 0`` exactly for
  k >= 1: the method's condition rank(CB) = m fails and the canonical form refuses the plant.
- The sampling zeros of each single output leave the unit circle: velocity ``{-7.25, -0.74, -0.08}``,
  acceleration ``{-2.52, -0.19}`` at 30 Hz (besides ``exp(-Ts c_c/d_c) = 0.963`` and z = 1); 45 Hz: 6.28 and
  2.09; 60 Hz: 5.44 and 1.71; 100 Hz: 3.79 and 0.96 (inside). Without the servo: velocity −0.94, acceleration
  none.
- The sliding motion of ``σ = S y`` is the zero dynamics of that square-down of the outputs, so with p − m = 1
  the surface can only pick a point on the root locus between the two outputs' zeros. Over all directions
  ``S ∝ [cos t, sin t]`` the smallest largest zero (z = 1 set aside) is 2.06 at 30 Hz (25 Hz / ζ 0.5: 2.28;
  30 Hz / ζ 0.9: 1.96; 45 Hz: 1.77; 60 Hz: 1.52) and 0.963 at 100 Hz: **below about 100 Hz no surface of body
  velocity and acceleration slides stably**, whatever the radius asked, and no Φ helps (the loop of (19) at
  the best M of |M| <= 50, 35 Hz: spectral radius 3.08 at Φ = 0 down to 2.70 at Φ = 0.99; (21)-(22)
  3.45..3.08; (23)-(24) 2.22). :func:`design_surface` then says so with the zeros (``DesignError``, exit 3)
  instead of returning an unstable surface.
- The z = 1 zero: velocity and acceleration do not see a constant offset of the drive, with or without the
  servo (an invariant zero at z = 1, r = 1); the servo's displacement sees it (r = 0).

What works is to measure the servo as well, as every servo-hydraulic actuator does for its own loop (LVDT
displacement and its rate): outputs ``actuator_displacement`` and ``actuator_velocity`` (relative degree 2
and 1). Smallest sliding radius (``radius = "auto"``) at 30 Hz: body outputs + ẋ_a 0.81 (z = 1 kept), + x_a
0.983, + both 0.968. A stable sliding motion is not enough: with ẋ_a alone the loop of (19) at the model
(35 Hz) has spectral radius 2.87 and (23)-(24) grows at the box corners (4.99), because ``Ā41, Ā42`` feed the
unmeasured body and wheel positions back into σ; with both servo outputs (p = 4) every law is stable at the
model, the system and the 32 box corners (m_c 200–300 kg, f_act 25–45 Hz, ζ 0.5–0.9): spectral radius
0.982–0.991 for (19), 0.978–0.987 for (21)-(22) and (23)-(24) at Φ = 0–0.5. That is a slow loop (the sliding
radius 0.97 is a time constant of ~35 samples): the feed-forward, which inverts the servo too, carries the
band, and the estimator law's one-step disturbance estimate does the rest (``problems/quarter_car_servo.toml``).

Measured with ``studio run`` (certified design, 20 s class C road, rig effects of ``quarter_car_rig``: 0.1 %
noise, stroke and velocity limits, cubic spring; ``[verify.actuator]`` puts a servo of ζ = 0.7 into the rig;
VAF % body velocity / acceleration on the system with the rig effects, and the worst over model, system and
box corners):

- ``quarter_car_rig.toml`` (no servo in the model): 100 Hz rig: (19) 99.99 / 99.75, (21)-(22) 99.999 / 99.49
  but unstable at 13 of 84 points (ρ 1.072), (23)-(24) 99.999 / 99.68; 60 Hz: (19) 41 / 1, (21)-(22)
  99.94 / 81.9, (23)-(24) 99.91 / 77.2, all unstable at most points (ρ up to 1.13, 1.27, 1.20); 30 Hz: every
  law unstable at every point (ρ 1.24, 1.36, 1.31). Their actuator margins (:func:`studio.verify.actuator_margin`,
  ζ 0.5–0.9): stable only above 94, 131 and 109 Hz of servo bandwidth, and with no sample of delay.
- ``quarter_car_servo.toml`` (servo 35 Hz / ζ 0.7 in the model, the system's 30 Hz / 0.6, box 25–45 Hz,
  0.5–0.9, four outputs): no law certified (the PDLF LMI with the remainder bound is infeasible at rate 1 on
  the 128-node cover, the loops' radii being 0.986–0.991; fixing ζ does not change that). Feed-forward alone
  76.2 / 70.6 % on a 30 Hz rig (the spread of 200–300 kg and 30–35 Hz); (21)-(22) 99.42 / 98.90 (worst
  95.9 / 93.8); (23)-(24) 98.27 / 97.83 (worst 90.7 / 85.1); (19) is stable (ρ 0.989) but amplifies the model
  error (VAF below zero): none of its candidates does better. 60 Hz rig: (21)-(22) 99.37 / 98.82 (worst
  94.7 / 87.6), (23)-(24) 97.72 / 95.02; 100 Hz rig: (21)-(22) 97.28 / 78.3, (23)-(24) 93.98 / 66.3: a servo
  much *faster* than modelled hurts too (the servo's outputs and the feed-forward are made for 35 Hz). No law
  diverges on these rigs; the margins from the box's 25 Hz down: stable to 1.0, 4.3 and 12.2 Hz, with 0, 0
  and 1 sample of delay. A near-ideal rig (a 1000 Hz servo) is outside what these laws carry: the servo's
  velocity there is a spike per drive step, and (21)-(22), (23)-(24) grow at every point (ρ 1.04, 1.15). A
  law that measures the servo is a law for the servo range of its box.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla
import scipy.optimize as so
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DesignError, DimensionError, ProblemError, StructureError, StudioError, check_shape
from .problem import CONTROLLER_KINDS
from .structure import NEAR_ZERO_RTOL, CanonicalForm, NearZeros, canonical_form, near_zeros

if TYPE_CHECKING:
    import control

    from .discretize import DiscretePlant
    from .problem import ControllerSpec

__all__ = [
    "Surface",
    "Controller",
    "signal_names",
    "sigma_coordinates",
    "surface_from_M",
    "surface_from_S",
    "design_surface",
    "observer_gain",
    "place",
    "controllability_indices",
    "direct_controller",
    "estimator_controller",
    "observer_controller",
    "build_controller",
    "with_anti_windup",
    "check_minimum_phase",
    "CONTROLLER_KINDS",
    "Design",
    "design_laws",
]



@dataclass(frozen=True)
class Surface:
    """Sliding surface ``σ = S e_y`` with ``S C B = I_m`` (paper (6), (12); docs/methods.md §1.2).

    Attributes
    ----------
    S : (m, p) array
    M : (m, p-m) array, ``M = S2⁻¹ S1``
    eigenvalues : complex array
        All sliding eigenvalues: ``λ(A11) ∪ λ(Ã - B̃ M C̃)``.
    fixed : complex array
        ``λ(A11)``: the invariant zeros, which no surface can move.
    near_fixed : complex array
        Eigenvalues of ``Ã - B̃ M C̃`` that M can barely move (they sit on an exact or near zero of the reduced
        triple, e.g. ``exp(-Ts c_c/d_c)`` of the quarter car, ``exp(-Ts c/d)`` of the suspensions of a car).
    movable : complex array
        The remaining sliding eigenvalues, the ones a choice of M places.
    how : str
        ``"disk"`` (designed for a radius), ``"auto"`` (smallest movable radius found by search) or
        ``"given"`` (S from the user, normalised to S C B = I).
    radius : float or None
        Requested radius for ``"disk"``; the radius reached for ``"auto"``.
    limited_by : str
        For ``"auto"``: what bounds the sliding eigenvalues from below (fixed and near-fixed modes, the
        count of movable eigenvalues against the m(p-m) gains, modes of the reduced triple no M moves).
    reduced_zeros : complex array
        Exact and near zeros of the reduced triple ``(Ã, B̃, C̃)`` (:func:`studio.structure.near_zeros`),
        the points the near-fixed eigenvalues sit on.
    """

    S: np.ndarray
    M: np.ndarray
    eigenvalues: np.ndarray
    fixed: np.ndarray
    near_fixed: np.ndarray
    movable: np.ndarray
    how: str
    radius: float | None = None
    limited_by: str = ""
    reduced_zeros: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))

    @property
    def sliding_radius(self) -> float:
        """Largest modulus of all sliding eigenvalues (fixed, near-fixed and movable)."""
        return float(np.max(np.abs(self.eigenvalues))) if np.size(self.eigenvalues) else 0.0


def signal_names(*, output_names: Sequence[str], input_names: Sequence[str],
                 nc: int) -> tuple[list[str], list[str], list[str]]:
    """``(inputs, outputs, states)`` of a controller: ``e_<output>``, ``u_fb_<input>``, ``xc0..``.

    One naming rule for :meth:`Controller.to_control` and the export (:mod:`studio.export`).
    """
    return (tuple(f"e_{o}" for o in output_names), tuple(f"u_fb_{u}" for u in input_names),
            tuple(f"xc{i}" for i in range(nc)))


@dataclass(frozen=True)
class Controller:
    """A discrete LTI controller ``e_y -> u_fb`` and the design data it was made from.

    ``xc[k+1] = Ak xc[k] + Bk e_y[k] + Baw Δ[k]``, ``u_fb[k] = Ck xc[k] + Dk e_y[k]``, where
    ``Δ[k] = u_applied[k] - u_cmd[k]`` is the drive deficit of the actuator (the total drive
    ``u_ff + u_fb``, zero inside the stroke and velocity limits; docs/methods.md §9). ``(Ak, Bk, Ck, Dk)``
    is the loop the certificate is about (Δ = 0); ``Baw`` only keeps the states consistent with the
    drive actually applied when a limit acts (back-calculation / observer-based anti-windup).

    Attributes
    ----------
    kind : {"smc", "smc_de", "smc_seo"}
    Ak (nc, nc), Bk (nc, p), Ck (m, nc), Dk (m, p) : arrays
    Ts : float
    S : (m, p) array, Phi : (m, m) array, L : (n-p, m) array or None
    T_z : (n, n) array
        ``z = T_z e_x`` of the nominal model (M–S coordinates), for the certificate and tests.
    notes : tuple of str
    Baw : (nc, m) array or None
        Anti-windup input of the deficit Δ (drive units); None: the law ignores the limits (the paper's).
        The direct law (19) has no state, so with anti-windup its ``Baw`` is empty (0, m).
    plant_outputs, plant_inputs : tuple of str
        Names of the plant's p outputs and m inputs the law was designed for (set by :func:`design_laws`
        from the model; empty: ``y0, ...`` and ``u0, ...``). They name the signals of :meth:`to_control`
        and take no part in comparisons.
    """

    kind: str
    Ak: np.ndarray
    Bk: np.ndarray
    Ck: np.ndarray
    Dk: np.ndarray
    Ts: float
    S: np.ndarray
    Phi: np.ndarray
    L: np.ndarray | None = None
    T_z: np.ndarray | None = None
    notes: tuple = field(default_factory=tuple)
    Baw: np.ndarray | None = None
    plant_outputs: tuple = field(default=(), compare=False)
    plant_inputs: tuple = field(default=(), compare=False)

    def __post_init__(self):
        Ak, Bk, Ck, Dk = (readonly(getattr(self, k)) for k in ("Ak", "Bk", "Ck", "Dk"))
        m, p = Dk.shape
        nc = Ak.shape[0]
        check_shape("Ak", Ak, (nc, nc))
        check_shape("Bk", Bk, (nc, p))
        check_shape("Ck", Ck, (m, nc))
        for k, v in (("Ak", Ak), ("Bk", Bk), ("Ck", Ck), ("Dk", Dk)):
            object.__setattr__(self, k, v)
        if self.Baw is not None:
            Baw = np.asarray(self.Baw, dtype=float)
            Baw = readonly(np.zeros((0, m)) if nc == 0 and Baw.size == 0 else Baw)
            check_shape("Baw", Baw, (nc, m))
            object.__setattr__(self, "Baw", Baw)

    @property
    def anti_windup(self) -> bool:
        """Whether the law is fed the applied drive (``Baw`` given)."""
        return self.Baw is not None

    @property
    def nc(self) -> int:
        return self.Ak.shape[0]

    def named(self, output_names: Sequence[str], input_names: Sequence[str]) -> Controller:
        """This law with the plant's output (p) and input (m) names, the ones :meth:`to_control` uses."""
        m, p = self.Dk.shape
        outs, ins = tuple(str(o) for o in output_names), tuple(str(u) for u in input_names)
        if len(outs) != p or len(ins) != m:
            raise DimensionError(
                f"{len(outs)} output and {len(ins)} input names given; the controller maps p = {p} errors to "
                f"m = {m} drives"
            )
        return dataclasses.replace(self, plant_outputs=outs, plant_inputs=ins)

    def to_control(self, *, output_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                   anti_windup: bool = False) -> control.StateSpace:
        """This controller as a python-control ``StateSpace`` from ``e_y = y - r`` to ``u_fb``, ``dt = Ts``.

        Inputs are named ``e_<output>``, outputs ``u_fb_<input>`` (:func:`studio.export.signal_names`), states
        ``xc0, xc1, ...``. The names are the plant's (:attr:`plant_outputs`, :attr:`plant_inputs`, set by the
        design; ``output_names`` / ``input_names`` override them; without either ``y0, ...`` / ``u0, ...``), so
        the object plugs into the plant of :meth:`studio.discretize.DiscretePlant.to_control`. The law is
        ``u_fb = K(y - r)``: it already carries the minus sign of the error, so the loop closes with positive
        feedback (python-control's ``feedback`` subtracts by default)::

            G = res.model.to_control()
            K = res.design.controllers["smc_de"].to_control()
            loop = control.feedback(G, K, sign=+1)      # u_ff -> y, the loop of studio.loop.closed_loop

        ``anti_windup=True`` adds the anti-windup inputs ``du_<input>`` (``u_applied - u_cmd``, docs/methods.md §9)
        after the errors: ``B = [Bk Baw]``, ``D = [Dk 0]``; only for a law designed with anti-windup. Without
        a drive deficit they are zero and the loop is the one above. python-control is imported here (about
        a second to import).
        """
        import control

        m, p = self.Dk.shape
        outs = output_names if output_names is not None else (self.plant_outputs or [f"y{i}" for i in range(p)])
        ins = input_names if input_names is not None else (self.plant_inputs or [f"u{i}" for i in range(m)])
        outs, ins = tuple(outs), tuple(ins)
        if len(outs) != p or len(ins) != m:
            raise DimensionError(
                f"{len(outs)} output and {len(ins)} input names given; the controller maps p = {p} errors to "
                f"m = {m} drives"
            )
        inputs, outputs, states = signal_names(output_names=outs, input_names=ins, nc=self.nc)
        B, D = self.Bk, self.Dk
        if anti_windup:
            if self.Baw is None:
                raise DesignError(
                    f"{self.kind}: this law has no anti-windup input (it was designed without anti-windup); call "
                    f"to_control() without anti_windup=True, or design with [controller] anti_windup = true"
                )
            B, D = np.hstack([B, self.Baw]), np.hstack([D, np.zeros((m, m))])
            inputs += tuple(f"du_{u}" for u in ins)
        return control.ss(self.Ak, B, self.Ck, D, self.Ts, inputs=list(inputs), outputs=list(outputs),
                          states=list(states), name=self.kind)

    def as_dict(self) -> dict:
        """``{"A", "B", "C", "D"}`` as nested lists (results.json "lti"), and ``"Baw"`` when given."""
        out = {k: np.asarray(v).tolist() for k, v in zip("ABCD", (self.Ak, self.Bk, self.Ck, self.Dk))}
        if self.Baw is not None:
            out["Baw"] = np.asarray(self.Baw).tolist()
        return out


# ----------------------------------------------------------------------------------------------- surface


def _sliding_parts(cf: CanonicalForm, M):
    At, Bt, Ct = cf.reduced_triple()
    As = At - Bt @ M @ Ct
    return As, At, Bt, Ct


def _reduced_zeros(cf: CanonicalForm) -> NearZeros:
    """Exact and near zeros of the reduced triple ``(Ã, B̃, C̃)`` (:func:`studio.structure.near_zeros`).

    None when ``C̃ = I`` (n1 = 0: the triple is a state-feedback pair, which has no zeros) or p = m (no M).
    """
    r, n1, q, m = cf.sizes
    if n1 == 0 or q == 0:
        e = np.zeros(0)
        return NearZeros(values=readonly(e, complex), distance=readonly(e), level=0.0, exact=readonly(e, bool),
                         rtol=NEAR_ZERO_RTOL)
    return near_zeros(*cf.reduced_triple())


def _classify(cf: CanonicalForm, M, red_zeros):
    """Split λ(Ã - B̃MC̃) into near-fixed (on a reduced-triple zero, insensitive to M) and movable."""
    As, At, Bt, Ct = _sliding_parts(cf, M)
    if As.size == 0:
        return np.zeros(0, complex), np.zeros(0, complex)
    lam, W, V = sla.eig(As, left=True, right=True)
    sens = np.array(
        [
            np.linalg.norm(W[:, i].conj() @ Bt) * np.linalg.norm(Ct @ V[:, i])
            / max(abs(W[:, i].conj() @ V[:, i]), 1e-300)
            for i in range(len(lam))
        ]
    )
    ref = max(float(np.max(sens)), 1e-300)
    near = np.zeros(len(lam), bool)
    for i, l in enumerate(lam):
        close = red_zeros.size and np.min(np.abs(red_zeros - l)) < 1e-3 * max(1.0, abs(l))
        near[i] = bool(close) and sens[i] < 1e-2 * ref
    return lam[near], lam[~near]


def check_minimum_phase(cf: CanonicalForm, *, tol: float = 1e-9) -> None:
    """Raise :class:`StructureError` if an invariant zero lies outside the unit circle.

    The zeros ``λ(A11)`` are fixed eigenvalues of every sliding motion (paper (10)-(11)), so an unstable
    zero makes every surface unstable. Zeros on the unit circle (e.g. z = 1 from velocity/acceleration
    outputs) are allowed: they give a marginal fixed mode, which the results report.
    """
    bad = [z for z in np.asarray(cf.zeros) if abs(z) > 1 + tol]
    if bad:
        zs = ", ".join(f"{complex(z):.4g}" for z in bad)
        raise StructureError(
            f"the plant is non-minimum phase: invariant zero(s) {zs} lie outside the unit circle, and they are "
            f"fixed modes of every sliding surface, so the sliding-mode design would be unstable. Add sensors "
            f"(with p > m the zeros generically disappear), move the sensor to the actuator (collocation), or "
            f"sample more slowly if they are sampling zeros"
        )


def _surface(cf: CanonicalForm, M, red: NearZeros, *, how: str, radius=None, limited_by: str = "") -> Surface:
    """:func:`surface_from_M` with the reduced-triple zeros already computed (the searches call it often)."""
    r, n1, q, m = cf.sizes
    M = np.asarray(M, dtype=float).reshape(m, q)
    S = np.linalg.solve(cf.B2, np.hstack([M, np.eye(m)])) @ cf.T.T
    As = _sliding_parts(cf, M)[0]
    near, movable = _classify(cf, M, red.values)
    sl = np.linalg.eigvals(As) if As.size else np.zeros(0, complex)
    return Surface(
        S=readonly(S),
        M=readonly(M),
        eigenvalues=readonly(np.concatenate([np.asarray(cf.zeros), sl]), complex),
        fixed=readonly(cf.zeros, complex),
        near_fixed=readonly(near, complex),
        movable=readonly(movable, complex),
        how=how,
        radius=radius,
        limited_by=limited_by,
        reduced_zeros=readonly(red.values, complex),
    )


def surface_from_M(cf: CanonicalForm, M: ArrayLike, *, how: str = "given", radius: float | None = None,
                   limited_by: str = "") -> Surface:
    """Surface with ``S = B2⁻¹ [M I] Tᵀ`` (paper (12), docs/methods.md §1.2) and its sliding eigenvalues."""
    check_minimum_phase(cf)
    return _surface(cf, M, _reduced_zeros(cf), how=how, radius=radius, limited_by=limited_by)


def surface_from_S(cf: CanonicalForm, S: ArrayLike, C: ArrayLike, B: ArrayLike) -> Surface:
    """Surface from a user-given S (e.g. the paper's ``[0.123, 0.00058]``), normalised to ``S C B = I``.

    The normalisation ``S ← (S C B)⁻¹ S`` leaves the surface ``σ = 0`` and the sliding dynamics unchanged
    and puts the M–S coordinates in the form where the input matrix is ``I_m`` (docs/paper.md, note on (22)).
    """
    m, p = cf.m, cf.p
    S = np.atleast_2d(np.asarray(S, dtype=float))
    if S.shape != (m, p):
        raise DimensionError(f"controller.S has shape {S.shape}, expected (m, p) = ({m}, {p})")
    SCB = S @ np.asarray(C) @ np.asarray(B)
    if np.linalg.svd(SCB, compute_uv=False)[-1] < 1e-12 * max(1.0, np.linalg.norm(S)):
        raise StructureError(
            "the given S makes S C B singular, so σ does not respond to the drive; choose S with S C B invertible"
        )
    Sn = np.linalg.solve(SCB, S)
    ST = Sn @ cf.T
    q = p - m
    S1, S2 = ST[:, :q], ST[:, q:]
    M = np.linalg.solve(S2, S1)
    surf = surface_from_M(cf, M, how="given")
    return surf


def _decoupled_placement(cf: CanonicalForm, poles, *, iters: int = 50):
    """M placing q sliding eigenvalues exactly at ``poles`` and leaving the n1 modes of the x1 block apart.

    In the reduced triple ``Ã - B̃MC̃ = [[A22, Ā23], [A32, Ā33]]`` (``Ā23 = A23 - A24 M``,
    ``Ā33 = A33 - A34 M``) the x1 block holds the modes that sit near the reduced-triple zeros (the
    suspensions' ``exp(-Ts c/d)``: the y1 outputs barely see them, ``A32`` is small). With ``w = y1 - X x1``
    the matrix becomes block triangular when X solves the Riccati equation
    ``A32 + Ā33 X - X A22 - X Ā23 X = 0``; its eigenvalues are then ``λ(A22 + Ā23 X)`` and
    ``λ(Ā33 - X Ā23) = λ((A33 - X A23) - (A34 - X A24) M)``, the latter placed exactly by :func:`place` on
    the pair ``(A33 - X A23, A34 - X A24)`` (m inputs, dead-beat with the smallest Jordan blocks).
    Iteration: M from the pair at the current X, then X from the Sylvester equation
    ``Ā33 X - X (A22 + Ā23 X_old) = -A32``, from X = 0 (the y1 block as if it were uncoupled); on the
    vehicles it converges in two steps (the Riccati residual falls to 1e-19).

    Returns M, or None if the pair is not controllable, the Sylvester equation is singular or the iteration
    does not converge within ``iters`` steps.
    """
    A22, A23, A24 = cf.block(2, 2), cf.block(2, 3), cf.block(2, 4)
    A32, A33, A34 = cf.block(3, 2), cf.block(3, 3), cf.block(3, 4)
    q, n1 = A33.shape[0], A22.shape[0]
    X = np.zeros((q, n1))
    scale = max(1.0, float(np.linalg.norm(A32)), float(np.linalg.norm(A22)))
    try:
        for _ in range(iters):
            M = place(A33 - X @ A23, A34 - X @ A24, poles)
            if n1 == 0:
                return M
            Ab23, Ab33 = A23 - A24 @ M, A33 - A34 @ M
            Xn = sla.solve_sylvester(Ab33, -(A22 + Ab23 @ X), -A32)
            if not np.all(np.isfinite(Xn)):
                return None
            step, X = float(np.linalg.norm(Xn - X)), Xn
            if step <= 1e-13 * max(1.0, float(np.linalg.norm(X))):
                M = place(A33 - X @ A23, A34 - X @ A24, poles)
                Ab23, Ab33 = A23 - A24 @ M, A33 - A34 @ M
                res = np.linalg.norm(A32 + Ab33 @ X - X @ A22 - X @ Ab23 @ X)
                return M if res <= 1e-10 * scale * max(1.0, float(np.linalg.norm(X))) else None
    except (StudioError, np.linalg.LinAlgError, sla.LinAlgError):
        return None
    return None


def _charpoly_tail(As, nz):
    """``[e_{n-nz+1}, .., e_n]`` of ``det(zI - As) = Σ (-1)^j e_j z^(n-j)``: vanish iff nz eigenvalues are 0.

    ``e_j`` is the sum of the principal minors of order j (determinants by LU, backward stable), so the
    residual of a dead-beat search stays at rounding level; the eigenvalues of a nilpotent block, and a
    polynomial rebuilt from them, are only accurate to ``eps^(1/nz)``. Above order 10 (2^10 minors) the
    coefficients come from the eigenvalues.
    """
    n = As.shape[0]
    if n > 10:
        c = np.real(np.poly(np.linalg.eigvals(As)))
        return c[n - nz + 1:]
    out = []
    for j in range(n - nz + 1, n + 1):
        out.append(sum(np.linalg.det(As[np.ix_(s, s)]) for s in itertools.combinations(range(n), j)))
    return np.array(out)


def _deadbeat_ls(cf, At, Bt, Ct, red, k, starts):
    """Least squares on the characteristic polynomial: ``n1 + q - k`` sliding eigenvalues at 0, the k others
    classified near-fixed. Returns ``(‖M‖, M, Surface)`` of the smallest-norm success over ``starts``, or None."""
    r, n1, q, m = cf.sizes
    nz = n1 + q - k

    def tail(v):
        return _charpoly_tail(At - Bt @ v.reshape(m, q) @ Ct, nz)

    found = None
    for x0 in starts:
        res = so.least_squares(tail, x0, method="trf", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200 * m * q)
        if np.max(np.abs(res.fun)) < 1e-11 * max(1.0, float(np.max(np.abs(tail(np.zeros(m * q)))))):
            surf = _surface(cf, res.x.reshape(m, q), red, how="auto")
            if surf.near_fixed.size >= k and (found is None or np.linalg.norm(res.x) < found[0]):
                found = (float(np.linalg.norm(res.x)), res.x.reshape(m, q), surf)
    return found


def single_output_zeros(cf: CanonicalForm) -> list:
    """Zeros of each single output of the plant: the finite generalised eigenvalues of the Rosenbrock pencil
    of ``(A, B, c_i)`` per row ``c_i`` of ``C`` (in the canonical coordinates, whose rows are the plant's
    outputs in order)."""
    n, m = cf.n, cf.m
    out = []
    for i in range(cf.p):
        c = cf.C[i : i + 1]
        M = np.block([[cf.A, cf.B], [c, np.zeros((1, m))]]) if m == 1 else None
        if M is None:  # one output of several drives: not square, no pencil of its own
            out.append(np.zeros(0, complex))
            continue
        N = np.zeros_like(M)
        N[:n, :n] = np.eye(n)
        with np.errstate(all="ignore"):
            z = sla.eigvals(M, N)
        out.append(z[np.isfinite(z) & (np.abs(z) < 1e8)])
    return out


def _unstable_sliding_reason(cf: CanonicalForm, reached: float) -> str:
    """Why no surface slides stably (best movable radius ``reached`` >= 1): the sampling zeros of the outputs."""
    if reached < 1.0:
        return ""
    zs = single_output_zeros(cf)
    outside = [(i, float(np.abs(z).max())) for i, z in enumerate(zs) if z.size and np.abs(z).max() > 1.0]
    if not outside:
        return ""
    each = ", ".join(f"output {i}: |z| up to {v:.3g}" for i, v in outside)
    every = "each" if len(outside) == cf.p else "some"
    return (f". The sliding motion of sigma = S y is the zero dynamics of that square-down of the outputs, and "
            f"{every} single output has a zero outside the unit circle ({each}): sampling zeros of a relative "
            f"degree above one, as an actuator in front of the drive gives (a second-order servo raises it by two, "
            f"methods.md section 10). No surface of these outputs slides stably: measure the actuator as well "
            f"(outputs actuator_velocity or actuator_displacement of a servo plant), whose relative degree is low")


def design_surface(cf: CanonicalForm, *, radius: float | str, seed: int = 0) -> Surface:
    """Choose M so that the sliding eigenvalues M can move lie in the disk ``|z| <= radius``.

    ``radius="auto"``: the smallest radius the search attains, see :func:`_design_surface_auto`; the
    result has ``how="auto"``, the radius reached and :attr:`Surface.limited_by`.

    The fixed sliding eigenvalues (invariant zeros, ``λ(A11)``) and the near-fixed ones (on an exact or near
    zero of the reduced triple, :func:`studio.structure.near_zeros`, with an eigenvalue sensitivity
    ``‖wᴴB̃‖‖C̃v‖/|wᴴv|`` below 1 % of the largest) are reported separately and excluded. Choosing M is a
    static-output-feedback problem (docs/methods.md §1.2): the largest movable modulus is decreased by
    Nelder–Mead (non-smooth spectral radius search, docs/methods.md §2.6) from the decoupled placement of
    :func:`_decoupled_placement` (poles spread over ``[0.4 r, 0.8 r]``; usually already inside, so no
    search runs), ``M = 0`` and seeded random starts, until it is inside the disk; then M is scaled back
    along the ray from 0 to the smallest gain that still meets the radius (least feedback on the surface).

    Raises
    ------
    DesignError
        If no M found puts the movable eigenvalues inside the disk (states the best radius reached).
    """
    if isinstance(radius, str):
        if radius != "auto":
            raise DesignError(f"controller.surface.radius must be a number in [0, 1) or \"auto\", got {radius!r}")
        return _design_surface_auto(cf, seed=seed)
    r, n1, q, m = cf.sizes
    check_minimum_phase(cf)
    if not (0.0 <= radius < 1.0):
        raise DesignError(f"controller.surface.radius must lie in [0, 1), got {radius}")
    red = _reduced_zeros(cf)
    if n1 + q == 0:
        return _surface(cf, np.zeros((m, 0)), red, how="disk", radius=radius)
    if q == 0:
        surf = _surface(cf, np.zeros((m, 0)), red, how="disk", radius=radius)
        if surf.movable.size and np.max(np.abs(surf.movable)) > radius:
            raise DesignError("p = m: the surface has no freedom and its eigenvalues are outside the disk")
        return surf
    At, Bt, Ct = cf.reduced_triple()
    red_zeros = red.values
    M0 = _decoupled_placement(cf, np.linspace(0.4 * radius, 0.8 * radius, q))
    # the modes set aside: those near-fixed at M = 0 or, if more, at the decoupled placement
    near0, _ = _classify(cf, np.zeros((m, q)), red_zeros)
    if M0 is not None:
        near_dec, _ = _classify(cf, M0, red_zeros)
        near0 = near_dec if near_dec.size > near0.size else near0
    k_near = len(near0)

    def movable_radius(vecM):
        As = At - Bt @ vecM.reshape(m, q) @ Ct
        lam = np.linalg.eigvals(As)
        if k_near:
            # exclude the k eigenvalues closest to the near-fixed locations
            d = np.min(np.abs(lam[:, None] - near0[None, :]), axis=1)
            lam = lam[np.argsort(d)[k_near:]]
        return float(np.max(np.abs(lam))) if lam.size else 0.0

    # scale of M: gains that move eigenvalues by O(1) in one step
    scale = 1.0 / max(np.linalg.norm(Bt, 2) * np.linalg.norm(Ct, 2), 1e-12)
    rng = np.random.default_rng(seed)
    starts = ([] if M0 is None else [M0.ravel()]) + [np.zeros(m * q)] + [
        rng.standard_normal(m * q) * scale * s for s in (0.1, 1.0, 1.0, 10.0)]
    best = None
    goal = radius * (1.0 - 1e-3)

    def stop_when_inside(intermediate_result):
        if intermediate_result.fun <= goal:
            raise StopIteration

    for x0 in starts:
        if movable_radius(x0) <= goal:
            best = so.OptimizeResult(x=x0, fun=movable_radius(x0))
            break
        res = so.minimize(movable_radius, x0, method="Nelder-Mead", callback=stop_when_inside,
                          options={"xatol": 1e-10 * scale, "fatol": 1e-12, "maxiter": 2000 * m * q})
        if best is None or res.fun < best.fun:
            best = res
        if best.fun <= goal:
            break
    if best.fun > radius and m > 1 and red_zeros.size > k_near:
        # m > 1: modes that settle on zeros of the reduced triple only at the optimum (not at M = 0), as the
        # axles' exp(-Ts c/d) of a half car, are set aside as well and the search repeated
        found = _disk_with_near_fixed(cf, At, Bt, Ct, red, k_near, radius, starts, goal, scale)
        if found is not None:
            return found
    if best.fun > radius:
        why = _unstable_sliding_reason(cf, best.fun)
        if why:
            raise DesignError(f"no sliding surface found with the movable sliding eigenvalues inside |z| <= "
                              f"{radius}: the best found reaches {best.fun:.4f}, outside the unit circle{why}")
        raise DesignError(
            f"no sliding surface found with the movable sliding eigenvalues inside |z| <= {radius}: the best "
            f"found reaches {best.fun:.4f}. Increase controller.surface.radius to at least {best.fun:.3f}, "
            f"use radius = \"auto\" (smallest radius found, with what limits it), or give S directly"
        )
    # least gain along the ray t * M_best that meets the radius (f(0) may exceed it)
    Mb = best.x
    if movable_radius(0 * Mb) <= radius:
        t = 0.0
    else:
        lo, hi = 0.0, 1.0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if movable_radius(mid * Mb) <= radius:
                hi = mid
            else:
                lo = mid
        t = hi
    return _surface(cf, (t * Mb).reshape(m, q), red, how="disk", radius=radius)


def _disk_with_near_fixed(cf, At, Bt, Ct, red, k_near, radius, starts, goal, scale):
    """Disk design (m > 1) setting aside k > k_near eigenvalues closest to the reduced-triple zeros.

    A result counts only if :func:`_classify` finds at least k sliding eigenvalues near-fixed and the others
    lie in the disk; M is then scaled back along its ray to the least gain that keeps both.
    Returns the :class:`Surface` or None.
    """
    r, n1, q, m = cf.sizes
    red_zeros = red.values

    def rad(vecM, k):
        lam = np.linalg.eigvals(At - Bt @ vecM.reshape(m, q) @ Ct)
        d = np.min(np.abs(lam[:, None] - red_zeros[None, :]), axis=1)
        lam = lam[np.argsort(d, kind="stable")[k:]]
        return float(np.max(np.abs(lam))) if lam.size else 0.0

    def ok(vecM, k):
        if rad(vecM, k) > radius:
            return False
        return _classify(cf, vecM.reshape(m, q), red_zeros)[0].size >= k

    opts = {"xatol": 1e-10 * scale, "fatol": 1e-12, "maxiter": 2000 * m * q}
    for k in range(k_near + 1, red_zeros.size + 1):
        for x0 in starts:
            res = so.minimize(rad, x0, args=(k,), method="Nelder-Mead", options=opts)
            if res.fun <= goal and ok(res.x, k):
                lo, hi = 0.0, 1.0
                for _ in range(80):
                    mid = 0.5 * (lo + hi)
                    if ok(mid * res.x, k):
                        hi = mid
                    else:
                        lo = mid
                return _surface(cf, (hi * res.x).reshape(m, q), red, how="disk", radius=radius)
    return None


def _fmt(z) -> str:
    z = np.asarray(z, dtype=complex)
    return "{" + ", ".join(f"{complex(v).real:.4g}" + (f"{complex(v).imag:+.3g}j" if abs(v.imag) > 1e-9 else "")
                           for v in z) + "}"


def _sof_fixed_modes(At, Bt, Ct, tol):
    """Eigenvalues of Ã that no M moves: uncontrollable from B̃ or unobservable from C̃ (PBH tests)."""
    lam = np.linalg.eigvals(At) if At.size else np.zeros(0, complex)
    n = At.shape[0]
    out = []
    for l in lam:
        Pc = np.hstack([At - l * np.eye(n), Bt])
        Po = np.vstack([At - l * np.eye(n), Ct])
        if np.linalg.svd(Pc, compute_uv=False)[-1] < tol or np.linalg.svd(Po, compute_uv=False)[-1] < tol:
            out.append(l)
    return np.array(out, dtype=complex)


def _design_surface_auto(cf: CanonicalForm, *, seed: int = 0) -> Surface:
    """Smallest attainable radius of the movable sliding eigenvalues, by search, and what limits it.

    The sliding eigenvalues are ``λ(A11) ∪ λ(Ã - B̃MC̃)`` (docs/methods.md §1.2). Eigenvalues of the second set
    that settle on an exact or near zero of the reduced triple ``(Ã, B̃, C̃)``
    (:func:`studio.structure.near_zeros`) with a sensitivity to M below 1 % of the largest are near-fixed
    (see :func:`design_surface`): on the half and full car the zeros ``exp(-Ts c/d)`` of the suspensions,
    images of the continuous zeros ``s = -c/d`` that the sampled plant keeps only approximately. They are
    set aside; the others are placed.

    1. ``n1 = 0`` (``C̃ = I``): choosing M is state feedback; :func:`place` puts every eigenvalue at 0 with
       the smallest Jordan blocks the controllability indices of ``(Ã, B̃)`` allow.
    2. Otherwise, the decoupled placement of :func:`_decoupled_placement`: the q eigenvalues of the y1
       block exactly at 0, the n1 of the x1 block left where the zeros hold them; accepted if all n1 are
       classified near-fixed. Milliseconds on the full car (12 gains), where the searches of steps 3-4 take
       tens of seconds; it also sets aside a near (not exact) zero that a search could move with a gain
       an order of magnitude larger (on the full car: 4 at 0 instead of 3 with ‖M‖ 4900 instead of 390).
    3. Failing that, for ``k = 0, 1, ..`` up to the number of reduced zeros: least squares (scipy ``trf``)
       from several seeded starts drives the ``n1 + q - k`` lowest coefficients of the characteristic
       polynomial of ``Ã - B̃MC̃`` to zero (:func:`_charpoly_tail`; that many eigenvalues at 0, a smooth
       problem, unlike the spectral radius); accepted if they vanish and k others are near-fixed.
    4. If no k gives dead-beat: the largest modulus of the eigenvalues left after setting aside the k
       closest to the reduced zeros is minimised by Nelder–Mead from several starts (non-smooth search,
       docs/methods.md §2.6), a candidate counting only if the k set aside are classified near-fixed; the
       smallest movable radius wins (ties: fewer set aside, smaller ‖M‖).

    Deterministic for a given ``seed``.
    """
    r, n1, q, m = cf.sizes
    check_minimum_phase(cf)
    pre = []
    if cf.zeros.size:
        pre.append(f"{cf.zeros.size} invariant zero(s) {_fmt(cf.zeros)} are fixed sliding modes (no surface moves "
                   f"them)")
    red = _reduced_zeros(cf)
    if n1 + q == 0 or q == 0:
        surf = _surface(cf, np.zeros((m, q)), red, how="auto")
        rho = float(np.max(np.abs(surf.movable))) if surf.movable.size else 0.0
        why = "p = m: the surface has no freedom (M is empty)" if q == 0 else "no sliding eigenvalue besides the zeros"
        return _surface(cf, np.zeros((m, q)), red, how="auto", radius=rho, limited_by="; ".join(pre + [why]))
    At, Bt, Ct = cf.reduced_triple()
    red_zeros = red.values
    n_red = n1 + q
    scale = 1.0 / max(np.linalg.norm(Bt, 2) * np.linalg.norm(Ct, 2), 1e-12)
    rng = np.random.default_rng(seed)
    how_found = ""
    chosen = None
    if n1 == 0:
        try:
            M = place(At, Bt, np.zeros(n_red), seed=seed)
            chosen = (M, _surface(cf, M, red, how="auto"))
            how_found = "state feedback (C̃ = I): exact placement at 0"
        except StudioError:
            chosen = None
    M0 = _decoupled_placement(cf, np.zeros(q)) if n1 and chosen is None else None
    if M0 is not None:
        surf0 = _surface(cf, M0, red, how="auto")
        if surf0.near_fixed.size == n1:
            chosen = (M0, surf0)
            how_found = (f"the y1 block decoupled from the x1 block (Riccati iteration) and its {q} eigenvalue(s) "
                         f"placed at 0 exactly")
    if chosen is None and n1:
        for k in range(red_zeros.size + 1):
            starts = [rng.standard_normal(m * q) * scale * s for s in (0.0, 1.0, 1.0, 10.0, 10.0, 100.0)]
            found = _deadbeat_ls(cf, At, Bt, Ct, red, k, starts)
            if found is not None:
                chosen = found[1:]
                how_found = f"least squares on the characteristic polynomial: {n_red - k} eigenvalue(s) at 0"
                break
    n_starts = 0
    if chosen is None:
        def objective(vecM, k):
            lam = np.linalg.eigvals(At - Bt @ vecM.reshape(m, q) @ Ct)
            if k:
                d = np.min(np.abs(lam[:, None] - red_zeros[None, :]), axis=1)
                lam = lam[np.argsort(d, kind="stable")[k:]]
            return float(np.max(np.abs(lam))) if lam.size else 0.0

        starts = ([] if M0 is None else [M0.ravel()]) + [np.zeros(m * q)] + [
            rng.standard_normal(m * q) * scale * s for s in (1.0, 10.0, 100.0)]
        n_starts = len(starts)
        opts = {"xatol": 1e-12 * scale, "fatol": 1e-14, "maxiter": 2000 * m * q, "maxfev": 4000 * m * q}
        candidates = []
        for k in range(red_zeros.size + 1):
            best = None
            for x0 in starts:
                res = so.minimize(objective, x0, args=(k,), method="Nelder-Mead", options=opts)
                # one restart from the end point: Nelder–Mead stalls on a collapsed simplex at a kink
                res2 = so.minimize(objective, res.x, args=(k,), method="Nelder-Mead", options=opts)
                res = res2 if res2.fun <= res.fun else res
                if best is None or res.fun < best.fun:
                    best = res
            M = best.x.reshape(m, q)
            surf = _surface(cf, M, red, how="auto")
            if surf.near_fixed.size < k:
                continue  # the modes set aside did not settle on the zeros
            rho = float(np.max(np.abs(surf.movable))) if surf.movable.size else 0.0
            candidates.append((rho, k, float(np.linalg.norm(M)), M, surf))
        # k = 0 sets nothing aside and is always valid, so candidates is never empty
        _, _, _, M, surf = min(candidates, key=lambda c: (round(c[0], 9), c[1], c[2]))
        chosen = (M, surf)
        how_found = f"Nelder–Mead on the largest movable modulus from {n_starts} starts"
    M, surf = chosen
    rho = float(np.max(np.abs(surf.movable))) if surf.movable.size else 0.0
    if rho >= 1.0:
        raise DesignError(f"no sliding surface has its movable sliding eigenvalues inside the unit circle: the "
                          f"smallest radius found (radius = \"auto\") is {rho:.4f}"
                          f"{_unstable_sliding_reason(cf, rho) or ''}")
    sof_fixed = _sof_fixed_modes(At, Bt, Ct, cf.tol)
    parts = list(pre)
    if surf.near_fixed.size:
        n_exact = int(np.sum(red.exact))
        kinds = []
        if n_exact:
            kinds.append(f"{n_exact} exact")
        if red.size - n_exact:
            near_d = np.asarray(red.distance)[~np.asarray(red.exact)]
            kinds.append(f"{red.size - n_exact} near: the balanced Rosenbrock matrix dips to "
                         f"{np.min(near_d) / red.level:.1e}..{np.max(near_d) / red.level:.1e} of its level on the "
                         f"unit circle")
        parts.append(
            f"{surf.near_fixed.size} near-fixed mode(s) {_fmt(surf.near_fixed)} sit on zeros of the reduced triple "
            f"(Ã, B̃, C̃) {_fmt(red_zeros)} ({', '.join(kinds)}), sampled images of continuous-time plant zeros "
            f"(e.g. s = -c/d of a suspension, at exp(-Ts c/d)) that the sampled plant keeps only approximately; "
            f"M moves them only with large gains (without bound at an exact zero)"
        )
    if sof_fixed.size:
        parts.append(f"{sof_fixed.size} mode(s) {_fmt(sof_fixed)} of Ã are uncontrollable from B̃ or unobservable "
                     f"from C̃: no M moves them")
    n_mov = surf.movable.size
    if n_starts == 0:
        parts.append(f"the {n_mov} movable eigenvalue(s) are placed at 0 (dead-beat sliding; {how_found}); computed "
                     f"moduli up to {rho:.2g} (a nilpotent matrix's eigenvalues are sensitive); the sliding radius "
                     f"{surf.sliding_radius:.4g} is set by the fixed and near-fixed modes")
    else:
        kimura = "meets" if m + q > n_mov else "fails"
        parts.append(
            f"the {n_mov} movable eigenvalue(s) reach {rho:.4g} at best with m(p-m) = {m * q} gains ({kimura} "
            f"Kimura's count m + (p-m) > {n_mov} for generic arbitrary placement; {how_found})"
        )
    return _surface(cf, M, red, how="auto", radius=rho, limited_by="; ".join(parts))


# ------------------------------------------------------------------------------------------ coordinates


@dataclass(frozen=True)
class SigmaCoordinates:
    """Nominal model in M–S coordinates ``z = T_z x = [x0; x1; y1; σ]`` (docs/methods.md §1.2)."""

    T_z: np.ndarray
    Abar: np.ndarray
    Bbar: np.ndarray
    sizes: tuple

    def block(self, i: int, j: int) -> np.ndarray:
        r, n1, q, m = self.sizes
        c = np.cumsum([0, r, n1, q, m])
        return self.Abar[c[i - 1] : c[i], c[j - 1] : c[j]]


def sigma_coordinates(cf: CanonicalForm, S: ArrayLike) -> SigmaCoordinates:
    """``T_z = T_σ T_can`` with ``T_σ = [[I, 0, 0], [0, I, 0], [0, S1, S2]]``, ``[S1 S2] = S T``.

    With ``S C B = I`` the input matrix becomes ``[0; 0; 0; I_m]`` (docs/methods.md §1.2).
    """
    n, m, p = cf.n, cf.m, cf.p
    ST = np.asarray(S) @ cf.T
    Tsig = np.eye(n)
    Tsig[n - m :, n - p :] = ST
    T_z = Tsig @ cf.T_can
    Tzi = np.linalg.inv(T_z)
    A = cf.T_can_inv @ cf.A @ cf.T_can  # back to the original coordinates
    B = cf.T_can_inv @ cf.B
    return SigmaCoordinates(T_z=readonly(T_z), Abar=readonly(T_z @ A @ Tzi), Bbar=readonly(T_z @ B), sizes=cf.sizes)


# ------------------------------------------------------------------------------------------ controllers


def _phi(Phi, m):
    Phi = np.atleast_2d(np.asarray(Phi, dtype=float))
    if Phi.shape == (1, m) and m > 1:
        Phi = np.diag(Phi.ravel())
    if Phi.shape == (1, 1) and m > 1:
        Phi = Phi[0, 0] * np.eye(m)
    if Phi.shape != (m, m):
        raise DimensionError(f"controller.Phi has shape {Phi.shape}, expected ({m}, {m}) or {m} diagonal entries")
    rho = max(abs(np.linalg.eigvals(Phi)))
    if rho >= 1:
        raise DesignError(f"controller.Phi must be Schur (reaching law (17)); its spectral radius is {rho:.3f}")
    return Phi


def _direct_gain(sc: SigmaCoordinates, S, Phi, T):
    """``F = (Φ - Ā44) S - Ā43 E1 Tᵀ`` of law (19) (docs/methods.md §1.3)."""
    r, n1, q, m = sc.sizes
    E1T = T.T[:q, :]
    return (Phi - sc.block(4, 4)) @ S - sc.block(4, 3) @ E1T


def direct_controller(cf: CanonicalForm, surface: Surface, Phi: ArrayLike, *, Ts: float,
                      anti_windup: bool = False) -> Controller:
    """Law (19): ``u_fb = (Φ - Ā44) σ - Ā43 e_y1`` as a static LTI controller ``u_fb = F e_y``.

    The law has no state, so a saturated drive leaves nothing inconsistent: with ``anti_windup`` its
    ``Baw`` is empty (0, m), otherwise None (see :func:`with_anti_windup`).
    """
    Phi = _phi(Phi, cf.m)
    sc = sigma_coordinates(cf, surface.S)
    F = _direct_gain(sc, surface.S, Phi, cf.T)
    p, m = cf.p, cf.m
    return Controller(kind="smc", Ak=np.zeros((0, 0)), Bk=np.zeros((0, p)), Ck=np.zeros((m, 0)), Dk=F, Ts=Ts,
                      S=surface.S, Phi=readonly(Phi), L=None, T_z=sc.T_z,
                      Baw=np.zeros((0, m)) if anti_windup else None)


def estimator_controller(cf: CanonicalForm, surface: Surface, Phi: ArrayLike, *, Ts: float, leak: float = 1.0,
                         anti_windup: bool = False) -> Controller:
    """Laws (21)-(22): ``d[k] = d[k-1] + σ[k] - Φσ[k-1]``, ``u_fb = (Φ - Ā44)σ - Ā43 e_y1 - d[k]``.

    Controller state ``[d[k-1]; σ[k-1]]``: ``Ak = [[λI, -Φ], [0, 0]]``, ``Bk = [S; S]``, ``Ck = [-λI, Φ]``,
    ``Dk = F - S`` with F of law (19) and ``λ = leak``.

    ``leak = 1`` (default) is the paper's estimator. ``0 < leak < 1`` makes it forget,
    ``d[k] = λ d[k-1] + σ[k] - Φσ[k-1]``: where an invariant zero at z = 1 meets the estimator's integrator
    (velocity/acceleration outputs cannot see a constant drive offset), the closed loop has an eigenvalue
    exactly at 1 and sensor noise makes the drive wander along that unseen direction; a leak moves that mode
    to λ, at the price of a small steady error under constant disturbances (:func:`design_estimator_leak`
    chooses λ from the noise and the band).

    Anti-windup (docs/methods.md §9, back-calculation): in σ coordinates the input matrix is ``I_m`` (S C B = I),
    so a drive deficit ``Δ[k-1] = u_applied[k-1] - u_cmd[k-1]`` appears in ``σ[k] - Φσ[k-1]`` beside the
    disturbance, and the paper's ``d`` would integrate it. With ``anti_windup`` the estimator is fed the
    drive applied, ``d[k] = λ d[k-1] + σ[k] - Φσ[k-1] - Δ[k-1]``; the first state stores the corrected
    value ``d[k-1] - Δ[k-1]/λ``, so the output needs no algebraic loop and ``Baw = [-I/λ; 0]``. Without a
    deficit (Δ = 0) the law is the paper's exactly.
    """
    if not (0.0 < float(leak) <= 1.0):
        raise DesignError(f"estimator leak must lie in (0, 1], got {leak}")
    Phi = _phi(Phi, cf.m)
    sc = sigma_coordinates(cf, surface.S)
    F = _direct_gain(sc, surface.S, Phi, cf.T)
    m = cf.m
    I, Z = np.eye(m), np.zeros((m, m))
    lam = float(leak)
    S = np.asarray(surface.S)
    notes = () if lam == 1.0 else (f"leaky disturbance estimator, leak = {lam}",)
    Baw = np.vstack([-I / lam, Z]) if anti_windup else None
    return Controller(kind="smc_de", Ak=np.block([[lam * I, -Phi], [Z, Z]]), Bk=np.vstack([S, S]),
                      Ck=np.hstack([-lam * I, Phi]), Dk=F - S, Ts=Ts, S=surface.S, Phi=readonly(Phi), L=None,
                      T_z=sc.T_z, notes=notes, Baw=Baw)


def observer_blocks(cf: CanonicalForm, S: ArrayLike,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, SigmaCoordinates]:
    """``(A_ξξ, A_ξm, A_σξ, C_m)`` of the reduced-order observer (docs/methods.md §3.1; paper (23)-(24)).

    ``ξ = [e_x0; e_x1]`` (n-p), measured ``y_m = [e_y1; σ] = C_m e_y``; ``A_ξξ = [[Ā11, Ā12], [0, Ā22]]``,
    ``A_ξm = [[Ā13, Ā14], [Ā23, Ā24]]``, ``A_σξ = [Ā41 Ā42]``.
    """
    sc = sigma_coordinates(cf, S)
    n, p, m = cf.n, cf.p, cf.m
    q = p - m
    A = sc.Abar
    Axx = A[: n - p, : n - p]
    Axm = A[: n - p, n - p :]
    Asx = A[n - m :, : n - p]
    Cm = np.vstack([cf.T.T[:q, :], np.asarray(S)])
    return Axx, Axm, Asx, Cm, sc


def controllability_indices(A: ArrayLike, B: ArrayLike, *, tol: float | None = None) -> tuple:
    """Controllability (Kronecker) indices of ``(A, B)``, largest first, from the ranks of the Krylov blocks.

    ``κ_i = #{j : rank[B, AB, .., A^j B] - rank[B, .., A^(j-1) B] >= i}``; their sum is the dimension of the
    controllable subspace (rank decisions with ``tol``, default ``1e-10 max(1, ‖A‖, ‖B‖)``).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    tol = 1e-10 * max(1.0, np.linalg.norm(A, 2), np.linalg.norm(B, 2)) if tol is None else tol
    ranks = [0]
    blk = B.copy()
    K = np.zeros((n, 0))
    for _ in range(n):
        K = np.hstack([K, blk])
        s = np.linalg.svd(K, compute_uv=False)
        ranks.append(int(np.sum(s > tol * max(1.0, s[0]))))
        if ranks[-1] == ranks[-2] or ranks[-1] == n:
            break
        blk = A @ blk
    inc = np.diff(ranks)
    return tuple(int(np.sum(inc >= i)) for i in range(1, m + 1))


def _real_jordan(value: complex, size: int) -> np.ndarray:
    """Real Jordan block: ``λ I + N`` (real λ, size b) or 2x2 rotation blocks coupled by I (pair, size 2b)."""
    if abs(value.imag) == 0.0:
        return value.real * np.eye(size) + np.eye(size, k=1)
    a, b = value.real, abs(value.imag)
    R = np.array([[a, b], [-b, a]])
    J = np.kron(np.eye(size), R) + np.kron(np.eye(size, k=1), np.eye(2))
    return J


def _rosenbrock_ok(groups, kappa) -> bool:
    """Rosenbrock's condition: invariant-factor degrees of the target majorise the controllability indices."""
    m = len(kappa)
    if any(len(sizes) > m for _, sizes in groups):
        return False
    d = np.zeros(m)
    for value, sizes in groups:
        w = 2 if value.imag != 0 else 1
        for i, b in enumerate(sorted(sizes, reverse=True)):
            d[i] += w * b
    return bool(np.all(np.cumsum(d) >= np.cumsum(kappa) - 1e-9) and abs(d.sum() - sum(kappa)) < 1e-9)


def _jordan_groups(target, m, kappa):
    """Group equal poles and split each group into at most m Jordan blocks, as evenly as Rosenbrock allows."""
    target = np.asarray(target, dtype=complex)
    real = np.sort(target[np.abs(target.imag) <= 1e-12 * np.maximum(1.0, np.abs(target))].real)
    cplx = target[np.abs(target.imag) > 1e-12 * np.maximum(1.0, np.abs(target))]
    up = np.sort_complex(cplx[cplx.imag > 0])
    down = np.sort_complex(np.conj(cplx[cplx.imag < 0]))
    if up.size != down.size or not np.allclose(up, down, atol=1e-9 * max(1.0, float(np.max(np.abs(cplx), initial=0)))):
        raise DimensionError(
            f"the requested poles {np.array2string(target, precision=4)} are not closed under conjugation; give "
            f"complex poles in conjugate pairs (the gain is real)"
        )
    groups = []
    for vals, is_c in ((real, False), (up, True)):
        i = 0
        while i < vals.size:
            j = i
            while j + 1 < vals.size and abs(vals[j + 1] - vals[i]) <= 1e-12 * max(1.0, abs(vals[i])):
                j += 1
            mu = j - i + 1
            v = complex(vals[i]) if is_c else complex(float(vals[i].real), 0.0)
            nb = min(m, mu)
            sizes = [mu // nb + (1 if t < mu % nb else 0) for t in range(nb)]
            groups.append([v, sizes])
            i = j + 1
    # merge the two smallest blocks of the most split group until the structure is attainable
    while not _rosenbrock_ok(groups, kappa):
        g = max(groups, key=lambda gr: len(gr[1]))
        if len(g[1]) == 1:
            break
        s = sorted(g[1])
        g[1] = sorted([s[0] + s[1]] + s[2:], reverse=True)
    return groups


def place(A: ArrayLike, B: ArrayLike, poles: Sequence[complex], *, seed: int = 0, tries: int = 40) -> np.ndarray:
    """State-feedback gain K with ``λ(A - B K)`` = ``poles`` (exact, repeated poles allowed), m >= 1.

    Parametric eigenstructure assignment: with a real target matrix Λ (block diagonal, one real Jordan block
    per group of equal poles, each group split into at most m blocks as evenly as Rosenbrock's theorem on
    the controllability indices allows) and a parameter ``G`` (m x n), the Sylvester equation
    ``A X - X Λ = B G`` gives ``(A - B G X⁻¹) X = X Λ``, so ``K = G X⁻¹`` places exactly λ(Λ) with the chosen
    Jordan structure (dead-beat with m inputs: nilpotent of the largest controllability index). ``G`` is
    the best conditioned ``X`` among ``tries`` draws of a generator seeded with ``seed`` (deterministic);
    if λ(A) meets λ(Λ), a seeded pre-feedback ``K0`` separates them first. Written by hand because
    ``scipy.signal.place_poles`` refuses poles of multiplicity above rank B and warns when its iteration
    does not converge, and ``control.place_varga`` leaves dead-beat poles at ~1e-5 (docs/methods.md §3.2).

    Parameters
    ----------
    A : (n, n), B : (n, m) arrays; poles : n values (complex ones in conjugate pairs)

    Returns
    -------
    K : (m, n) array

    Raises
    ------
    StructureError
        ``(A, B)`` is not controllable.
    DesignError
        No well-conditioned eigenvector matrix was found (the residual ``(A - BK)X - XΛ`` is stated).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    check_shape("A", A, (n, n))
    check_shape("B", B, (n, None))
    m = B.shape[1]
    target = np.asarray(poles, dtype=complex).ravel()
    if target.size != n:
        raise DimensionError(f"{target.size} poles given for a system of order {n}; give one pole per state")
    if n == 0:
        return np.zeros((m, 0))
    kappa = controllability_indices(A, B)
    if sum(kappa) < n:
        raise StructureError(
            f"the pair (A, B) is not controllable (controllable subspace of dimension {sum(kappa)} < {n}): its "
            f"uncontrollable modes cannot be placed"
        )
    groups = _jordan_groups(target, m, kappa)
    Lam = sla.block_diag(*[_real_jordan(v, b) for v, sizes in groups for b in sizes])
    rng = np.random.default_rng(seed)
    scale_a = max(1.0, np.linalg.norm(A, 2))
    K0 = np.zeros((m, n))
    lam_t = np.linalg.eigvals(Lam)
    for _ in range(tries):
        sep = np.min(np.abs(np.linalg.eigvals(A - B @ K0)[:, None] - lam_t[None, :]))
        if sep > 1e-6 * scale_a:
            break
        K0 = rng.standard_normal((m, n)) * scale_a / max(np.linalg.norm(B, 2), 1e-300)
    A0 = A - B @ K0
    best = None
    for _ in range(tries):
        G = rng.standard_normal((m, n))
        X = sla.solve_sylvester(A0, -Lam, B @ G)
        c = np.linalg.cond(X)
        if np.isfinite(c) and (best is None or c < best[0]):
            best = (c, G, X)
    c, G, X = best if best is not None else (np.inf, None, None)
    if not np.isfinite(c) or c > 1e12:
        raise DesignError(
            f"pole placement failed: no eigenvector matrix with condition number below 1e12 found (best {c:.2e}) "
            f"for poles {np.array2string(target, precision=4)}; choose distinct poles or a disk radius"
        )
    K = K0 + np.linalg.solve(X.T, G.T).T
    Acl = A - B @ K
    res = np.linalg.norm(Acl @ X - X @ Lam) / (np.linalg.norm(X) * max(1.0, np.linalg.norm(Acl)))
    if not res < 1e-8:
        raise DesignError(
            f"pole placement residual ‖(A - BK)X - XΛ‖ is {res:.2e} (condition of X {c:.2e}); the requested poles "
            f"{np.array2string(target, precision=4)} cannot be placed accurately; choose distinct poles or a radius"
        )
    return K


def observer_gain(Axx: np.ndarray, Asx: np.ndarray, *, poles: Sequence[complex] | None = None,
                  radius: float | None = None) -> np.ndarray:
    """Gain L ((n-p) x m) placing ``λ(A_ξξ + L A_σξ)``, the observer error dynamics of (23)-(24).

    With the correction ``-L(σ[k+1] - Φσ[k])`` of (24) and ``σ[k+1] - Φσ[k] = A_σξ ε[k]`` (ε = ξ - ξ̂),
    the error obeys ``ε[k+1] = (A_ξξ + L A_σξ) ε[k]``; hence the sign (the paper's dead-beat L of the
    quarter car has negative entries, as ours).

    ``poles="deadbeat"`` (all at 0, the paper's choice) or an explicit list; or ``radius`` r: distinct
    real poles spread over ``[0.5 r, r]`` (a disk-placed observer, less noise gain than dead-beat,
    docs/methods.md §3.2).

    m = 1: Ackermann's formula on the dual pair. m > 1: :func:`place` on the dual pair
    ``(A_ξξᵀ, A_σξᵀ)``, exact also for repeated poles (dead-beat with m inputs becomes nilpotent of the
    observability index, not of order n - p); no iterative fallback, so no convergence warning.
    """
    k, m = Axx.shape[0], Asx.shape[0]
    if k == 0:
        return np.zeros((0, m))
    O = np.vstack([Asx @ np.linalg.matrix_power(Axx, i) for i in range(k)])
    sv = np.linalg.svd(O, compute_uv=False)
    if sv[-1] < 1e-10 * max(1.0, sv[0]):
        raise StructureError(
            f"(A_ξξ, A_σξ) is not observable (smallest singular value of its observability matrix {sv[-1]:.2e}): "
            f"the state-error observer (23)-(24) cannot be placed; use the disturbance estimator controller"
        )
    if radius is not None:
        if not (0 <= radius < 1):
            raise DesignError(f"observer radius must lie in [0, 1), got {radius}")
        target = np.linspace(0.5 * radius, radius, k) if k > 1 else np.array([radius])
    elif poles is None or (isinstance(poles, str) and poles == "deadbeat"):
        target = np.zeros(k)
    else:
        target = np.asarray(poles, dtype=complex).ravel()
        if target.size != k:
            raise DimensionError(f"observer poles: {target.size} given, the observer has order n - p = {k}")
    if m == 1:
        # Ackermann's formula on the dual pair (exact for repeated poles, e.g. dead-beat)
        Ad, Bd = Axx.T, Asx.T
        Ctr = np.hstack([np.linalg.matrix_power(Ad, i) @ Bd for i in range(k)])
        coeffs = np.real(np.poly(target))
        phiA = sum(c * np.linalg.matrix_power(Ad, k - i) for i, c in enumerate(coeffs))
        e = np.zeros((1, k))
        e[0, -1] = 1.0
        K = e @ np.linalg.solve(Ctr, phiA)
        return -K.T
    # m > 1: exact eigenstructure assignment on the dual pair (repeated poles, e.g. dead-beat, included)
    K = place(Axx.T, Asx.T, target)
    return -K.T


def observer_controller(cf: CanonicalForm, surface: Surface, Phi: ArrayLike, *, Ts: float,
                        L: ArrayLike | None = None, poles: Sequence[complex] | None = None,
                        radius: float | None = None, anti_windup: bool = False) -> Controller:
    """Laws (23)-(24) with the reduced-order state-error observer, as an LTI controller of order n - p.

    ``ξ̂[k+1] = A_ξξ ξ̂ + A_ξm y_m - L(σ[k+1] - Φσ[k])`` is made causal with ``w = ξ̂ + Lσ``::

        w[k+1] = A_ξξ w + (A_ξm C_m - A_ξξ L S + L Φ S) e_y,   u_fb = -A_σξ w + (F + A_σξ L S) e_y

    Anti-windup (docs/methods.md §9, observer-based: Kothare et al. 1994): under law (23) the innovation is
    ``σ[k+1] - Φσ[k] = A_σξ ε[k] + Δ[k]`` with the drive deficit ``Δ[k] = u_applied[k] - u_cmd[k]``
    (input matrix ``I_m`` in σ coordinates). With ``anti_windup`` the observer is fed the drive applied,
    ``ξ̂[k+1] = A_ξξ ξ̂ + A_ξm y_m - L(σ[k+1] - Φσ[k] - Δ[k])``, so ``w[k+1]`` gains ``L Δ[k]``:
    ``Baw = L``, and the error keeps obeying ``ε[k+1] = (A_ξξ + L A_σξ) ε[k]`` on the model whatever the
    actuator does.
    """
    Phi = _phi(Phi, cf.m)
    Axx, Axm, Asx, Cm, sc = observer_blocks(cf, surface.S)
    if L is None:
        L = observer_gain(Axx, Asx, poles=poles, radius=radius)
    L = np.asarray(L, dtype=float).reshape(Axx.shape[0], cf.m)
    S = np.asarray(surface.S)
    F = _direct_gain(sc, S, Phi, cf.T)
    Ak = Axx
    Bk = Axm @ Cm - Axx @ L @ S + L @ Phi @ S
    Ck = -Asx
    Dk = F + Asx @ L @ S
    return Controller(kind="smc_seo", Ak=Ak, Bk=Bk, Ck=Ck, Dk=Dk, Ts=Ts, S=surface.S, Phi=readonly(Phi),
                      L=readonly(L), T_z=sc.T_z, Baw=L.copy() if anti_windup else None)


def with_anti_windup(controller: Controller) -> Controller:
    """The same law fed the drive actually applied: ``controller`` with its anti-windup ``Baw`` (docs/methods.md §9).

    ``(Ak, Bk, Ck, Dk)`` are unchanged. ``Baw`` follows from the law's own data: empty (0, m) for (19),
    ``[-I/λ; 0]`` for (21)-(22) with the leak λ read from ``Ak = [[λI, -Φ], [0, 0]]``, ``L`` for (23)-(24).
    The builders give the same with ``anti_windup=True``; this serves controllers built elsewhere (the LMI
    proposals of :mod:`studio.lmi.synthesis`, a controller read back from a file).

    Without ``anti_windup`` (the builders' default) a law is the paper's and its interface is ``e_y -> u_fb``
    (:meth:`Controller.to_control`, the export); with it, the rig's real-time code must pass the deficit
    ``u_applied - u_cmd`` back every sample (:mod:`studio.export` writes that call).
    """
    m = controller.Dk.shape[0]
    if controller.kind == "smc":
        Baw = np.zeros((0, m))
    elif controller.kind == "smc_de":
        lam_block = np.asarray(controller.Ak)[:m, :m]
        lam = float(lam_block[0, 0])
        if controller.nc != 2 * m or not np.allclose(lam_block, lam * np.eye(m), rtol=0, atol=1e-14) or not lam > 0:
            raise DesignError(
                f"{controller.kind}: Ak does not have the estimator's form [[λI, -Φ], [0, 0]] (order 2m = {2 * m}, "
                f"found {controller.nc}); build it with studio.smc.estimator_controller(..., anti_windup=True)"
            )
        Baw = np.vstack([-np.eye(m) / lam, np.zeros((m, m))])
    elif controller.kind == "smc_seo":
        if controller.L is None:
            raise DesignError("smc_seo without its observer gain L: the anti-windup input Baw = L is unknown")
        Baw = np.asarray(controller.L, dtype=float).copy()
    else:
        raise DesignError(f"no anti-windup for controller kind {controller.kind!r}; known: {list(CONTROLLER_KINDS)}")
    return replace(controller, Baw=Baw)


def build_controller(kind: str, cf: CanonicalForm, surface: Surface, Phi: ArrayLike, *, Ts: float,
                     **options: object) -> Controller:
    """Dispatch on ``kind`` in :data:`CONTROLLER_KINDS`; ``options`` go to the builder of that kind
    (``anti_windup`` for all; ``leak`` for ``"smc_de"``; ``L``, ``poles`` or ``radius`` for ``"smc_seo"``)."""
    if kind == "smc":
        return direct_controller(cf, surface, Phi, Ts=Ts, **options)
    if kind == "smc_de":
        return estimator_controller(cf, surface, Phi, Ts=Ts, **options)
    if kind == "smc_seo":
        return observer_controller(cf, surface, Phi, Ts=Ts, **options)
    raise DesignError(f"unknown controller kind {kind!r}; choose from {list(CONTROLLER_KINDS)}")


# ------------------------------------------------------------------------------------------ design stage


@dataclass(frozen=True)
class Design:
    """Stage *design*: canonical form of the nominal model, the sliding surface, Φ and the laws by kind."""

    canonical: CanonicalForm
    surface: Surface
    Phi: np.ndarray
    controllers: Mapping[str, Controller]
    choices: Mapping | None = None
    """Per law how it was chosen when the design is the certified one (``studio.pipeline.certified_design``):
    the candidates' worst cases over the box, certification and the rule; None for the settings as given."""


def design_laws(model: DiscretePlant, spec: ControllerSpec, *, rank_tol: float | None = None) -> Design | None:
    """The sliding surface, Φ and every law ``spec`` asks for, on the nominal model (paper (6)-(24)).

    Parameters
    ----------
    model : DiscretePlant
        The design model.
    spec : studio.problem.ControllerSpec
        Kinds, Φ, surface (disk radius or S), observer and estimator leak.
    rank_tol : float, optional
        Tolerance of the rank decisions of the canonical form.

    Returns
    -------
    Design, or None when ``spec.kinds`` is empty (feed-forward only).
    """
    if not spec.kinds:
        return None
    cf = canonical_form(model.A, model.B, model.C, tol=rank_tol)
    if spec.surface is not None and spec.surface.S is not None:
        surface = surface_from_S(cf, [list(r) for r in spec.surface.S], model.C, model.B)
        out = [complex(z) for z in np.concatenate([surface.movable, surface.near_fixed]) if abs(z) >= 1]
        if out:
            raise ProblemError(f"[controller.surface].S gives sliding eigenvalue(s) "
                               f"{[round(abs(z), 4) for z in out]} (moduli) on or outside the unit circle: the motion "
                               f"on the surface would not decay; choose another S or give radius = r to design one")
    else:
        radius = "auto" if spec.surface is None or spec.surface.radius is None else spec.surface.radius
        surface = design_surface(cf, radius=radius if radius == "auto" else float(radius))
    m = model.m
    phi = [float(x) for x in (spec.Phi if spec.Phi is not None else [0.0] * m)]
    if len(phi) != m:
        raise DimensionError(f"[controller].Phi has {len(phi)} entries, the plant has m = {m} inputs; "
                             f"give one per input")
    Phi = np.diag(phi)
    observer = dict(spec.observer.options())
    if "L" in observer:
        L = np.array([list(r) for r in observer["L"]], dtype=float)
        k = cf.n - cf.p
        if L.shape != (k, m):
            raise DimensionError(
                f"[controller.observer].L has shape {L.shape}, expected (n - p, m) = ({k}, {m}) for this plant"
            )
        observer["L"] = L
    controllers = {}
    for kind in spec.kinds:
        extra = observer if kind == "smc_seo" else ({"leak": spec.estimator_leak} if kind == "smc_de" else {})
        controllers[kind] = build_controller(kind, cf, surface, Phi, Ts=model.Ts, anti_windup=spec.anti_windup,
                                             **extra).named(model.output_names, model.input_names)
    if "smc_seo" in controllers and "L" in observer:
        Axx, _, Asx, _, _ = observer_blocks(cf, surface.S)
        lam = np.linalg.eigvals(Axx + observer["L"] @ Asx) if Axx.size else np.zeros(0)
        if lam.size and np.abs(lam).max() >= 1:
            raise ProblemError(f"[controller.observer].L gives observer error eigenvalue(s) of modulus up to "
                               f"{np.abs(lam).max():.4g} >= 1: the state-error estimate would grow; choose L with "
                               f"A_xixi + L A_sigmaxi Schur, or give poles = 'deadbeat' / radius = r")
    return Design(canonical=cf, surface=surface, Phi=readonly(Phi), controllers=MappingProxyType(controllers))

