"""
sigma_max of D M D^-1 for 3 x 3 matrices M and diagonal D = diag(d1, d2, 1), from invariants.

With A = D M D^-1 the eigenvalues of A^H A are the roots of l^3 - c1 l^2 + c2 l - c3, where
c1 = ||A||_F^2 = sum_jk |m_jk|^2 d_j^2 / d_k^2, c2 = the sum of the squared 2 x 2 minors of A
(each |minor of M|^2 times a product of d^2) and c3 = |det M|^2 (independent of D). So once the
invariants (|m_jk|^2, squared minors, |det M|^2) of M are known, a new scaling costs one matrix
product: the D-step of mu (:mod:`cd_design.mu`, Newton on x = log d) and the shared-scale search
of :mod:`cd_design.full_block_scales` both use this one routine. Pure numpy, vectorized over any
leading shape.
"""

from typing import Tuple

import numpy as np

__all__ = ['char_coefficients', 'invariants', 'largest_root', 'scaled_sigma_max']

_E3 = np.eye(3)
_PAIRS = ((0, 1), (0, 2), (1, 2))
#: Exponents of (d1, d2) in |a_jk|^2 (over d1^2, d2^2) and in the squared 2 x 2 minors.
ENTRY_EXP = np.array([_E3[r] - _E3[c] for r in range(3) for c in range(3)])[:, :2]
MINOR_EXP = np.array([_E3[r1] + _E3[r2] - _E3[c1] - _E3[c2]
                      for r1, r2 in _PAIRS for c1, c2 in _PAIRS])[:, :2]
#: Their outer products e e^T, flattened (9, 4): the Hessians are then one matrix product.
_ENTRY_OUTER = np.einsum('ti,tj->tij', ENTRY_EXP, ENTRY_EXP).reshape(9, 4)
_MINOR_OUTER = np.einsum('ti,tj->tij', MINOR_EXP, MINOR_EXP).reshape(9, 4)


def invariants(m: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return |m_jk|^2 (..., 9), squared 2 x 2 minors (..., 9), |det m|^2 (...) of (..., 3, 3)."""
    m = np.asarray(m, dtype=complex)
    a1 = np.abs(m.reshape(m.shape[:-2] + (9,))) ** 2
    minors = [m[..., r1, c1] * m[..., r2, c2] - m[..., r1, c2] * m[..., r2, c1]
              for r1, r2 in _PAIRS for c1, c2 in _PAIRS]
    # Laplace expansion along row 0 with the minors of rows (1, 2): columns (1, 2), (0, 2), (0, 1).
    det = m[..., 0, 0] * minors[8] - m[..., 0, 1] * minors[7] + m[..., 0, 2] * minors[6]
    return a1, np.abs(np.stack(minors, axis=-1)) ** 2, np.abs(det) ** 2


def char_coefficients(x: np.ndarray, a1: np.ndarray, a2: np.ndarray,
                      derivatives: bool = False) -> Tuple[np.ndarray, ...]:
    """
    Return c1, c2 at x = log(d1, d2) (..., 2), and with ``derivatives`` their gradients, Hessians.

    Returns (c1, c2) or (c1, c2, g1, g2, h1, h2): shapes (...), (..., 2) and (..., 2, 2).
    """
    z1 = a1 * np.exp(2.0 * x @ ENTRY_EXP.T)
    z2 = a2 * np.exp(2.0 * x @ MINOR_EXP.T)
    c1, c2 = z1.sum(axis=-1), z2.sum(axis=-1)
    if not derivatives:
        return c1, c2
    g1, g2 = 2.0 * z1 @ ENTRY_EXP, 2.0 * z2 @ MINOR_EXP
    h1 = 4.0 * (z1 @ _ENTRY_OUTER).reshape(z1.shape[:-1] + (2, 2))
    h2 = 4.0 * (z2 @ _MINOR_OUTER).reshape(z2.shape[:-1] + (2, 2))
    return c1, c2, g1, g2, h1, h2


def largest_root(c1: np.ndarray, c2: np.ndarray, c3: np.ndarray) -> np.ndarray:
    """Return the largest root of l^3 - c1 l^2 + c2 l - c3 (all roots real and >= 0)."""
    q = np.maximum((c1 * c1 - 3.0 * c2) / 9.0, 0.0)
    r = (c1 * (9.0 * c2 - 2.0 * c1 * c1) - 27.0 * c3) / 54.0
    sq = np.sqrt(q)
    denom = sq ** 3
    ratio = np.divide(r, denom, out=np.zeros_like(r), where=denom > 0)
    lam = c1 / 3.0 - 2.0 * sq * np.cos((np.arccos(np.clip(ratio, -1.0, 1.0)) + 2 * np.pi) / 3)
    # One Newton step on the cubic where the root is simple squares the trigonometric error.
    slope = (3.0 * lam - 2.0 * c1) * lam + c2
    step = np.divide(((lam - c1) * lam + c2) * lam - c3, slope, out=np.zeros_like(lam),
                     where=slope > 1e-8 * lam * lam)
    return np.asarray(np.where(np.abs(step) < 1e-3 * lam, lam - step, lam))


def scaled_sigma_max(a1: np.ndarray, a2: np.ndarray, c3: np.ndarray,
                     x: np.ndarray) -> np.ndarray:
    """
    Return sigma_max(D M D^-1), D = diag(exp(x0), exp(x1), 1), from the invariants of M.

    ``x`` (..., 2) broadcasts against the invariants' leading shape.
    """
    c1, c2 = char_coefficients(x, a1, a2)
    return np.asarray(np.sqrt(np.maximum(largest_root(c1, c2, c3), 0.0)))
