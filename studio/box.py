"""The parameter box and its points: the box value used by the cover and the certificates, the tensor
grid of nodes and cells the cover interpolates on, and the vertices, grids and random samples the
verifier simulates (docs/methods.md §2.8 step 2, §3.3).

Two views of one box, on purpose: :class:`Box` (arrays ``lo <= θ <= hi`` in plant parameter order, fixed
parameters apart) is what the cover proves things over and what a certificate stores;
:func:`box_points` takes the problem's ``[parameters.box]`` mapping ``name -> (lo, hi)`` and returns full
parameter sets (the model values elsewhere), which is what the plant builders and the simulator take.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DesignError, DimensionError, ProblemError

__all__ = ["Box", "grid_cells", "grid_shape", "grid_bytes", "memory_budget", "BOX_KINDS", "box_points"]

MEMORY_BUDGET = 4 * 2**30
"""Bytes one grid (and the cover built on it, :func:`studio.cover.cover_bytes`) may take; a smaller address-space
limit of the process (``ulimit -v``) lowers it to half that limit (:func:`memory_budget`)."""


@dataclass(frozen=True)
class Box:
    """A parameter box ``lo <= θ <= hi`` around a nominal point (SI units, plant parameter order).

    Parameters outside the box (fixed ones) are not listed: give them in ``fixed``.
    """

    names: tuple
    lo: np.ndarray
    hi: np.ndarray
    nominal: np.ndarray
    fixed: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        lo, hi, nom = (np.asarray(v, dtype=float).reshape(-1) for v in (self.lo, self.hi, self.nominal))
        d = len(self.names)
        if not (lo.shape == hi.shape == nom.shape == (d,)):
            raise DimensionError(f"Box: names, lo, hi, nominal must all have {d} entries")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo > hi).any():
            raise ProblemError(f"Box: need finite lo <= hi, got lo={lo.tolist()}, hi={hi.tolist()}")
        if ((nom < lo - 1e-12 * abs(lo)) | (nom > hi + 1e-12 * abs(hi))).any():
            raise ProblemError(
                f"Box: the nominal point {nom.tolist()} is outside [lo, hi]; widen the box to contain it"
            )
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "lo", readonly(lo))
        object.__setattr__(self, "hi", readonly(hi))
        object.__setattr__(self, "nominal", readonly(nom))
        object.__setattr__(self, "fixed", {k: float(v) for k, v in dict(self.fixed).items()})

    @property
    def d(self) -> int:
        return len(self.names)

    @property
    def widths(self) -> np.ndarray:
        return self.hi - self.lo

    def scaled(self, gamma: float) -> Box:
        """The box scaled by γ about the nominal point (γ = 1: itself; γ = 0: the nominal point)."""
        g = float(gamma)
        return Box(
            self.names,
            self.nominal + g * (self.lo - self.nominal),
            self.nominal + g * (self.hi - self.nominal),
            self.nominal,
            self.fixed,
        )

    def params(self, theta: ArrayLike) -> dict:
        """A full parameter mapping (box parameters at θ, fixed ones at their values)."""
        out = dict(self.fixed)
        out.update({k: float(v) for k, v in zip(self.names, np.asarray(theta, dtype=float))})
        return out

    def to_dict(self) -> dict:
        return {
            "names": list(self.names),
            "lo": self.lo.tolist(),
            "hi": self.hi.tolist(),
            "nominal": self.nominal.tolist(),
            "fixed": dict(self.fixed),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> Box:
        return cls(tuple(d["names"]), d["lo"], d["hi"], d["nominal"], d.get("fixed", {}))


def memory_budget() -> int:
    """The bytes a grid or cover may take: :data:`MEMORY_BUDGET`, or half the process's address-space limit if
    that is smaller."""
    budget = int(MEMORY_BUDGET)
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft not in (resource.RLIM_INFINITY, -1) and soft > 0:
            budget = min(budget, soft // 2)
    except (ImportError, OSError, ValueError):
        pass
    return budget


def grid_shape(box: Box, counts: Sequence[int]) -> tuple[tuple, int, int]:
    """``(nodes per axis, number of nodes, number of cells)`` of :func:`grid_cells`, without building it
    (Python integers: no overflow for any number of parameters)."""
    counts = [int(k) for k in counts]
    if len(counts) != box.d or min(counts, default=2) < 1:
        raise DimensionError(f"grid counts {counts} must give >= 1 node for each of the {box.d} parameters")
    shape = tuple(1 if box.widths[j] == 0 else max(k, 2) for j, k in enumerate(counts))
    return shape, math.prod(shape), math.prod(max(s - 1, 1) for s in shape)


def grid_bytes(box: Box, counts: Sequence[int]) -> int:
    """Estimated peak bytes of :func:`grid_cells` (the node tuples and array, the cells' corner tuples and bounds)."""
    shape, N, Nc = grid_shape(box, counts)
    d = box.d
    corners = math.prod(2 if s > 1 else 1 for s in shape)
    return N * (64 + 32 * d) + Nc * (64 + 40 * corners + 32 * d)


def grid_cells(box: Box, counts: Sequence[int]) -> tuple[np.ndarray, list[tuple[int, ...]], np.ndarray, np.ndarray]:
    """Nodes of a tensor grid and its cells.

    Returns
    -------
    nodes : (N, d) array, N = Π counts (C order: last parameter fastest)
    cells : list of tuples of 2^d node indices (corners of each cell)
    cell_lo, cell_hi : (Nc, d) arrays
    """
    counts = [int(k) for k in counts]
    _, N, Nc = grid_shape(box, counts)
    need, budget = grid_bytes(box, counts), memory_budget()
    if need > budget:
        raise DesignError(
            f"a grid of {N:.3g} nodes and {Nc:.3g} cells over {box.d} coordinates ({counts}) would need about "
            f"{need / 2**30:.3g} GB, more than the {budget / 2**30:.3g} GB allowed; use fewer nodes or fewer "
            f"coordinates (a smaller box)"
        )
    axes = []
    for j, k in enumerate(counts):
        if box.widths[j] == 0 or k == 1:
            axes.append(np.array([box.lo[j]]) if box.widths[j] == 0 else np.array([box.lo[j], box.hi[j]]))
        else:
            axes.append(np.linspace(box.lo[j], box.hi[j], k))
    shape = tuple(len(a) for a in axes)
    nodes = np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, box.d)
    index = np.arange(nodes.shape[0]).reshape(shape)
    cells, lo, hi = [], [], []
    for start in itertools.product(*[range(max(s - 1, 1)) for s in shape]):
        corners = []
        for off in itertools.product(*[(0, 1) if s > 1 else (0,) for s in shape]):
            corners.append(int(index[tuple(a + b for a, b in zip(start, off))]))
        cells.append(tuple(corners))
        lo.append([axes[j][start[j]] for j in range(box.d)])
        hi.append([axes[j][start[j] + 1] if shape[j] > 1 else axes[j][0] for j in range(box.d)])
    return nodes, cells, np.array(lo), np.array(hi)


