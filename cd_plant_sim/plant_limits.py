"""
What the actuators of every beam can physically do: the plant's limits, per beam.

Each beam b of the stacked actuator vector u = (u_1, ..., u_B) has its own constraint set
(seed section 4.4): range and move per zone, first- and second-order bend limits and the
average band inside the beam (never across two beams), zones held at their previous position.
Each beam is an :class:`cd_core.limits.ActuatorLimits` (every limit kind, per zone or for the
whole beam), realized by its exact Euclidean projection
(:meth:`~cd_core.limits.ActuatorLimits.apply`). Nothing here imports rclpy.
"""

from typing import Optional, Sequence, Tuple

from cd_core.input_bounds import setpoint_bound
from cd_core.limits import ActuatorLimits
import numpy as np

__all__ = ['PlantLimits', 'beam_limits_of']

#: One beam's limits, every kind.
BeamLimit = ActuatorLimits


def beam_limits_of(limits: ActuatorLimits) -> Tuple[BeamLimit, ...]:
    """Return the per-beam limits of a model's stacked :class:`ActuatorLimits`."""
    n = int(np.size(limits.lower)) if limits.sizes is None else sum(limits.sizes)
    sizes = limits.beam_sizes(n)
    edges = np.cumsum((0,) + tuple(sizes))
    per_beam = {k: limits.per_beam(k, n) for k in ('max_bend1', 'max_bending', 'average_min',
                                                   'average_max')}
    zones = {k: np.broadcast_to(np.asarray(getattr(limits, k), dtype=float), (n,))
             for k in ('lower', 'upper', 'max_move')}
    return tuple(ActuatorLimits(**{k: v[a:b].copy() for k, v in zones.items()},
                                **{k: float(v[i]) for k, v in per_beam.items()})
                 for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])))


class PlantLimits:
    """
    The limits of every beam of a machine, applied to the stacked actuator vector.

    Parameters
    ----------
    beams : sequence of ActuatorLimits
        One per beam, in stacking order.
    sizes : sequence of int
        Zones of each beam.

    Raises
    ------
    ValueError
        When the counts disagree or a beam's limits describe an empty set.

    """

    def __init__(self, beams: Sequence[BeamLimit], sizes: Sequence[int]) -> None:
        if len(beams) != len(sizes):
            raise ValueError(f'the plant has {len(sizes)} beams but {len(beams)} sets of '
                             'actuator limits were given (one per beam)')
        for limit in beams:
            limit.validate()
        edges = np.cumsum((0,) + tuple(int(s) for s in sizes))
        self.beams = tuple(beams)
        self.slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
        ranges = [(limit.lower, limit.upper) for limit in self.beams]
        #: The per-zone range (lower, upper) of the stacked vector.
        self.lower, self.upper = (np.concatenate([
            np.broadcast_to(np.asarray(r[i], dtype=float), (part.stop - part.start,))
            for r, part in zip(ranges, self.slices)]) for i in (0, 1))

    def clip_range(self, u: np.ndarray) -> np.ndarray:
        """Return u clipped to every zone's range."""
        return np.asarray(np.clip(u, self.lower, self.upper))

    def setpoint_bound(self, beam: int) -> float:
        """Return the largest |setpoint| a beam accepts (10 x its span, see input_bounds)."""
        part = self.slices[beam]
        return setpoint_bound(ActuatorLimits.single(minimum=float(np.min(self.lower[part])),
                                                    maximum=float(np.max(self.upper[part]))))

    def apply(self, requested: np.ndarray, previous: np.ndarray,
              held: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the realized positions: each beam's request inside its limits."""
        if len(self.beams) == 1:
            return self.beams[0].apply(requested, previous, held)
        return np.concatenate([
            limit.apply(requested[part], previous[part], None if held is None else held[part])
            for limit, part in zip(self.beams, self.slices)])
