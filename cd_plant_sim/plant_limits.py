"""
What the actuators of every beam can physically do: the plant's limits, per beam.

Each beam b of the stacked actuator vector u = (u_1, ..., u_B) has its own constraint set
(seed section 4.4): range and move per zone, first- and second-order bend limits and the
average band inside the beam (never across two beams), zones held at their previous position.
A beam whose range and move are the same for every zone is an
:class:`cd_core.limits.ActuatorLimits` (every limit kind, realized by its exact Euclidean
projection, :meth:`~cd_core.limits.ActuatorLimits.apply`); a beam with per-zone ranges or
moves is the box of :meth:`cd_core.beam_limits.ZoneLimits.box` (its realization is the clip
to that box, the projection onto it), and bend or average limits on such a beam are refused:
the plant would not enforce them. Nothing here imports rclpy.
"""

import math
from typing import Optional, Sequence, Tuple, Union

from cd_core.beam_limits import ZoneLimits
from cd_core.input_bounds import setpoint_bound
from cd_core.limits import ActuatorLimits
import numpy as np

__all__ = ['PlantLimits', 'beam_limits_of']

#: One beam's limits: every kind (uniform range and move) or a per-zone box.
BeamLimit = Union[ActuatorLimits, ZoneLimits]


def _uniform(values: np.ndarray) -> bool:
    return bool(np.all(values == values[0]))


def beam_limits_of(limits: ZoneLimits) -> Tuple[BeamLimit, ...]:
    """
    Return the per-beam limits of a model's stacked :class:`ZoneLimits`.

    ``average_min``/``average_max`` per beam are taken when the limits carry them.

    Raises
    ------
    ValueError
        For a beam with per-zone ranges or moves and a finite bend or average limit.

    """
    edges = np.cumsum((0,) + tuple(limits.sizes))
    averages = [getattr(limits, key, None) for key in ('average_min', 'average_max')]
    beams = []
    for b, (start, stop) in enumerate(zip(edges[:-1], edges[1:])):
        low, high = limits.lower[start:stop], limits.upper[start:stop]
        move = limits.max_move[start:stop]
        avg_min = -math.inf if averages[0] is None else float(averages[0][b])
        avg_max = math.inf if averages[1] is None else float(averages[1][b])
        bend1, bending = float(limits.max_bend1[b]), float(limits.max_bending[b])
        if _uniform(low) and _uniform(high) and _uniform(move):
            beams.append(ActuatorLimits(
                minimum=float(low[0]), maximum=float(high[0]), max_move=float(move[0]),
                max_bend1=bend1, max_bending=bending, average_min=avg_min, average_max=avg_max))
            continue
        if not all(math.isinf(v) for v in (bend1, bending, avg_min, avg_max)):
            raise ValueError(f'beam {b + 1}: per-zone ranges or moves together with bend or '
                             'average limits are not simulated (the plant would not enforce '
                             'them); give one range and move for the whole beam')
        beams.append(ZoneLimits(lower=low, upper=high, max_move=move, sizes=(stop - start,),
                                max_bend1=(math.inf,), max_bending=(math.inf,)))
    return tuple(beams)


class PlantLimits:
    """
    The limits of every beam of a machine, applied to the stacked actuator vector.

    Parameters
    ----------
    beams : sequence of ActuatorLimits or ZoneLimits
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
        ranges = [(limit.minimum, limit.maximum) if isinstance(limit, ActuatorLimits)
                  else (limit.lower, limit.upper) for limit in self.beams]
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
        return setpoint_bound(ActuatorLimits(minimum=float(np.min(self.lower[part])),
                                             maximum=float(np.max(self.upper[part]))))

    def apply(self, requested: np.ndarray, previous: np.ndarray,
              held: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the realized positions: each beam's request inside its limits."""
        if len(self.beams) == 1 and isinstance(self.beams[0], ActuatorLimits):
            return self.beams[0].apply(requested, previous, held)
        out = []
        for limit, part in zip(self.beams, self.slices):
            mask = None if held is None else held[part]
            if isinstance(limit, ActuatorLimits):
                out.append(limit.apply(requested[part], previous[part], mask))
            else:
                out.append(np.clip(requested[part], *limit.box(previous[part], mask)))
        return np.concatenate(out)
