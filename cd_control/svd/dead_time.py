"""
The dead-time compensation a controller applies: whole-sample delays per beam and bin.

:func:`cd_core.compensation.dynamics_compensation` gives, for a model whose pairs differ in dead
time, a delay of k_b samples per beam and k_m per measurement such that every acting pair,
seen from the controller's command c to the profile it acts on, is p_0(s) =
exp(-theta_0 s) / (tau s + 1), theta_0 = theta_mb + (k_m + k_b) T. The controller is designed
for p_0(s) G and runs as if it controlled that plant:

- it acts on y_c[k] = y_m[k - k_m] per measurement (the profile delayed k_m samples), and
- it publishes u_b[k] = c_b[k - k_b] per beam (its commands delayed k_b samples).

:class:`DelayLine` is one such delay of a stacked vector, a ring buffer of k samples per block
(O(size) per sample, nothing allocated but the output); :class:`DeadTimeCompensation` is the
pair of them a controller needs. A model whose pairs share their dynamics gets zero delays and
both lines pass their input through unchanged.

svd_controller and mpc_controller apply it (the MPC's own handling of the positions and of
disabling is in :mod:`cd_control.nodes.mpc_controller`). What the delays mean for the rest of
the SVD controller:

- Limits and projection: every limit of :class:`cd_core.limits.ActuatorLimits` is per zone
  or per beam (range, move, held zones, bends and average inside a beam). The controller
  projects its own command c onto them against its own previous command, so every published
  vector of beam b is a feasible command of that beam, and the move between two consecutive
  published vectors is the move between two consecutive commands: the limits hold for what
  goes out, unchanged by the delay.
- Anti-windup: the mode states are corrected by the realized command c (after the limits),
  the controller's own state; the delay line is outside that loop.
- ``actuator_positions``: they answer the published vectors, k_b samples behind the newest
  command, so the node compares them with the recently published vectors, never with c.
- Bumpless start and re-anchoring: at start, and whenever the positions match none of the
  recent published vectors (a plant reset, the actuators moved by hand), the controller
  anchors on the positions and the beam line is filled with them: the next k_b published
  vectors are the positions, the controller's own past commands as if it had held there (and
  one more: the first command after an anchor is the anchor, output coming first). The
  profile line is filled with the first profile (the sheet as if it had been so for k_m
  samples) and is never refilled: its content is true past profiles.
- Retunes, a new design, an overflowed sample undone: the controller re-anchors on its own
  command; the commands in flight still go out (the line is kept).
- Zones off control hold their command; they reach the published vector k_b samples later.
  A zone found stuck is anchored where it really is, in the command and in its line at once
  (:meth:`DelayLine.fill_where`), so no stale command of it goes out.
- A hold of the controller (too many missing lanes, a QP not solved) repeats its last
  command, which still travels through the line: the commands in flight go out. Disabled or
  inactive, the node instead republishes the last published vector and the line does not
  advance (the actuators hold at once); enabling anchors on the positions, refilling it.
- The stale watchdog republishes the last published vector.

Nothing here imports rclpy. Samples of the controller's period throughout.
"""

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

from cd_core.compensation import dynamics_compensation, DynamicsCompensation
from cd_core.model import CdModel
import numpy as np

__all__ = ['DeadTimeCompensation', 'DelayLine']


