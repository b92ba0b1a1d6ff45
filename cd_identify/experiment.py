"""
Bump-test plans: which actuators move, by how much, when; checked against the limits.

A plan is a sequence of actuator offsets from the starting positions, one row per sample:
offsets[k] = sum over groups g of signals[k, g] on the actuators of group g. Modes:

- ``single``: one actuator, a step of ``amplitude`` held ``duration`` samples, then back;
- ``spaced``: actuators ``spacing`` apart bumped at once (their responses must not overlap:
  ``spacing`` actuator pitches beyond twice the response's reach); ``sequence`` > 1 repeats the
  bump with the comb shifted, one after the other, so that more actuators are covered;
- ``prbs``: ``spacing`` interleaved combs (every actuator in one), each with its own
  pseudo-random binary sequence of +/- ``amplitude`` and bit length ``bit_samples``, all at once;
- ``dither``: as ``prbs``, to be added on top of a running controller's setpoints.

Every plan starts with ``pre`` samples at rest and ends with ``settle`` samples back at the
start, so the actuators return to where they were. :func:`check_limits` refuses a plan that
would leave the actuator range or break the move and bending limits. Nothing here imports rclpy.
"""

from dataclasses import dataclass
from typing import Any, List, Mapping, Sequence

from cd_core.limits import ActuatorLimits, bending
from cd_identify.data import Excitation, IdentifyError
import numpy as np

__all__ = ['BumpPlan', 'ExperimentError', 'MODES', 'check_limits', 'make_plan',
           'one_after_another', 'recorded_dither', 'side_by_side']

MODES = ('single', 'spaced', 'prbs', 'dither')


class ExperimentError(ValueError):
    """A bump test that cannot be run as asked, with the reason."""


@dataclass(frozen=True)
class BumpPlan:
    """
    The offsets of a bump test.

    Attributes
    ----------
    mode : str
        One of :data:`MODES`.
    groups : list of numpy.ndarray
        Actuator indices of each group.
    signals : numpy.ndarray
        Offset of each group per sample, shape (K, q), in actuator units.
    n_actuators : int
        n.

    """

    mode: str
    groups: List[np.ndarray]
    signals: np.ndarray
    n_actuators: int

    @property
    def n_samples(self) -> int:
        """Return K, the samples of the plan."""
        return self.signals.shape[0]

    def offsets(self, k: int) -> np.ndarray:
        """Return the actuator offsets of sample k, shape (n,); zero after the plan."""
        out = np.zeros(self.n_actuators)
        if 0 <= k < self.n_samples:
            for g, group in enumerate(self.groups):
                out[group] = self.signals[k, g]
        return out

    def describe(self) -> dict:
        """Return the plan as JSON-ready data (recorded beside the experiment)."""
        out = {'mode': self.mode, 'n_samples': self.n_samples,
               'groups': [g.tolist() for g in self.groups],
               'amplitude': float(np.max(np.abs(self.signals))) if self.signals.size else 0.0}
        if self.mode == 'dither':  # identify separates the dither from the controller's moves
            out['signals'] = self.signals.tolist()
        return out


def _comb(n: int, first: int, spacing: int) -> np.ndarray:
    return np.arange(first % spacing if first >= spacing else first, n, spacing)


