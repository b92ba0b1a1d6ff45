"""
Profile quality figures used across the package: the CD profile's 2-sigma and its best value.

2-sigma is twice the standard deviation of the profile across the lanes about its mean (the
industry's figure for CD variation), in the profile's units.
"""

import numpy as np

__all__ = ['best_achievable', 'two_sigma']


def two_sigma(profile: np.ndarray) -> float:
    """Return 2 std(profile) across lanes (about the mean), NaN and Inf lanes ignored."""
    values = np.asarray(profile, dtype=float)
    finite = np.isfinite(values)
    return float(2.0 * np.std(values if finite.all() else values[finite]))


def best_achievable(disturbance: np.ndarray, controlled_u: np.ndarray) -> np.ndarray:
    """
    Return the part of a disturbance outside the span of the controlled modes' U columns.

    Parameters
    ----------
    disturbance : numpy.ndarray
        Output disturbance (m,).
    controlled_u : numpy.ndarray
        Orthonormal columns U_c (m x r_c) of the controlled modes.

    Returns
    -------
    numpy.ndarray
        (I - U_c U_c^T) d, the steady-state profile an integrating SVD controller leaves.

    """
    d = np.asarray(disturbance, dtype=float)
    return np.asarray(d - controlled_u @ (controlled_u.T @ d))
