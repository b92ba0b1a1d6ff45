"""
Model perturbations of the paper's robustness tests (seed section 5.2, 5.4; Figs. 9-11).

The true plant is (I + w_O Delta_O) P (I + w_I Delta_I) with the uncertainty weights of
eq. (46)-(47), w_I(s) = w_O(s) = 0.1 (600 s + 1) / (60 s + 1) (s in rad/s):

- ``pade_delay``: Delta_I = Delta_O = the 3rd-order Pade approximation of a 2 min delay, times I
  (Fig. 9);
- ``neg_pade_delay``: minus that (Fig. 10);
- ``full_block_random``: Delta_I (n x n) and Delta_O (m x m) constant random matrices of
  spectral norm 1 (Fig. 11).

The perturbed plant is discretized in one piece by :mod:`cd_plant_sim.exact_plant` (exact for the
held actuator signal); this module holds the perturbations' ingredients.
"""

from dataclasses import dataclass
from typing import Tuple

import numpy as np

__all__ = ['PAPER_PERTURBATION_DELAY_S', 'PerturbationWeight', 'UNCERTAINTIES', 'pade3',
           'random_unit_norm_matrix']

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


@dataclass(frozen=True)
class PerturbationWeight:
    """
    The multiplicative uncertainty weight w(s) = k0 (T1 s + 1) / (T2 s + 1), eq. (46)-(47).

    Attributes
    ----------
    low_frequency_gain : float
        k0 = w(0): 0.1 (10 % uncertainty at steady state) in the paper.
    zero_time_constant_s, pole_time_constant_s : float
        T1 = 600 s (10 min) and T2 = 60 s (1 min): w reaches 1 at high frequency.

    """

    low_frequency_gain: float = 0.1
    zero_time_constant_s: float = 600.0
    pole_time_constant_s: float = 60.0

    def num_den(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return (num, den) of w(s), s in rad/s."""
        return (self.low_frequency_gain * np.array([self.zero_time_constant_s, 1.0]),
                np.array([self.pole_time_constant_s, 1.0]))

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Return w(s) at complex s (rad/s)."""
        num, den = self.num_den()
        return np.polyval(num, s) / np.polyval(den, s)


def random_unit_norm_matrix(size: int, rng: np.random.Generator) -> np.ndarray:
    """Return a size x size Gaussian random matrix scaled to spectral norm 1."""
    matrix = rng.standard_normal((size, size))
    return matrix / np.linalg.norm(matrix, 2)
