"""
Uncertainty and performance weights of the robust design, seed eq. (5), (46)-(48).

Every weight here is a first-order lead-lag, written in SI seconds (s in rad/s)::

    w(s) = (hf_gain * T s + dc_gain) / (T s + 1)

so that w(0) = ``dc_gain`` and w(j inf) = ``hf_gain``. The paper works in minutes; in seconds
(``paper_machine_model.md``, 'Weights'):

- input and output uncertainty, eq. (46): w_I(s) = w_O(s) = 0.1 (600 s + 1) / (60 s + 1),
  i.e. dc_gain 0.1 (10 % steady-state error), hf_gain 1.0 (100 % dynamic error), T = 60 s
  (the paper's 0.1 (10 s + 1)/(s + 1) with s in 1/min);
- performance, eq. (47)-(48): w_P(s) = 0.5 (tau_p s + 1) / (tau_p s + 0.002) with tau_p = 300 s
  (5 min): hf_gain b = 0.5 (disturbance amplification below 1/b = 2 at every frequency),
  dc_gain b / 0.002 = 250 (steady-state error below 0.4 %), T = tau_p / 0.002 = 150,000 s.

The flat parameter names accepted by :meth:`Weights.from_dict` (all optional, paper defaults):

==========================  =======  ===================================================
key                         default  meaning
==========================  =======  ===================================================
``w_io_gain``               0.1      steady-state gain of w_I and w_O (relative error)
``w_io_high_gain``          1.0      high-frequency gain of w_I and w_O
``w_io_time_constant_s``    60.0     denominator time constant of w_I and w_O (s)
``w_i_gain`` ...            --       the same three keys with ``w_i_`` or ``w_o_`` set
                                     w_I or w_O alone and override ``w_io_*``
``w_p_gain``                0.5      b: high-frequency gain of w_P, eq. (5)
``tau_p_s`` (``tau_p``)     300.0    desired closed-loop time constant tau_p (s), eq. (48)
``w_p_steady_state_error``  0.004    1 / w_P(0): the allowed steady-state error fraction
==========================  =======  ===================================================
"""

from dataclasses import astuple, dataclass, field
import math
from typing import Any, Dict, Mapping, Tuple

import numpy as np

__all__ = ['LeadLagWeight', 'Weights', 'performance_weight']

_IO_SUFFIXES = ('gain', 'high_gain', 'time_constant_s')


