"""
The perturbed plant discretized in one piece.

The true plant is (I + w_O Delta_O) P_CD p(s) (I + w_I Delta_I) with p(s) = exp(-theta s) /
(tau s + 1). Discretizing the weighted perturbations apart from the plant (a zero-order hold of
w Delta, then chained with the held plant) is not exact: w Delta's output is not piecewise
constant, so the plant sees something else than the hold assumes (at T = 20 s and 1 rad/min the
separate filter's gain is 0.98 against 0.71 for the continuous w x Pade). Here every term of the
product is discretized whole, exactly for the held actuator signal:

- scalar Delta (``pade_delay``, ``neg_pade_delay``, ``scalar_dynamic``): the scalar factors
  commute with P_CD, so y = P_CD ZOH{(1 + w_O Delta_O)(1 + w_I Delta_I) p} u: one filter per
  actuator and one m x n product per sample, as for the nominal plant;
- constant matrices Delta_I, Delta_O (``full_block_random``)::

      y = P_CD f0(u) + Delta_O P_CD f_O(u) + P_CD Delta_I f_I(u) + Delta_O P_CD Delta_I f_IO(u),
      f0 = ZOH{p}, f_I = ZOH{w_I p}, f_O = ZOH{w_O p}, f_IO = ZOH{w_O w_I p}

  four m x n products per sample (three when w_I = w_O, as in the paper).

The dead time, a whole number of samples, is the delay line in front (z^-N ZOH{F} = ZOH{e^-Ns F}).
The filters run in actuator coordinates (n channels), so the cost stays that of the products.
"""

from dataclasses import dataclass
from typing import Any, List, Mapping, Optional, Tuple

from cd_core.fopdt import SampledFopdt
from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_plant_sim.perturbations import (pade3, PAPER_PERTURBATION_DELAY_S, random_unit_norm_matrix,
                                        UNCERTAINTIES)
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['PlantDynamics', 'PlantTerm', 'SIMULATOR_UNCERTAINTIES', 'StateSpace',
           'make_plant_dynamics', 'rational_ss', 'scalar_factor_ss']

#: A continuous SISO state-space system (A, B, C, D), s in rad/s.
StateSpace = Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
#: A rational function (num, den) in s, rad/s, highest power first.
Rational = Tuple[ArrayLike, ArrayLike]


def _same(first: Rational, second: Rational) -> bool:
    return all(np.array_equal(np.asarray(a, float), np.asarray(b, float))
               for a, b in zip(first, second))


def rational_ss(num: ArrayLike, den: ArrayLike) -> StateSpace:
    """Return a continuous realization of num(s)/den(s) (proper)."""
    from scipy import signal  # loaded by perturbed plants only (a nominal one needs no scipy)
    a, b, c, d = signal.tf2ss(num, den)
    return (np.atleast_2d(a), np.atleast_2d(b).reshape(-1, 1), np.atleast_2d(c).reshape(1, -1),
            np.atleast_2d(d))


def _series(first: StateSpace, second: StateSpace) -> StateSpace:
    """Return second(s) first(s): the input goes through ``first``, then ``second``."""
    a1, b1, c1, d1 = first
    a2, b2, c2, d2 = second
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.block([[a1, np.zeros((n1, n2))], [b2 @ c1, a2]])
    b = np.vstack([b1, b2 @ d1])
    c = np.hstack([d2 @ c1, c2])
    return a, b, c, d2 @ d1


def _one_plus(system: StateSpace) -> StateSpace:
    """Return 1 + system(s)."""
    a, b, c, d = system
    return a, b, c, d + 1.0


def scalar_factor_ss(weight: Rational, delta: Rational) -> StateSpace:
    """Return 1 + w(s) Delta(s) for (num, den) pairs of w and Delta."""
    return _one_plus(_series(rational_ss(*delta), rational_ss(*weight)))


@dataclass
class PlantTerm:
    """One term y += matrix @ filter(u) of the plant: an actuator-coordinate filter bank."""

    bank: SisoBank
    matrix: np.ndarray


