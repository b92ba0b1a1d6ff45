"""
Per-zone limits of a stacked actuator vector of several beams (issue 15, item 1).

The constraint set C of the stacked vector u = (u_1, ..., u_B) is

    lower_j <= u_j <= upper_j,   |u_j - u_prev,j| <= max_move_j,   u_j = u_prev,j (held),
    |D1 u_b| <= max_bend1_b,     |D2 u_b| <= max_bending_b         (inside each beam b),
    average_min_b <= mean(u_b) <= average_max_b,

with per-zone arrays for the range and the move (absolute positions, e.g. 0..100 %) and bend
limits that never couple the last zone of one beam with the first of the next. The range and
move bounds are a box; the bend and average limits are rows A u of :meth:`ZoneLimits.rows`.
The projection onto C (Euclidean or in a metric) is a QP and lives in
:mod:`cd_control.constrained_svd`; this module only describes C. Nothing here imports rclpy
or a QP solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scipy.sparse (1 s of imports) only once bend rows are built
    from scipy import sparse

__all__ = ['ZoneLimits', 'block_differences']


def _difference(n: int, order: int) -> sparse.csr_matrix:
    from scipy import sparse
    if n <= order:
        return sparse.csr_matrix((0, n))
    stencil = [[-1.0, 1.0], [1.0, -2.0, 1.0]][order - 1]
    rows = n - order
    return sparse.diags([np.full(rows, c) for c in stencil], list(range(order + 1)),
                        (rows, n)).tocsr()


def block_differences(sizes: Sequence[int], order: int = 2) -> sparse.csr_matrix:
    """Return blockdiag(D_1, ..., D_B): first (order 1) or second differences inside each beam."""
    from scipy import sparse
    return sparse.block_diag([_difference(int(n), order) for n in sizes], format='csr')


@dataclass(frozen=True, eq=False)
class ZoneLimits:
    """
    The constraint set of a stacked actuator vector, every entry in actuator units.

    Attributes
    ----------
    lower, upper : numpy.ndarray
        Range of each zone, shape (n,) (+-inf where unbounded).
    max_move : numpy.ndarray
        Largest change per sample of each zone (n,), > 0 (inf: none).
    sizes : tuple of int
        Zones of each beam, in stacking order; they sum to n.
    max_bend1, max_bending : tuple of float
        Per beam, the largest |first| and |second| difference inside the beam (inf: none).
    average_min, average_max : tuple of float
        Per beam, the band of the beam's mean position (+-inf: none; empty: none for all).

    """

    lower: np.ndarray
    upper: np.ndarray
    max_move: np.ndarray
    sizes: Tuple[int, ...]
    max_bend1: Tuple[float, ...]
    max_bending: Tuple[float, ...]
    average_min: Tuple[float, ...] = ()
    average_max: Tuple[float, ...] = ()

    def __post_init__(self) -> None:
        """Fill empty average bands with none per beam."""
        for name, none in (('average_min', -np.inf), ('average_max', np.inf)):
            if not getattr(self, name):
                object.__setattr__(self, name, (none,) * len(self.sizes))

    @property
    def n(self) -> int:
        """Return the number of zones n."""
        return int(self.lower.size)

    def validate(self) -> None:
        """Raise ValueError, saying why, unless the limits describe a non-empty set."""
        n = self.n
        if any(np.shape(a) != (n,) for a in (self.upper, self.max_move)) or sum(self.sizes) != n:
            raise ValueError(f'zone limits: arrays and beam sizes {self.sizes} disagree on n')
        if len(self.max_bend1) != len(self.sizes) or len(self.max_bending) != len(self.sizes):
            raise ValueError('zone limits: one bend limit of each order per beam')
        if np.any(np.isnan(self.lower)) or np.any(np.isnan(self.upper)):
            raise ValueError('zone limits must not be NaN')
        if np.any(self.lower > self.upper):
            raise ValueError('zone limits: a minimum exceeds its maximum')
        if len(self.average_min) != len(self.sizes) or len(self.average_max) != len(self.sizes):
            raise ValueError('zone limits: one average band per beam')
        if any(not lo <= hi for lo, hi in zip(self.average_min, self.average_max)):
            raise ValueError('zone limits: an average_min exceeds its average_max (or is NaN)')
        bends = self.max_bend1 + self.max_bending
        if not (np.all(self.max_move > 0) and all(b > 0 for b in bends)):
            raise ValueError('zone limits: max_move and the bend limits must be > 0')

    def scaled(self, scale: np.ndarray) -> 'ZoneLimits':
        """
        Return the limits of x = scale * u (scale > 0, constant inside each beam).

        Raises
        ------
        ValueError
            When a scale is not positive or varies inside a beam (bend limits would not scale).

        """
        scale = np.asarray(scale, dtype=float)
        edges = np.cumsum((0,) + self.sizes)
        per_beam = [scale[a:b] for a, b in zip(edges[:-1], edges[1:])]
        if np.any(scale <= 0) or any(np.ptp(s) > 1e-12 * s[0] for s in per_beam if s.size):
            raise ValueError('a zone scaling must be > 0 and the same inside each beam')
        first = [float(s[0]) if s.size else 1.0 for s in per_beam]
        return ZoneLimits(lower=self.lower * scale, upper=self.upper * scale,
                          max_move=self.max_move * scale, sizes=self.sizes,
                          max_bend1=tuple(b * f for b, f in zip(self.max_bend1, first)),
                          max_bending=tuple(b * f for b, f in zip(self.max_bending, first)),
                          average_min=tuple(a * f for a, f in zip(self.average_min, first)),
                          average_max=tuple(a * f for a, f in zip(self.average_max, first)))

    def rows(self) -> Tuple[sparse.csr_matrix, np.ndarray, np.ndarray]:
        """Return (A, lower, upper) of the finite bend and average limits as bl <= A u <= bu."""
        if '_rows' not in self.__dict__:
            object.__setattr__(self, '_rows', self._make_rows())
        rows: Tuple[sparse.csr_matrix, np.ndarray, np.ndarray] = self.__dict__['_rows']
        return rows

    def _make_rows(self) -> Tuple[sparse.csr_matrix, np.ndarray, np.ndarray]:
        from scipy import sparse
        blocks, lows, highs = [], [], []
        start = 0
        for b, size in enumerate(self.sizes):
            local_rows = []
            for order, limit in ((1, self.max_bend1[b]), (2, self.max_bending[b])):
                if np.isfinite(limit) and size > order:
                    local_rows.append((_difference(size, order), -limit, limit))
            band = (self.average_min[b], self.average_max[b])
            if size and (np.isfinite(band[0]) or np.isfinite(band[1])):
                local_rows.append((sparse.csr_matrix(np.full((1, size), 1.0 / size)), *band))
            for local, low, high in local_rows:
                blocks.append(sparse.hstack([sparse.csr_matrix((local.shape[0], start)), local,
                                             sparse.csr_matrix(
                                                 (local.shape[0], self.n - start - size))]))
                lows.append(np.full(local.shape[0], low))
                highs.append(np.full(local.shape[0], high))
            start += size
        if not blocks:
            return sparse.csr_matrix((0, self.n)), np.zeros(0), np.zeros(0)
        return sparse.vstack(blocks).tocsr(), np.concatenate(lows), np.concatenate(highs)

    def at_range(self, u: np.ndarray, rtol: float = 1e-7) -> np.ndarray:
        """Return the mask of zones at their minimum or maximum (within rtol (1 + |u|))."""
        u = np.asarray(u, dtype=float)
        tol = rtol * (1.0 + np.abs(u))
        at: np.ndarray = (np.abs(u - self.lower) <= tol) | (np.abs(u - self.upper) <= tol)
        return at

    def clip_range(self, u: np.ndarray) -> np.ndarray:
        """Return u clipped to the zones' ranges."""
        return np.asarray(np.clip(u, self.lower, self.upper))

    def box(self, previous: np.ndarray,
            held: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Return (lower, upper) of range, move and held zones given ``previous``."""
        previous = np.asarray(previous, dtype=float)
        low = np.maximum(self.lower, previous - self.max_move)
        high = np.minimum(self.upper, previous + self.max_move)
        high = np.maximum(high, low)  # outside the range: move towards it as fast as allowed
        if held is not None:
            low, high = np.where(held, previous, low), np.where(held, previous, high)
        return low, high

    def admits(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> bool:
        """Return True when ``requested`` meets every limit as it is (strict, NaN never)."""
        requested = np.asarray(requested, dtype=float)
        low, high = self.box(previous, held)
        if not (np.all(requested >= low) and np.all(requested <= high)):
            return False
        moving = np.abs(requested - previous)
        if np.any((moving >= self.max_move * (1.0 - 1e-12)) & (moving > 0)):
            return False  # a move at its limit binds
        rows, bl, bu = self.rows()
        if rows.shape[0] == 0:
            return bool(np.all(np.isfinite(requested)))
        values = rows @ requested
        return bool(np.all(values >= bl) and np.all(values <= bu))