BOX_KINDS = ("vertices", "grid", "random")


def box_points(box: Mapping[str, Sequence[float]], nominal: Mapping[str, float], *, kind: str,
               n: int | None = None, seed: int = 0) -> list:
    """Parameter points of a box: its vertices, a grid, or uniform random samples.

    Parameters
    ----------
    box : mapping name -> (lo, hi)
        The uncertain parameters (problem ``[parameters.box]``); the others stay at ``nominal``.
    nominal : mapping name -> value
        All parameters (the model values).
    kind : {"vertices", "grid", "random"}
        ``vertices``: the 2^d corners; ``grid``: ``n`` evenly spaced values per parameter (n^d points,
        corners included); ``random``: ``n`` points uniform in the box from ``default_rng(seed)``.

    Returns
    -------
    list of dict, each a full parameter set.
    """
    if kind not in BOX_KINDS:
        raise ProblemError(f"unknown point kind {kind!r}; choose one of {list(BOX_KINDS)}")
    names = [k for k, (lo, hi) in box.items() if hi > lo]
    lo = np.array([float(box[k][0]) for k in names])
    hi = np.array([float(box[k][1]) for k in names])
    if kind == "vertices":
        grid = [np.array([a, b]) for a, b in zip(lo, hi)]
    elif kind == "grid":
        if n is None or int(n) < 2:
            raise ProblemError(f"a grid needs n >= 2 values per parameter; got n = {n}")
        grid = [np.linspace(a, b, int(n)) for a, b in zip(lo, hi)]
    else:
        if n is None or int(n) < 1:
            raise ProblemError(f"random points need n >= 1; got n = {n}")
        u = np.random.default_rng(seed).uniform(size=(int(n), len(names)))
        vals = lo + u * (hi - lo)
        return [dict(nominal, **{k: float(v) for k, v in zip(names, row)}) for row in vals]
    if not names:
        return [dict(nominal)]
    mesh = np.meshgrid(*grid, indexing="ij")
    rows = np.stack([m.ravel() for m in mesh], axis=1)
    return [dict(nominal, **{k: float(v) for k, v in zip(names, row)}) for row in rows]