class PlantDynamics:
    """
    The sampled plant without its dead time: y[k] = sum_j L_j f_j(u)[k] (module docstring).

    Parameters
    ----------
    terms : list of PlantTerm
        Each a bank over the n actuators and an (m, n) matrix.

    """

    def __init__(self, terms: List[PlantTerm],
                 deltas: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> None:
        if not terms:
            raise ValueError('a plant needs at least one term')
        if any(np.any(t.bank.d != 0.0) for t in terms):
            raise ValueError('the plant filters must be strictly proper (a held input acts '
                             'one sample later)')
        self.terms = terms
        #: (Delta_I, Delta_O) of a full-block perturbation, else None.
        self.deltas = deltas

    @classmethod
    def nominal(cls, matrix: np.ndarray, tau_s: float, sample_time_s: float) -> 'PlantDynamics':
        """Return P_CD ZOH{1 / (tau s + 1)}: x+ = a x + (1 - a) u, a = exp(-T / tau)."""
        n, lag = matrix.shape[1], SampledFopdt.from_continuous(0.0, tau_s, sample_time_s)
        bank = SisoBank(np.full((n, 1, 1), lag.pole), np.full((n, 1), lag.b0), np.ones((n, 1)),
                        np.zeros(n), sample_time_s)
        return cls([PlantTerm(bank, matrix)])

    @classmethod
    def scalar(cls, matrix: np.ndarray, tau_s: float, sample_time_s: float,
               input_factor: StateSpace, output_factor: StateSpace) -> 'PlantDynamics':
        """Return P_CD ZOH{output_factor input_factor p}: scalar perturbations, in one piece."""
        lag = rational_ss([1.0], [tau_s, 1.0])
        whole = _series(_series(input_factor, lag), output_factor)
        return cls([PlantTerm(SisoBank.replicate(whole, matrix.shape[1], sample_time_s), matrix)])

    @classmethod
    def full_block(cls, matrix: np.ndarray, tau_s: float, sample_time_s: float,
                   weight_input: Rational, weight_output: Rational, delta_input: np.ndarray,
                   delta_output: np.ndarray) -> 'PlantDynamics':
        """Return the plant of constant full-block Delta_I (n x n), Delta_O (m x m)."""
        lag = rational_ss([1.0], [tau_s, 1.0])
        w_i, w_o = rational_ss(*weight_input), rational_ss(*weight_output)

        def term(system: StateSpace, gain: np.ndarray) -> PlantTerm:
            return PlantTerm(SisoBank.replicate(system, matrix.shape[1], sample_time_s), gain)
        terms = [term(lag, matrix)]
        if _same(weight_input, weight_output):
            terms.append(term(_series(lag, w_i), delta_output @ matrix + matrix @ delta_input))
        else:
            terms += [term(_series(lag, w_i), matrix @ delta_input),
                      term(_series(lag, w_o), delta_output @ matrix)]
        terms.append(term(_series(_series(lag, w_i), w_o), delta_output @ matrix @ delta_input))
        return cls(terms, deltas=(delta_input, delta_output))

    def steady_state_gain(self) -> np.ndarray:
        """Return the plant's steady-state gain (m x n): sum_j L_j f_j(1) (no dead time)."""
        gain = np.zeros_like(self.terms[0].matrix)
        for term in self.terms:
            gain += term.bank.dc_gain()[0] * term.matrix
        return gain

    def output(self) -> np.ndarray:
        """Return y[k] from the current states (no feedthrough)."""
        zero = np.zeros(self.terms[0].bank.channels)
        out = self.terms[0].matrix @ self.terms[0].bank.output(zero)
        for term in self.terms[1:]:
            out += term.matrix @ term.bank.output(zero)
        return out

    def advance(self, delayed_input: np.ndarray) -> None:
        """Advance every filter by one sample with the (delayed) held actuator profile."""
        for term in self.terms:
            term.bank.advance(delayed_input)

    def reset(self) -> None:
        """Zero every state."""
        for term in self.terms:
            term.bank.reset()


#: The perturbations the simulator builds; ``scalar_dynamic`` takes Delta_I and Delta_O as
#: rational functions (``input``/``output``: {num, den} in s, rad/s) in ``params``.
SIMULATOR_UNCERTAINTIES = UNCERTAINTIES + ('scalar_dynamic',)


def _rational(params: Mapping[str, Any], key: str) -> Tuple[np.ndarray, np.ndarray]:
    spec = params.get(key, {'num': [0.0], 'den': [1.0]})
    try:
        num = np.asarray(spec['num'], dtype=float)
        den = np.asarray(spec['den'], dtype=float)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"scalar_dynamic needs '{key}': {{num: [...], den: [...]}}") from err
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den)) and den.size >= num.size
            and den.size >= 1 and den[0] != 0):
        raise ValueError(f'scalar_dynamic {key} must be a proper rational function')
    if np.any(np.real(np.roots(den)) >= 0) if den.size > 1 else False:
        raise ValueError(f'scalar_dynamic {key} must be stable (poles in the left half-plane)')
    return num, den


def make_plant_dynamics(name: str, params: Mapping[str, Any], matrix: np.ndarray, tau_s: float,
                        sample_time_s: float, rng: np.random.Generator,
                        weights: Optional[Weights] = None,
                        delay_s: float = PAPER_PERTURBATION_DELAY_S) -> PlantDynamics:
    """
    Return the plant dynamics of one of :data:`SIMULATOR_UNCERTAINTIES`, discretized exactly.

    ``weights`` (w_I at the input, w_O at the output) default to the paper's eq. (46). The
    random matrices of ``full_block_random`` are drawn from ``rng``, Delta_I (n x n) first.
    """
    if name not in SIMULATOR_UNCERTAINTIES:
        raise ValueError(f"uncertainty '{name}' is unknown; use one of "
                         f"{', '.join(SIMULATOR_UNCERTAINTIES)}")
    weights = Weights() if weights is None else weights
    w_i, w_o = weights.w_i.num_den(), weights.w_o.num_den()
    if name == 'none':
        return PlantDynamics.nominal(matrix, tau_s, sample_time_s)
    if name == 'full_block_random':
        n, m = matrix.shape[1], matrix.shape[0]
        delta_input = random_unit_norm_matrix(n, rng)
        delta_output = random_unit_norm_matrix(m, rng)
        return PlantDynamics.full_block(matrix, tau_s, sample_time_s, w_i, w_o, delta_input,
                                        delta_output)
    if name == 'scalar_dynamic':
        d_in, d_out = _rational(params, 'input'), _rational(params, 'output')
    else:
        sign = -1.0 if name == 'neg_pade_delay' else 1.0
        p_num, p_den = pade3(delay_s)
        d_in = d_out = (sign * p_num, p_den)
    return PlantDynamics.scalar(matrix, tau_s, sample_time_s, scalar_factor_ss(w_i, d_in),
                                scalar_factor_ss(w_o, d_out))
