"""
Dead-time compensation of a multi-beam model to one p(s): whole-sample delays per beam and bin.

The per-mode design (seed eq. 25-31) needs the stacked plant to be p(s) G, one scalar dynamics
for every pair. On a real line the pairs differ mostly in dead time, and the dead time of a pair
is a transport delay: the beam's distance to the reel plus the measurement's (a scanner further
down the machine), so theta_mb = x_m + y_b. The controller can then make every pair look like the
slowest: it holds beam b's commands k_b samples and measurement m's profiles k_m samples before
using them, so that from command to the profile it uses every pair has the dead time

    theta_0 = theta_mb + (k_m + k_b) T   for every pair that acts (block != 0),

and the stacked loop the controller closes is exactly p_0(s) G with
p_0(s) = exp(-theta_0 s) / (tau s + 1). Whole samples of the command are exact in continuous
time (the hold commutes with a shift by T), so nothing is approximated; the price is that the
faster pairs are slowed down to the slowest one (``added_delay_s``).

Compensation is refused (ModelError with the reason) when the time constants of the acting
pairs differ (a delay line cannot equalise a lag), when the dead times are not a measurement
part plus a beam part, or when a delay is not a whole number of samples of T. A model whose
pairs already share their dynamics gets zero delays. Seconds throughout; no rclpy here.
"""

from dataclasses import dataclass
from typing import Dict, List, Tuple

from cd_core.model import CdModel, ModelError
import numpy as np

__all__ = ['DynamicsCompensation', 'dynamics_compensation']

#: Tolerance of the decomposition and of whole samples (fraction of a sample).
_SAMPLE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class DynamicsCompensation:
    """
    The delays that make every acting pair of a model look like p_0(s).

    Attributes
    ----------
    theta_s, tau_s : float
        Dead time and time constant of p_0(s), seconds.
    sample_time_s : float
        T, seconds.
    beam_delay_samples : tuple of int
        k_b per beam, in the model's beam order.
    measurement_delay_samples : tuple of int
        k_m per measurement, in the model's measurement order.
    added_delay_s : dict
        theta_0 - theta_mb per acting pair name (``measurement/beam``), seconds: the price.

    """

    theta_s: float
    tau_s: float
    sample_time_s: float
    beam_delay_samples: Tuple[int, ...]
    measurement_delay_samples: Tuple[int, ...]
    added_delay_s: Dict[str, float]

    @property
    def is_identity(self) -> bool:
        """Return True when no delay is needed (the pairs share their dynamics)."""
        return not any(self.beam_delay_samples) and not any(self.measurement_delay_samples)


def _common_tau(model: CdModel) -> float:
    active = [p for p in model.pairs if p.active] or list(model.pairs)
    taus = np.array([p.tau_s for p in active])
    if np.any(np.abs(taus - taus[0]) > 1e-9 * max(1.0, abs(taus[0]))):
        listed = ', '.join(f'{p.name}: tau {p.tau_s:g} s' for p in active)
        raise ModelError(f'the pairs have different time constants ({listed}); the dead-time '
                         'compensation delays whole samples and cannot equalise a lag')
    return float(taus[0])


def _split_dead_times(model: CdModel, tolerance_s: float
                      ) -> Tuple[Dict[str, float], Dict[str, float], List[List[str]]]:
    """Return x_m, y_b with theta_mb = x_m + y_b, and the connected groups of names."""
    active = [p for p in model.pairs if p.active]
    edges: Dict[str, List[Tuple[str, float]]] = {}
    for p in active:
        edges.setdefault('m:' + p.measurement, []).append(('b:' + p.beam, p.theta_s))
        edges.setdefault('b:' + p.beam, []).append(('m:' + p.measurement, p.theta_s))
    part: Dict[str, float] = {}
    groups: List[List[str]] = []
    for start in edges:
        if start in part:
            continue
        part[start], group, todo = 0.0, [start], [start]
        while todo:
            node = todo.pop()
            for other, theta in edges[node]:
                value = theta - part[node]
                if other not in part:
                    part[other] = value
                    group.append(other)
                    todo.append(other)
                elif abs(part[other] - value) > tolerance_s:
                    listed = ', '.join(f'{p.name}: {p.theta_s:g} s' for p in active)
                    raise ModelError(
                        f'the dead times ({listed}) are not a measurement part plus a beam '
                        'part (theta_mb = x_m + y_b), so no delays per beam and measurement '
                        'make them equal')
        groups.append(group)
    x = {k[2:]: v for k, v in part.items() if k.startswith('m:')}
    y = {k[2:]: v for k, v in part.items() if k.startswith('b:')}
    return x, y, groups


def _whole_samples(delay_s: float, what: str, period: float) -> int:
    samples = delay_s / period
    whole = int(round(samples))
    if abs(samples - whole) > _SAMPLE_TOLERANCE:
        raise ModelError(f'{what} needs a delay of {delay_s:g} s = {samples:g} samples of '
                         f'T = {period:g} s; the compensation delays whole samples (choose a '
                         f'sample time that divides {delay_s:g} s)')
    return whole


def dynamics_compensation(model: CdModel, sample_time_s: float) -> DynamicsCompensation:
    """
    Return the delays per beam and measurement that make every acting pair p_0(s).

    Parameters
    ----------
    model : CdModel
        Any model; a 1 x 1 model, or one whose pairs share (theta, tau), gets zero delays.
    sample_time_s : float
        T of the controller, seconds (> 0).

    Raises
    ------
    ModelError
        When the pairs cannot be compensated (module docstring), naming why.

    """
    period = float(sample_time_s)
    if not (np.isfinite(period) and period > 0):
        raise ModelError(f'the sample time must be a positive number of seconds, got {period}')
    active = [p for p in model.pairs if p.active]
    try:
        theta, tau = model.common_dynamics()
        return DynamicsCompensation(float(theta), float(tau), period, (0,) * len(model.beams),
                                    (0,) * len(model.measurements),
                                    {p.name: 0.0 for p in active})
    except ModelError:
        tau = _common_tau(model)  # the pairs differ: in their dead times only, or refused
    x, y, groups = _split_dead_times(model, _SAMPLE_TOLERANCE * period)
    spans = []
    for group in groups:
        xs = [x[k[2:]] for k in group if k.startswith('m:')]
        ys = [y[k[2:]] for k in group if k.startswith('b:')]
        spans.append((group, max(xs), max(ys)))
    theta0 = max(mx + my for _, mx, my in spans)
    beam_delay: Dict[str, float] = {}
    meas_delay: Dict[str, float] = {}
    for group, mx, my in spans:
        extra = theta0 - (mx + my)  # a group that is faster as a whole waits on its beams
        for k in group:
            if k.startswith('m:'):
                meas_delay[k[2:]] = mx - x[k[2:]]
            else:
                beam_delay[k[2:]] = my - y[k[2:]] + extra
    beams = tuple(_whole_samples(beam_delay.get(b.name, 0.0), f'beam {b.name}', period)
                  for b in model.beams)
    measurements = tuple(_whole_samples(meas_delay.get(m.name, 0.0), f'measurement {m.name}',
                                        period) for m in model.measurements)
    return DynamicsCompensation(float(theta0), tau, period, beams, measurements,
                                {p.name: float(theta0 - p.theta_s) for p in active})