def _prbs(rng: np.random.Generator, n_samples: int, bit_samples: int) -> np.ndarray:
    bits = rng.choice([-1.0, 1.0], size=-(-n_samples // bit_samples))
    return np.repeat(bits, bit_samples)[:n_samples]


def make_plan(mode: str, n_actuators: int, amplitude: float, duration: int, pre: int = 3,
              settle: int = 20, first: int = 0, spacing: int = 16, sequence: int = 1,
              bit_samples: int = 3, seed: int = 0) -> BumpPlan:
    """
    Return the plan of a bump test (see the module docstring; durations in samples).

    Raises
    ------
    ExperimentError
        For an unknown mode, a zero or non-finite amplitude, or sizes that select no actuator.

    """
    if mode not in MODES:
        raise ExperimentError(f"bump mode '{mode}' is not one of {', '.join(MODES)}")
    if not (np.isfinite(amplitude) and amplitude != 0.0):
        raise ExperimentError(f'bump amplitude must be finite and non-zero, got {amplitude}')
    if duration < 1 or pre < 0 or settle < 0 or spacing < 1 or sequence < 1 or bit_samples < 1:
        raise ExperimentError('duration, spacing, sequence and bit length must be >= 1, pre '
                              'and settle >= 0 (samples)')
    if not 0 <= first < n_actuators:
        raise ExperimentError(f'first actuator {first} is not one of 0..{n_actuators - 1}')
    if mode == 'single':
        groups = [np.array([first])]
    elif mode == 'spaced':
        shift = max(spacing // sequence, 1)
        groups = [np.arange(first + s * shift, n_actuators, spacing) for s in range(sequence)]
        groups = [g for g in groups if g.size]
    else:
        groups = [np.arange(g, n_actuators, spacing) for g in range(min(spacing, n_actuators))]
    if mode in ('single', 'spaced'):
        slot = duration + settle
        signals = np.zeros((pre + slot * len(groups), len(groups)))
        for g in range(len(groups)):
            signals[pre + g * slot:pre + g * slot + duration, g] = amplitude
    else:
        rng = np.random.default_rng(seed)
        signals = np.zeros((pre + duration + settle, len(groups)))
        for g in range(len(groups)):
            signals[pre:pre + duration, g] = amplitude * _prbs(rng, duration, bit_samples)
    return BumpPlan(mode, groups, signals, n_actuators)


def _beams_plan(plans: Sequence[BumpPlan], steps: Sequence[int]) -> BumpPlan:
    """Return the plans on their beams' zones stacked in order, plan i from sample steps[i]."""
    starts = np.cumsum([0] + [p.n_actuators for p in plans])
    groups = [g + starts[i] for i, p in enumerate(plans) for g in p.groups]
    signals = np.zeros((max(s + p.n_samples for s, p in zip(steps, plans)), len(groups)))
    column = 0
    for step, p in zip(steps, plans):
        signals[step:step + p.n_samples, column:column + len(p.groups)] = p.signals
        column += len(p.groups)
    return BumpPlan(plans[0].mode, groups, signals, int(starts[-1]))


def one_after_another(plans: Sequence[BumpPlan]) -> BumpPlan:
    """
    Return the plans of several beams run one after the other, on their zones side by side.

    The zones of plan i are numbered after those of plans 0..i-1 (the beams' setpoints
    concatenated in order); plan i starts when plan i-1 has ended, so one beam moves at a time.
    """
    return _beams_plan(plans, np.cumsum([0] + [p.n_samples for p in plans[:-1]]).tolist())


def side_by_side(plans: Sequence[BumpPlan]) -> BumpPlan:
    """Return the plans of several beams run at the same time (zones numbered as above)."""
    return _beams_plan(plans, [0] * len(plans))


def check_limits(plan: BumpPlan, start: np.ndarray, limits: ActuatorLimits,
                 samples: Sequence[int] = ()) -> None:
    """
    Refuse a plan whose setpoints start + offsets leave what the actuators may do.

    Checked at every sample (or the ``samples`` given): the range, the move from the previous
    sample and the bending (second difference) limit.

    Raises
    ------
    ExperimentError
        Naming the first sample and actuator that would break a limit.

    """
    start = np.asarray(start, dtype=float)
    previous = start
    for k in samples or range(plan.n_samples + 1):
        target = start + plan.offsets(k)
        out = np.flatnonzero((target < limits.minimum) | (target > limits.maximum))
        if out.size:
            raise ExperimentError(f'sample {k}: actuator {out[0]} would go to {target[out[0]]:g},'
                                  f' outside [{limits.minimum:g}, {limits.maximum:g}]; lower '
                                  'the amplitude or move the actuators first')
        move = np.abs(target - previous)
        if np.max(move) > limits.max_move:
            j = int(np.argmax(move))
            raise ExperimentError(f'sample {k}: actuator {j} would move {move[j]:g} in one '
                                  f'sample, beyond max_move {limits.max_move:g}')
        bend = np.abs(bending(target)) if target.size >= 3 else np.zeros(0)
        if bend.size and np.max(bend) > limits.max_bending:
            raise ExperimentError(f'sample {k}: bending {np.max(bend):g} beyond max_bending '
                                  f'{limits.max_bending:g}; lower the amplitude')
        previous = target


def recorded_dither(record: Mapping[str, Any], n_samples: int,
                    zones: Sequence[int]) -> List[Excitation]:
    """
    Return the dither of a recorded closed-loop plan, per beam, on ``n_samples`` samples.

    ``record`` is the experiment record (``mode`` and ``plan`` with ``groups`` and
    ``signals``, as :meth:`BumpPlan.describe` writes them); ``zones`` the beams' zone counts in
    the order their zones are numbered (one beam: its count). Sample 0 of the plan answered the
    first recorded profile; past the plan's end the dither is 0. Each beam's groups are
    renumbered on its own zones.

    Raises
    ------
    IdentifyError
        When the record holds no dither or one that does not match its groups or the beams.

    """
    plan = record.get('plan')
    if record.get('mode') != 'dither' or not isinstance(plan, Mapping) or \
            'signals' not in plan:
        raise IdentifyError('the experiment record holds no dither plan (mode dither, plan '
                            'with signals)')
    try:
        signals = np.asarray(plan['signals'], dtype=float)
        groups = [np.asarray(g, dtype=int) for g in plan['groups']]
    except (KeyError, TypeError, ValueError) as err:
        raise IdentifyError(f'the experiment record holds an unreadable dither: {err}') from err
    if signals.ndim != 2 or signals.shape[1] != len(groups) or \
            any(g.ndim != 1 or g.size == 0 for g in groups):
        raise IdentifyError("the experiment record's dither signals do not match its groups")
    fitted = np.zeros((n_samples, signals.shape[1]))
    fitted[:min(n_samples, signals.shape[0])] = signals[:n_samples]
    starts = np.cumsum([0] + list(zones))
    beam_of = [int(np.searchsorted(starts, g.min(), side='right')) - 1 for g in groups]
    if any(b < 0 or g.max() >= starts[b + 1] for b, g in zip(beam_of, groups)
           if b < len(zones)) or any(b >= len(zones) for b in beam_of):
        raise IdentifyError(f"the experiment record's dither groups do not lie each on one "
                            f'beam of {list(zones)} zones')
    return [Excitation(fitted[:, [g for g, b in enumerate(beam_of) if b == i]],
                       [groups[g] - starts[i] for g, b in enumerate(beam_of) if b == i])
            for i in range(len(zones))]