@dataclass(frozen=True)
class LeadLagWeight:
    """
    A first-order weight w(s) = (hf_gain T s + dc_gain) / (T s + 1), s in rad/s.

    Attributes
    ----------
    dc_gain : float
        w(0), dimensionless, > 0.
    hf_gain : float
        w(j inf), dimensionless, >= 0.
    time_constant_s : float
        T in seconds, > 0.

    """

    dc_gain: float
    hf_gain: float
    time_constant_s: float

    def __post_init__(self) -> None:
        """Check that the weight is stable, finite and positive at DC."""
        for name in ('dc_gain', 'hf_gain', 'time_constant_s'):
            value = getattr(self, name)
            try:
                number = float(value)
            except (TypeError, ValueError) as err:
                raise ValueError(f'weight {name} must be a number, got {value!r}') from err
            if not math.isfinite(number):
                raise ValueError(f'weight {name} must be finite, got {value!r}')
            object.__setattr__(self, name, number)
        if self.dc_gain <= 0 or self.hf_gain < 0 or self.time_constant_s <= 0:
            raise ValueError(f'weight needs dc_gain > 0, hf_gain >= 0 and time_constant_s > 0, '
                             f'got {self.dc_gain}, {self.hf_gain}, {self.time_constant_s}')

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Return w(s) at complex s (rad/s), vectorized, same shape as ``s``."""
        s = np.asarray(s, dtype=complex)
        tc = self.time_constant_s
        return (self.hf_gain * tc * s + self.dc_gain) / (tc * s + 1.0)

    def num_den(self) -> Tuple[Tuple[float, float], Tuple[float, float]]:
        """Return (num, den) polynomial coefficients in s, highest power first."""
        tc = self.time_constant_s
        return (self.hf_gain * tc, self.dc_gain), (tc, 1.0)


def performance_weight(gain: float = 0.5, tau_p_s: float = 300.0,
                       steady_state_error: float = 0.004) -> LeadLagWeight:
    """
    Return w_P(s) = b (tau_p s + 1) / (tau_p s + b e_ss) of eq. (47) in seconds.

    Parameters
    ----------
    gain : float
        b of eq. (5): the high-frequency gain (the sensitivity stays below 1/b).
    tau_p_s : float
        Desired closed-loop time constant tau_p in seconds (paper: 5 min = 300 s).
    steady_state_error : float
        e_ss = 1 / w_P(0); the paper's 0.002 / 0.5 = 0.004.

    Returns
    -------
    LeadLagWeight
        dc_gain 1/e_ss, hf_gain b, time constant tau_p / (b e_ss) seconds.

    """
    if not (gain > 0 and tau_p_s > 0 and steady_state_error > 0):
        raise ValueError(f'w_P needs gain, tau_p_s and steady_state_error > 0, got '
                         f'{gain}, {tau_p_s}, {steady_state_error}')
    denominator_constant = gain * steady_state_error  # the paper's 0.002
    return LeadLagWeight(dc_gain=1.0 / steady_state_error, hf_gain=float(gain),
                         time_constant_s=tau_p_s / denominator_constant)


def _paper_io_weight() -> LeadLagWeight:
    return LeadLagWeight(dc_gain=0.1, hf_gain=1.0, time_constant_s=60.0)


@dataclass(frozen=True)
class Weights:
    """
    The three scalar weights of the SISO robust-performance problem (45), (49).

    Attributes
    ----------
    w_i, w_o : LeadLagWeight
        Multiplicative input and output uncertainty weights, eq. (46).
    w_p_gain : float
        b of eq. (5) and (47).
    tau_p_s : float
        tau_p of eq. (48), seconds.
    w_p_steady_state_error : float
        1 / w_P(0).

    """

    w_i: LeadLagWeight = field(default_factory=_paper_io_weight)
    w_o: LeadLagWeight = field(default_factory=_paper_io_weight)
    w_p_gain: float = 0.5
    tau_p_s: float = 300.0
    w_p_steady_state_error: float = 0.004

    def __post_init__(self) -> None:
        """Check the performance parameters by building w_P once."""
        performance_weight(self.w_p_gain, self.tau_p_s, self.w_p_steady_state_error)

    @property
    def w_p(self) -> LeadLagWeight:
        """Return the performance weight w_P of eq. (47)."""
        return performance_weight(self.w_p_gain, self.tau_p_s, self.w_p_steady_state_error)

    def evaluate(self, s: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (w_I(s), w_O(s), w_P(s)) at complex s in rad/s, vectorized."""
        return self.w_i(s), self.w_o(s), self.w_p(s)

    def to_dict(self) -> Dict[str, float]:
        """Return the flat parameter dict (JSON-serializable) that :meth:`from_dict` reads."""
        out: Dict[str, float] = {}
        for prefix, weight in (('w_i', self.w_i), ('w_o', self.w_o)):
            out.update({f'{prefix}_{s}': v for s, v in zip(_IO_SUFFIXES, astuple(weight))})
        out.update(w_p_gain=self.w_p_gain, tau_p_s=self.tau_p_s,
                   w_p_steady_state_error=self.w_p_steady_state_error)
        return out

    @classmethod
    def from_dict(cls, params: Mapping[str, Any]) -> 'Weights':
        """
        Build weights from flat parameters (see the module docstring for the keys).

        Parameters
        ----------
        params : mapping
            Any subset of the documented keys; missing keys take the paper's values.

        Raises
        ------
        ValueError
            On an unknown key or a value that does not make a stable, positive weight.

        """
        params = dict(params or {})
        known = {f'{p}_{s}' for p in ('w_io', 'w_i', 'w_o') for s in _IO_SUFFIXES}
        known |= {'w_p_gain', 'tau_p_s', 'tau_p', 'w_p_steady_state_error'}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ValueError(f'unknown weight parameter(s) {unknown}; known: {sorted(known)}')
        if 'tau_p' in params and 'tau_p_s' in params:
            raise ValueError('give tau_p or tau_p_s, not both (both are seconds)')
        try:
            numbers = {k: float(v) for k, v in params.items()}
        except (TypeError, ValueError) as err:
            raise ValueError(f'weight parameters must be numbers: {err}') from err
        defaults = dict(zip(_IO_SUFFIXES, astuple(_paper_io_weight())))

        def io_weight(prefix: str) -> LeadLagWeight:
            values = {s: numbers.get(f'{prefix}_{s}', numbers.get(f'w_io_{s}', defaults[s]))
                      for s in _IO_SUFFIXES}
            return LeadLagWeight(values['gain'], values['high_gain'], values['time_constant_s'])

        return cls(w_i=io_weight('w_i'), w_o=io_weight('w_o'),
                   w_p_gain=numbers.get('w_p_gain', cls.w_p_gain),
                   tau_p_s=numbers.get('tau_p_s', numbers.get('tau_p', cls.tau_p_s)),
                   w_p_steady_state_error=numbers.get('w_p_steady_state_error',
                                                      cls.w_p_steady_state_error))
