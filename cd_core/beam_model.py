"""
The classes of a multi-beam, multi-measurement CD model (issue 15, item 1).

A :class:`BeamModel` holds several actuator beams acting on several measured properties; its
stacked interaction matrix

    G = [[G_11 ... G_1B], ..., [G_M1 ... G_MB]],   y = G u + d,

has one block row per measurement (its bins) and one block column per beam (its zones); the
block G_mb is the spatial response of eq. (41)-(42) with the pair's gain. The file format and
its parsing are :mod:`cd_core.beams` (which re-exports these classes). Nothing here imports
rclpy.
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

from cd_core.limits import ActuatorLimits as ZoneLimits
from cd_core.model import ModelError
import numpy as np

__all__ = ['Beam', 'BeamModel', 'Measurement', 'Pair', 'zone_positions']


@dataclass(frozen=True)
class Beam:
    """
    One actuator beam: ``n_zones`` zones in ``units`` with per-zone range and bend limits.

    ``minimum``/``maximum`` are per-zone arrays (n_zones,); ``max_move`` per zone per sample;
    ``max_bend1``/``max_bending`` bound the first and second differences inside this beam.
    """

    name: str
    n_zones: int
    units: str
    minimum: np.ndarray
    maximum: np.ndarray
    max_move: np.ndarray
    max_bend1: float
    max_bending: float

    @property
    def span(self) -> np.ndarray:
        """Return the zones' ranges maximum - minimum (inf where unbounded)."""
        return np.asarray(self.maximum - self.minimum)


@dataclass(frozen=True)
class Measurement:
    """
    One measured property: ``n_bins`` bins, the sheet on bins ``first..last`` (0-based).

    ``target`` (n_bins,) in ``units``; ``weight`` scales the property in the stacked problem
    (per unit of the property, see :mod:`cd_design.stacked`); ``bin_width_mm`` (optional)
    places the bins across the machine for plots.
    """

    name: str
    n_bins: int
    units: str
    first: int
    last: int
    target: np.ndarray
    weight: float
    bin_width_mm: Optional[float] = None

    @property
    def on_sheet(self) -> np.ndarray:
        """Return the mask of on-sheet bins (n_bins,)."""
        mask = np.zeros(self.n_bins, dtype=bool)
        mask[self.first:self.last + 1] = True
        return mask


@dataclass(frozen=True)
class Pair:
    """The response of measurement ``measurement`` to beam ``beam``: block and dynamics."""

    measurement: str
    beam: str
    block: np.ndarray
    theta_s: float
    tau_s: float


@dataclass(frozen=True)
class BeamModel:
    """
    A model of several beams and measurements; :meth:`interaction_matrix` stacks the pairs.

    Attributes
    ----------
    name : str
        Model name.
    beams, measurements : tuple
        :class:`Beam` and :class:`Measurement` in stacking order.
    pairs : tuple of Pair
        One per (measurement, beam), every combination present.

    """

    name: str
    beams: Tuple[Beam, ...]
    measurements: Tuple[Measurement, ...]
    pairs: Tuple[Pair, ...]

    @property
    def n_zones(self) -> int:
        """Return the number of actuator zones of all beams, n."""
        return sum(b.n_zones for b in self.beams)

    @property
    def n_bins(self) -> int:
        """Return the number of bins of all measurements, m."""
        return sum(m.n_bins for m in self.measurements)

    def beam_slices(self) -> List[slice]:
        """Return each beam's slice of the stacked actuator vector."""
        return _slices([b.n_zones for b in self.beams])

    def measurement_slices(self) -> List[slice]:
        """Return each measurement's slice of the stacked profile."""
        return _slices([m.n_bins for m in self.measurements])

    def pair(self, measurement: str, beam: str) -> Pair:
        """Return the pair of a measurement and a beam by name."""
        return next(p for p in self.pairs if p.measurement == measurement and p.beam == beam)

    def interaction_matrix(self) -> np.ndarray:
        """Return the stacked G (m x n), measurement units per actuator unit."""
        return np.block([[self.pair(m.name, b.name).block for b in self.beams]
                         for m in self.measurements])

    def target(self) -> np.ndarray:
        """Return the stacked target profile (m,)."""
        return np.concatenate([m.target for m in self.measurements])

    def on_sheet(self) -> np.ndarray:
        """Return the stacked on-sheet mask (m,)."""
        return np.concatenate([m.on_sheet for m in self.measurements])

    def limits(self) -> ZoneLimits:
        """Return the per-zone limits of the stacked actuator vector (actuator units)."""
        return ZoneLimits(lower=np.concatenate([b.minimum for b in self.beams]),
                          upper=np.concatenate([b.maximum for b in self.beams]),
                          max_move=np.concatenate([b.max_move for b in self.beams]),
                          sizes=tuple(b.n_zones for b in self.beams),
                          max_bend1=tuple(b.max_bend1 for b in self.beams),
                          max_bending=tuple(b.max_bending for b in self.beams))

    def common_dynamics(self) -> Tuple[float, float]:
        """
        Return (theta_s, tau_s) shared by every pair with a response.

        Raises
        ------
        ModelError
            When the pairs' dynamics differ: the per-mode robust design of the paper needs one
            scalar p(s) for the whole stacked plant (see :mod:`cd_design.stacked`).

        """
        active = [p for p in self.pairs if np.any(p.block)] or list(self.pairs)
        found = sorted({(p.theta_s, p.tau_s) for p in active})
        if len(found) > 1:
            listed = ', '.join(f'{p.measurement}/{p.beam}: theta {p.theta_s:g} s, tau '
                               f'{p.tau_s:g} s' for p in active)
            raise ModelError(f'the pairs have different dynamics ({listed}); the per-mode design '
                             'needs one p(s) for all pairs')
        return found[0]


def _slices(sizes: Sequence[int]) -> List[slice]:
    edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def zone_positions(model: BeamModel, positions: Optional[np.ndarray] = None) -> np.ndarray:
    """Return the starting positions: ``positions`` checked, or mid-range (0 if unbounded)."""
    limits = model.limits()
    if positions is None:
        bounded = np.isfinite(limits.lower) & np.isfinite(limits.upper)
        low, high = np.where(bounded, limits.lower, 0.0), np.where(bounded, limits.upper, 0.0)
        middle = 0.5 * (low + high)
        return np.where(bounded, middle, np.clip(0.0, limits.lower, limits.upper))
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (model.n_zones,) or not np.all(np.isfinite(positions)):
        raise ModelError(f'positions must be {model.n_zones} finite values (all beams stacked), '
                         f'got shape {positions.shape}')
    return positions
