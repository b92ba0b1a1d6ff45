"""
Reference values the tests derive from their source rather than copy from the code's output.

The open-loop profile of the default streak (Fig. 6): a Gaussian of amplitude A and standard
deviation w lanes centred on lane m // 2 of m lanes. Far from the edges the lane sums equal the
Gaussian integrals to machine precision (the tails beyond the sheet are below 1e-300), so

    mean = A w sqrt(2 pi) / m,  mean of squares = A^2 w sqrt(pi) / m,
    2-sigma = 2 sqrt(mean of squares - mean^2)

(the population standard deviation across lanes, as ``two_sigma``): 0.2801 lbs for A = 1,
w = 7.5 lanes, m = 650 (the value the README quotes).
"""

import math

__all__ = ['streak_open_loop_two_sigma']


def streak_open_loop_two_sigma(n_lanes: int = 650, amplitude: float = 1.0,
                               width_lanes: float = 7.5) -> float:
    """Return the 2-sigma of the streak profile from the Gaussian integrals (module notes)."""
    mean = amplitude * width_lanes * math.sqrt(2.0 * math.pi) / n_lanes
    mean_square = amplitude ** 2 * width_lanes * math.sqrt(math.pi) / n_lanes
    return 2.0 * math.sqrt(mean_square - mean ** 2)
