"""
Model perturbations of the paper's robustness tests (seed section 5.2, 5.4; Figs. 9-11).

The true plant is (I + w_O Delta_O) P (I + w_I Delta_I) with the uncertainty weights of
eq. (46)-(47), w_I(s) = w_O(s) = 0.1 (600 s + 1) / (60 s + 1) (s in rad/s) by default: the
design's own :class:`cd_core.weights.Weights` (one weight class for simulator and design), so a
plant perturbed for a design with other weights follows them (w_I at the input, w_O at the
output):

- ``pade_delay``: Delta_I = Delta_O = the 3rd-order Pade approximation of a 2 min delay, times I
  (Fig. 9);
- ``neg_pade_delay``: minus that (Fig. 10);
- ``full_block_random``: Delta_I (n x n) and Delta_O (m x m) constant random matrices of
  spectral norm 1 (Fig. 11).

The scalar dynamic parts are discretized with a zero-order hold at the plant's sample time;
that is exact for the piecewise-constant actuator signal and an approximation for the output
signal, good far below the Nyquist frequency (tested).
"""

from dataclasses import dataclass
from typing import Optional, Tuple

from cd_core.lti_bank import SisoBank
from cd_core.weights import LeadLagWeight, Weights
import numpy as np

__all__ = ['PAPER_PERTURBATION_DELAY_S', 'Perturbation', 'UNCERTAINTIES', 'make_perturbation',
           'pade3', 'random_unit_norm_matrix']

UNCERTAINTIES = ('none', 'pade_delay', 'neg_pade_delay', 'full_block_random')
#: The delay whose Pade approximation perturbs the plant in Figs. 9 and 10: 2 min.
PAPER_PERTURBATION_DELAY_S = 120.0


def pade3(delay_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the (3, 3) Pade approximation of exp(-delay s) as (num, den) in s (rad/s).

    num(s) = 1 - x/2 + x^2/10 - x^3/120, den(s) = 1 + x/2 + x^2/10 + x^3/120, x = delay s.
    """
    t = float(delay_s)
    num = np.array([-t ** 3 / 120.0, t ** 2 / 10.0, -t / 2.0, 1.0])
    den = np.array([t ** 3 / 120.0, t ** 2 / 10.0, t / 2.0, 1.0])
    return num, den


@dataclass
class Perturbation:
    """
    A perturbed plant's input and output multipliers, as discrete banks and static matrices.

    ``apply_input(u)`` returns (I + w_I Delta_I) u and ``apply_output(z)`` returns
    (I + w_O Delta_O) z, one sample at a time, advancing their filters.
    """

    name: str
    input_bank: Optional[SisoBank] = None
    output_bank: Optional[SisoBank] = None
    input_matrix: Optional[np.ndarray] = None
    output_matrix: Optional[np.ndarray] = None

    def apply_input(self, u: np.ndarray) -> np.ndarray:
        """Return the perturbed plant input for the realized actuator profile u."""
        if self.input_bank is None:
            return u
        return u + self._mix(self.input_bank.step(u), self.input_matrix)

    def apply_output(self, z: np.ndarray) -> np.ndarray:
        """Return the perturbed plant output for the nominal output z."""
        if self.output_bank is None:
            return z
        return z + self._mix(self.output_bank.step(z), self.output_matrix)

    @staticmethod
    def _mix(filtered: np.ndarray, matrix: Optional[np.ndarray]) -> np.ndarray:
        return filtered if matrix is None else matrix @ filtered

    def reset(self) -> None:
        """Zero the filter states."""
        for bank in (self.input_bank, self.output_bank):
            if bank is not None:
                bank.reset()


def random_unit_norm_matrix(size: int, rng: np.random.Generator) -> np.ndarray:
    """Return a size x size Gaussian random matrix scaled to spectral norm 1."""
    matrix = rng.standard_normal((size, size))
    return matrix / np.linalg.norm(matrix, 2)


def make_perturbation(name: str, n_actuators: int, n_lanes: int, sample_time_s: float,
                      rng: np.random.Generator, weights: Optional[Weights] = None,
                      delay_s: float = PAPER_PERTURBATION_DELAY_S) -> Perturbation:
    """
    Build one of :data:`UNCERTAINTIES` for a plant of n actuators and m lanes.

    Parameters
    ----------
    name : str
        ``none``, ``pade_delay``, ``neg_pade_delay`` or ``full_block_random``.
    n_actuators, n_lanes : int
        Plant sizes n and m.
    sample_time_s : float
        Plant sample time T in seconds.
    rng : numpy.random.Generator
        Source of the random matrices of ``full_block_random`` (deterministic per seed).
    weights : Weights, optional
        w_I (input) and w_O (output) of the design; the paper's eq. (46) by default.
    delay_s : float
        Delay of the Pade perturbations, 120 s in the paper.

    Raises
    ------
    ValueError
        For an unknown name.

    """
    if name not in UNCERTAINTIES:
        raise ValueError(f"uncertainty '{name}' is unknown; use one of {', '.join(UNCERTAINTIES)}")
    if name == 'none':
        return Perturbation(name)
    weights = Weights() if weights is None else weights
    if name in ('pade_delay', 'neg_pade_delay'):
        sign = -1.0 if name == 'neg_pade_delay' else 1.0
        return Perturbation(name,
                            input_bank=_bank(weights.w_i, n_actuators, sample_time_s, sign,
                                             delay_s),
                            output_bank=_bank(weights.w_o, n_lanes, sample_time_s, sign,
                                              delay_s))
    return Perturbation(name,
                        input_bank=_bank(weights.w_i, n_actuators, sample_time_s),
                        output_bank=_bank(weights.w_o, n_lanes, sample_time_s),
                        input_matrix=random_unit_norm_matrix(n_actuators, rng),
                        output_matrix=random_unit_norm_matrix(n_lanes, rng))


def _bank(weight: LeadLagWeight, channels: int, sample_time_s: float, sign: float = 1.0,
          delay_s: Optional[float] = None) -> SisoBank:
    """Return the ZOH bank of sign w(s) (times the Pade of ``delay_s`` when given)."""
    num, den = (np.asarray(p, dtype=float) for p in weight.num_den())
    if delay_s is not None:
        p_num, p_den = pade3(delay_s)
        num, den = np.polymul(num, p_num), np.polymul(den, p_den)
    return SisoBank.replicate(sign * num, den, channels, sample_time_s)
