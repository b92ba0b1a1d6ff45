"""
The sampled first-order-plus-dead-time response: one modified z-transform, one delay line.

p(s) = exp(-theta s) / (tau s + 1) (seed eq. 28) driven through a zero-order hold at the
sample time T, with theta = (D + f) T, D whole and 0 <= f < 1, is exactly (modified
z-transform)

    x[k+1] = a x[k] + b0 u[k-D] + b1 u[k-D-1],
    a = exp(-T / tau),  b0 = 1 - a^(1-f),  b1 = a^(1-f) - a,

so that b0 + b1 = 1 - a (unit steady-state gain); with f = 0 it is x[k+1] = a x[k] + (1 - a)
u[k-D]. A unit step applied at k first shows at k + D + 1, then as c_i = 1 - a^(i - f) at
k + D + i (i >= 1). :class:`SampledFopdt` holds these numbers, :class:`DelayLine` runs the
recursion on vectors (one channel per entry, the MPC's actuators or the monitor's modes).
Nothing here imports rclpy.
"""

from collections import deque
from dataclasses import dataclass
import math
from typing import Deque

import numpy as np

__all__ = ['DelayLine', 'SampledFopdt']

#: Dead times within this fraction of a sample of a whole number count as whole.
_WHOLE = 1e-9


@dataclass(frozen=True)
class SampledFopdt:
    """
    The exact zero-order-hold sampling of exp(-theta s) / (tau s + 1) (modified z-transform).

    Attributes
    ----------
    pole : float
        a = exp(-T / tau), 0 <= a < 1.
    delay : int
        D, the whole samples of the dead time.
    fraction : float
        f, the rest of the dead time in samples, 0 <= f < 1.

    """

    pole: float
    delay: int
    fraction: float = 0.0

    @classmethod
    def from_continuous(cls, theta_s: float, tau_s: float,
                        sample_time_s: float) -> 'SampledFopdt':
        """
        Return the sampling of dead time ``theta_s`` and time constant ``tau_s`` (s) at T.

        Raises
        ------
        ValueError
            For theta < 0, tau <= 0, T <= 0 or a value that is not finite.

        """
        values = (theta_s, tau_s, sample_time_s)
        if not all(math.isfinite(v) for v in values) or theta_s < 0 or tau_s <= 0 \
                or sample_time_s <= 0:
            raise ValueError(f'FOPDT needs theta >= 0, tau > 0, T > 0 (s), got theta '
                             f'{theta_s:g}, tau {tau_s:g}, T {sample_time_s:g}')
        ratio = theta_s / sample_time_s
        whole = math.floor(ratio + _WHOLE * max(1.0, ratio))
        fraction = max(ratio - whole, 0.0)
        return cls(math.exp(-sample_time_s / tau_s), int(whole),
                   0.0 if fraction < _WHOLE else fraction)

    @property
    def b0(self) -> float:
        """Return the weight of u[k-D]: 1 - a^(1-f)."""
        return float(1.0 - self.pole ** (1.0 - self.fraction))

    @property
    def b1(self) -> float:
        """Return the weight of u[k-D-1]: a^(1-f) - a (0 for a whole dead time)."""
        return float(self.pole ** (1.0 - self.fraction) - self.pole)

    def step_response(self, samples: int) -> np.ndarray:
        """Return c_i = 1 - a^(i - f), i = 1 .. samples: a unit step's response after D."""
        return np.asarray(1.0 - self.pole ** (np.arange(1, samples + 1) - self.fraction))

    def response(self, signals: np.ndarray) -> np.ndarray:
        """
        Return x[k] driven by ``signals`` (N, q) from rest (x[0] = 0, u[k < 0] = 0).

        Row k of ``signals`` is u[k], held over [t_k, t_k+1); columns are channels.
        """
        from scipy import signal  # only the batch filter needs scipy
        numerator = np.zeros(self.delay + 3)
        numerator[self.delay + 1] = self.b0
        numerator[self.delay + 2] = self.b1
        return np.asarray(signal.lfilter(numerator, [1.0, -self.pole],
                                         np.asarray(signals, dtype=float), axis=0))


class DelayLine:
    """
    The recursion of a :class:`SampledFopdt` on a vector of channels, started settled.

    Parameters
    ----------
    dynamics : SampledFopdt
        a, b0, b1 and D.
    settled : numpy.ndarray
        The input the channels have been at for ever (the state starts there).

    """

    def __init__(self, dynamics: SampledFopdt, settled: np.ndarray) -> None:
        self.dynamics = dynamics
        settled = np.array(settled, dtype=float)
        self._state = settled.copy()
        # u[k-D-1] .. u[k-1]: the inputs still to act (b1 needs the one before u[k-D]).
        self._inputs: Deque[np.ndarray] = deque([settled] * (dynamics.delay + 1))

    @property
    def state(self) -> np.ndarray:
        """Return x[k] (a copy)."""
        return self._state.copy()

    def advance(self, applied: np.ndarray) -> np.ndarray:
        """Take u[k], the input held over this sample; return x[k+1]."""
        dyn = self.dynamics
        self._inputs.append(np.array(applied, dtype=float))
        older = self._inputs.popleft()
        self._state = dyn.pole * self._state + dyn.b0 * self._inputs[0] + dyn.b1 * older
        return self._state.copy()

    def free_response(self, horizon: int) -> np.ndarray:
        """
        Return x[k+D+i], i = 1 .. horizon, with every input from u[k] on zero (horizon, n).

        The known inputs u[k-D-1] .. u[k-1] bring the state to x[k+D+1]; from there it decays
        as a^(i-1). A step u held from k adds c_i u (:meth:`SampledFopdt.step_response`).
        """
        dyn = self.dynamics
        inputs = list(self._inputs) + [np.zeros_like(self._state)]
        x = self._state
        for older, newer in zip(inputs[:-1], inputs[1:]):
            x = dyn.pole * x + dyn.b0 * newer + dyn.b1 * older
        decay = dyn.pole ** np.arange(horizon)
        return np.asarray(decay[:, None] * x[None, :])
