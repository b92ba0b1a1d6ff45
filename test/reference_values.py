"""
Reference values the tests derive from their source rather than copy from the code's output.

The open-loop profile of the default streak (Fig. 6): a Gaussian of amplitude A and standard
deviation w lanes centred on lane m // 2 of m lanes. Far from the edges the lane sums equal the
Gaussian integrals to machine precision (the tails beyond the sheet are below 1e-300), so

    mean = A w sqrt(2 pi) / m,  mean of squares = A^2 w sqrt(pi) / m,
    2-sigma = 2 sqrt(mean of squares - mean^2)

(the population standard deviation across lanes, as ``two_sigma``): 0.2801 lbs for A = 1,
w = 7.5 lanes, m = 650 (the value the README quotes).

The best achievable profile of that streak (section 3.3): an integrating SVD controller removes
the part of the disturbance in the span of the controlled modes' output directions U_c (the
left singular vectors of P_CD with sigma > epsilon, eq. 2), and leaves (I - U_c U_c^T) d. Here d
is the Gaussian itself and U_c comes from numpy's SVD of the paper's P_CD (eq. 41-44 as
``cd_core.model`` builds it), apart from cd_design and the simulator: 0.01045 lbs for epsilon =
0.12 (118 of 130 modes), the value the README quotes.
"""

import math

import numpy as np

__all__ = ['streak_best_two_sigma', 'streak_open_loop_two_sigma', 'streak_profile_from_formula']


def streak_open_loop_two_sigma(n_lanes: int = 650, amplitude: float = 1.0,
                               width_lanes: float = 7.5) -> float:
    """Return the 2-sigma of the streak profile from the Gaussian integrals (module notes)."""
    mean = amplitude * width_lanes * math.sqrt(2.0 * math.pi) / n_lanes
    mean_square = amplitude ** 2 * width_lanes * math.sqrt(math.pi) / n_lanes
    return 2.0 * math.sqrt(mean_square - mean ** 2)


def streak_profile_from_formula(n_lanes: int = 650, amplitude: float = 1.0,
                                width_lanes: float = 7.5) -> np.ndarray:
    """Return the streak of Fig. 6: A exp(-(j - m // 2)^2 / (2 w^2)) on lanes j = 0..m-1."""
    lanes = np.arange(n_lanes, dtype=float)
    return amplitude * np.exp(-0.5 * ((lanes - n_lanes // 2) / width_lanes) ** 2)


def streak_best_two_sigma(epsilon: float = 0.12) -> float:
    """Return the 2-sigma of the streak's best achievable profile (module notes), lbs."""
    from cd_core.model import load_model
    u, sigma, _ = np.linalg.svd(load_model('paper_machine').interaction_matrix(),
                                full_matrices=False)
    controlled = u[:, sigma > epsilon]
    d = streak_profile_from_formula()
    residual = d - controlled @ (controlled.T @ d)
    return float(2.0 * np.std(residual))
