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

The perturbed plant is discretized in one piece by :mod:`cd_plant_sim.exact_plant` (exact for the
held actuator signal); this module holds the perturbations' ingredients.
"""

from typing import Tuple

import numpy as np

__all__ = ['PAPER_PERTURBATION_DELAY_S', 'UNCERTAINTIES', 'pade3', 'random_unit_norm_matrix']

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


def random_unit_norm_matrix(size: int, rng: np.random.Generator) -> np.ndarray:
    """Return a size x size Gaussian random matrix scaled to spectral norm 1."""
    matrix = rng.standard_normal((size, size))
    return matrix / np.linalg.norm(matrix, 2)
