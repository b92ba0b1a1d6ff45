"""
Economy singular value decomposition of the interaction matrix, seed eq. (2) and (14).

P_CD = U diag(sigma) V^T with U m x r, V n x r, r = min(m, n). The paper pads a non-square
P_CD with zero rows or columns to get square U and V (section 2.1); the padded directions have
zero singular values and are uncontrollable, so they are simply not formed here: for the
10,000-lane machine a square U would be 800 MB.

Singular vectors are unique only up to sign (and, for repeated singular values, up to a rotation
inside the repeated subspace, which leaves the SVD controller V Sigma_K U^T unchanged when the
mode controllers of equal singular values are equal, as for IMC). The sign is fixed so that two
runs give bitwise-identical designs: in each column of V the first entry (in index order) whose
magnitude is within a relative 1e-8 of the column's largest magnitude is made positive, and the
matching column of U is flipped with it. The 'first of the near-ties' rule keeps the choice
stable for the mirror-symmetric CD plants, whose singular vectors have pairs of equal-magnitude
entries that rounding would otherwise order at random.
"""

from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np

__all__ = ['PlantSvd', 'controlled_modes', 'plant_svd', 'rank_tolerance']

#: Relative tolerance of the 'largest entry' used by the sign convention.
_SIGN_TIE_RTOL = 1e-8


def rank_tolerance(sigma: np.ndarray, shape: Sequence[int]) -> float:
    """Return max(m, n) * eps * sigma_max (P_CD m x n): singular values up to it are zero."""
    sigma = np.asarray(sigma, dtype=float).ravel()
    top = float(sigma[0]) if sigma.size else 0.0
    return float(max(shape) * np.finfo(float).eps * top)


def controlled_modes(sigma: np.ndarray, epsilon: float, shape: Sequence[int]) -> np.ndarray:
    """
    Return the mask sigma_i > max(epsilon, rank tolerance) (section 3.3, eq. 29, 31).

    Modes at or below :func:`rank_tolerance` are never controlled, even for epsilon = 0, so a
    rank-deficient plant never gets a 1/sigma gain on a round-off singular value.

    Parameters
    ----------
    sigma : numpy.ndarray
        Singular values, non-increasing (units of P_CD).
    epsilon : float
        The threshold epsilon >= 0 in the units of P_CD (paper: 0.12); not checked here.
    shape : sequence of int
        (m, n), the shape of P_CD.

    Returns
    -------
    numpy.ndarray
        Boolean mask, shape (r,).

    """
    sigma = np.asarray(sigma, dtype=float).ravel()
    return np.asarray(sigma > max(float(epsilon), rank_tolerance(sigma, shape)))


@dataclass(frozen=True, eq=False)
class PlantSvd:
    """
    The economy SVD P_CD = U diag(sigma) V^T (seed eq. 2), with a deterministic sign.

    Attributes
    ----------
    u : numpy.ndarray
        Left singular vectors, shape (m, r), orthonormal columns (read-only).
    sigma : numpy.ndarray
        Singular values, shape (r,), non-increasing, >= 0 (read-only). Units of P_CD.
    v : numpy.ndarray
        Right singular vectors, shape (n, r), orthonormal columns (read-only).

    """

    u: np.ndarray
    sigma: np.ndarray
    v: np.ndarray

    @property
    def shape(self) -> Tuple[int, int]:
        """Return (m, n), the shape of P_CD."""
        return self.u.shape[0], self.v.shape[0]

    @property
    def rank_tolerance(self) -> float:
        """Return max(m, n) * eps * sigma_max: singular values at or below it are zero."""
        return rank_tolerance(self.sigma, self.shape)

    def controlled(self, epsilon: float) -> np.ndarray:
        """
        Return the mask of controllable modes, sigma_i > epsilon (section 3.3, eq. 29, 31).

        Parameters
        ----------
        epsilon : float
            The threshold epsilon >= 0 in the units of P_CD (paper: 0.12); see
            :func:`controlled_modes`.

        Returns
        -------
        numpy.ndarray
            Boolean mask, shape (r,).

        """
        epsilon = float(epsilon)
        if not np.isfinite(epsilon) or epsilon < 0:
            raise ValueError(f'epsilon must be finite and >= 0, got {epsilon}')
        return controlled_modes(self.sigma, epsilon, self.shape)

    def n_controlled(self, epsilon: float) -> int:
        """Return the number of modes with sigma_i > epsilon."""
        return int(np.count_nonzero(self.controlled(epsilon)))

    def reconstruct(self) -> np.ndarray:
        """Return U diag(sigma) V^T, shape (m, n)."""
        return np.asarray((self.u * self.sigma) @ self.v.T)


def _fix_signs(u: np.ndarray, v: np.ndarray) -> None:
    """Flip columns of u and v in place so that each V column's leading peak is positive."""
    if v.size == 0:
        return
    mag = np.abs(v)
    peak = mag.max(axis=0)
    near_peak = mag >= (1.0 - _SIGN_TIE_RTOL) * peak[None, :]
    first = np.argmax(near_peak, axis=0)  # first True in index order
    signs = np.where(v[first, np.arange(v.shape[1])] < 0, -1.0, 1.0)
    u *= signs[None, :]
    v *= signs[None, :]


def plant_svd(p_cd: np.ndarray) -> PlantSvd:
    """
    Return the economy SVD of the interaction matrix P_CD with the sign convention above.

    Parameters
    ----------
    p_cd : array_like
        The m x n interaction matrix (any shape, any rank), finite.

    Returns
    -------
    PlantSvd
        U (m x r), sigma (r,), V (n x r) with r = min(m, n); read-only arrays.

    Raises
    ------
    ValueError
        If P_CD is not a finite, non-empty 2-D array.

    """
    p_cd = np.asarray(p_cd, dtype=float)
    if p_cd.ndim != 2 or p_cd.size == 0:
        raise ValueError(f'P_CD must be a non-empty 2-D matrix, got shape {p_cd.shape}')
    if not np.all(np.isfinite(p_cd)):
        raise ValueError('P_CD has NaN or infinite entries')
    u, sigma, vt = np.linalg.svd(p_cd, full_matrices=False)
    u = np.ascontiguousarray(u)
    v = np.ascontiguousarray(vt.T)
    _fix_signs(u, v)
    for array in (u, sigma, v):
        array.setflags(write=False)
    return PlantSvd(u=u, sigma=sigma, v=v)