class DelayLine:
    """
    Whole-sample delays of the blocks of a stacked vector: out_j[k] = in_j[k - k_block(j)].

    Parameters
    ----------
    sizes : sequence of int
        The block sizes (zones per beam, or bins per measurement), in stacked order.
    delays : sequence of int
        The delay of each block, samples (>= 0).

    Raises
    ------
    ValueError
        For negative delays or sizes that do not match the delays.

    """

    def __init__(self, sizes: Sequence[int], delays: Sequence[int]) -> None:
        if len(sizes) != len(delays) or any(int(k) < 0 for k in delays):
            raise ValueError(f'{len(sizes)} blocks and delays {list(delays)}: one delay >= 0 '
                             'per block')
        self.sizes = tuple(int(s) for s in sizes)
        self.delays = tuple(int(k) for k in delays)
        ends = np.cumsum((0,) + self.sizes)
        #: (slice, ring (k, size), index of the oldest entry) of every delayed block.
        self._rings: List[Tuple[slice, np.ndarray]] = [
            (slice(int(a), int(b)), np.zeros((k, int(b - a))))
            for a, b, k in zip(ends[:-1], ends[1:], self.delays) if k > 0]
        self._heads = [0] * len(self._rings)
        self.size = int(ends[-1])
        self.last: Optional[np.ndarray] = None  # the last output (or what it was filled with)

    @property
    def is_identity(self) -> bool:
        """Return True when no block is delayed (the line passes its input through)."""
        return not self._rings

    @property
    def filled(self) -> bool:
        """Return whether the line holds values (:meth:`fill` or a first :meth:`push`)."""
        return self.last is not None

    def _checked(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        if values.shape != (self.size,):
            raise ValueError(f'{values.size} values for a delay line of {self.size}')
        return values

    def fill(self, values: np.ndarray) -> None:
        """Fill every delayed entry with ``values`` (size,): the next outputs are them."""
        values = self._checked(values)
        for part, ring in self._rings:
            ring[:] = values[part]
        self.last = values.copy()

    def fill_where(self, mask: np.ndarray, values: np.ndarray) -> None:
        """Fill the entries of the zones in ``mask`` (size,) with ``values``, in the output too."""
        values, mask = self._checked(values), np.asarray(mask, dtype=bool)
        if not self.filled:
            self.fill(values)
            return
        for part, ring in self._rings:
            ring[:, mask[part]] = values[part][mask[part]]
        self.last = np.where(mask, values, self.last)

    def push(self, values: np.ndarray) -> np.ndarray:
        """
        Return the output of one sample: each block's input of k samples ago.

        A line not filled yet is filled with ``values`` first (a bumpless start). The input is
        not kept (its delayed blocks are copied), the output is a new array; a line that
        delays nothing returns its input itself (no copy per sample).
        """
        values = self._checked(values)
        if not self._rings:
            self.last = values
            return values
        if not self.filled:
            self.fill(values)
        out = values.copy()
        for i, (part, ring) in enumerate(self._rings):
            head = self._heads[i]
            out[part] = ring[head]
            ring[head] = values[part]
            self._heads[i] = (head + 1) % ring.shape[0]
        self.last = out
        return out


@dataclass(frozen=True, eq=False)
class DeadTimeCompensation:
    """
    The delays a controller of a model applies: its profile per measurement, commands per beam.

    Attributes
    ----------
    dynamics : DynamicsCompensation
        p_0(s) (``theta_s``, ``tau_s``) and the delays, samples.
    beam_names, measurement_names : tuple of str
        The model's beams and measurements, in stacked order.
    commands : DelayLine
        The delay of the published commands (zones of the beams stacked).
    profiles : DelayLine
        The delay of the profile the controller acts on (bins of the measurements stacked).

    """

    dynamics: DynamicsCompensation
    beam_names: Tuple[str, ...]
    measurement_names: Tuple[str, ...]
    commands: DelayLine
    profiles: DelayLine

    @classmethod
    def of(cls, model: CdModel, sample_time_s: float) -> 'DeadTimeCompensation':
        """
        Return the compensation of ``model`` at T (1 x 1 or shared dynamics: no delays).

        Raises
        ------
        cd_core.model.ModelError
            When no whole-sample delays give the pairs one p(s), with the reason.

        """
        dynamics = dynamics_compensation(model, sample_time_s)
        return cls(dynamics, tuple(b.name for b in model.beams),
                   tuple(m.name for m in model.measurements),
                   DelayLine([b.n_zones for b in model.beams], dynamics.beam_delay_samples),
                   DelayLine([m.n_bins for m in model.measurements],
                             dynamics.measurement_delay_samples))

    @property
    def is_identity(self) -> bool:
        """Return True when nothing is delayed."""
        return self.dynamics.is_identity

    @property
    def delays(self) -> Tuple[Tuple[int, ...], Tuple[int, ...]]:
        """Return (k_b per beam, k_m per measurement), samples."""
        return self.dynamics.beam_delay_samples, self.dynamics.measurement_delay_samples

    def summary(self) -> Dict[str, object]:
        """Return the delays as the status reports them (names to samples, seconds)."""
        d = self.dynamics
        return {'theta_s': d.theta_s, 'tau_s': d.tau_s,
                'beam_delay_samples': dict(zip(self.beam_names, d.beam_delay_samples)),
                'measurement_delay_samples': dict(zip(self.measurement_names,
                                                      d.measurement_delay_samples)),
                'added_delay_s': dict(d.added_delay_s)}

    def describe(self, beams: Sequence[int], measurements: Sequence[int]) -> str:
        """Return delays (samples) as a message names them: ``beam blade 2, ...``."""
        parts = [f'beam {n} {k}' for n, k in zip(self.beam_names, beams)]
        parts += [f'measurement {n} {k}' for n, k in zip(self.measurement_names, measurements)]
        return ', '.join(parts)

    def refusal(self, beams: Optional[Sequence[float]], measurements: Optional[Sequence[float]],
                theta_s: Optional[float], tau_s: Optional[float]) -> Optional[str]:
        """
        Return why a design of these delays and p(s) does not fit this compensation (or None).

        Delays absent (None) are zero, unless only p(s) is known: a design that states no
        delays but was made for p_0(s) (its theta and tau) is the design of this loop.
        """
        own_b, own_m = self.delays
        if beams is None and measurements is None:
            if theta_s is None or self.is_identity or (
                    np.isclose(theta_s, self.dynamics.theta_s, rtol=1e-9, atol=1e-9)
                    and (tau_s is None or np.isclose(tau_s, self.dynamics.tau_s, rtol=1e-9))):
                return None
            return (f'design was made for p(s) with theta {theta_s:g} s, tau {tau_s} s and no '
                    'dead-time compensation; the controller applies '
                    f'{self.describe(own_b, own_m)} samples, p_0(s) with theta '
                    f'{self.dynamics.theta_s:g} s, tau {self.dynamics.tau_s:g} s')
        zeros_b, zeros_m = (0,) * len(own_b), (0,) * len(own_m)
        given_b = tuple(int(round(k)) for k in (zeros_b if beams is None else beams))
        given_m = tuple(int(round(k)) for k in (zeros_m if measurements is None else measurements))
        if (given_b, given_m) == (own_b, own_m):
            return None
        if len(given_b) != len(own_b) or len(given_m) != len(own_m):
            return (f'design delays for {len(given_b)} beams and {len(given_m)} measurements; '
                    f'the model has {len(own_b)} and {len(own_m)}')
        return (f'design delays ({self.describe(given_b, given_m)} samples) differ from the '
                f'ones the controller applies ({self.describe(own_b, own_m)} samples, '
                f'T = {self.dynamics.sample_time_s:g} s)')
