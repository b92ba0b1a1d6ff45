"""
Linear algebra of stencil rows: the normal equations of a projection's active constraints.

The active rows of an actuator constraint set are stencils of at most three neighbouring zones
(first differences padded to three, second differences), given by their first zone
(``starts``, sorted) and coefficients (``coef``, shape (k, 3), zero on zones fixed by the box).
C C^T of such rows is banded in the order of the starts (bandwidth <= 6): :func:`multipliers`
solves it densely for few rows and by a banded Cholesky (scipy) for many, with the average row
as a border. :func:`dense_constraints` builds the dense constraint matrices daqp takes, once
per size and limits. Used by :mod:`cd_core.polytope` (the one-face solves) and
:mod:`cd_core.projection` (daqp's matrices).
"""

from functools import lru_cache
import math
from typing import Optional, Tuple

import numpy as np

__all__ = ['dense_constraints', 'gram_banded', 'gram_dense', 'multipliers', 'stencil_values',
           'transpose_product']

_DENSE_ROWS = 48  # up to this many active rows: dense normal equations (fewer calls)


def gram_banded(starts: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """Return C C^T in lower banded form for stencil rows sorted by start."""
    k = starts.size
    reach = np.searchsorted(starts, starts + 2, side='right') - np.arange(k) - 1
    width = int(reach.max()) if k else 0
    bands = np.zeros((width + 1, k))
    bands[0] = np.einsum('ij,ij->i', coef, coef)
    for offset in range(1, width + 1):
        shift = starts[offset:] - starts[:-offset]
        a, b = coef[:-offset], coef[offset:]
        value = np.zeros(k - offset)
        for sh in (0, 1, 2):
            value += np.where(shift == sh, np.einsum('ij,ij->i', a[:, sh:], b[:, :3 - sh]), 0.0)
        bands[offset, :k - offset] = value
    return bands


def multipliers(starts: np.ndarray, coef: np.ndarray, rhs: np.ndarray, free: np.ndarray,
                n: int, avg_rhs: Optional[float]) -> Tuple[np.ndarray, float]:
    """Solve the normal equations (C C^T) [lambda; eta] = [rhs; avg_rhs] (eta: average row)."""
    k = starts.size
    if avg_rhs is None:
        if k == 0:
            return np.zeros(0), 0.0
        if k <= _DENSE_ROWS:
            return np.linalg.solve(gram_dense(starts, coef, n, None), rhs), 0.0
        from scipy.linalg import solveh_banded  # only for many active rows
        return np.asarray(solveh_banded(gram_banded(starts, coef), rhs, lower=True)), 0.0
    border = coef.sum(axis=1) / n  # (masked row i) . (masked average row)
    corner = float(np.count_nonzero(free)) / (n * n)
    if k == 0:
        return np.zeros(0), avg_rhs / corner
    if k <= _DENSE_ROWS:
        solution = np.linalg.solve(gram_dense(starts, coef, n, free),
                                   np.append(rhs, avg_rhs))
        return solution[:-1], float(solution[-1])
    from scipy.linalg import solveh_banded
    both = np.asarray(solveh_banded(gram_banded(starts, coef), np.column_stack([rhs, border]),
                                    lower=True))
    schur = corner - float(border @ both[:, 1])
    eta = (avg_rhs - float(border @ both[:, 0])) / schur
    return both[:, 0] - eta * both[:, 1], eta


def gram_dense(starts: np.ndarray, coef: np.ndarray, n: int,
               free: Optional[np.ndarray]) -> np.ndarray:
    """Return C C^T of a few rows as a dense matrix (with the average row last if ``free``)."""
    k = starts.size
    rows = np.zeros((k + (free is not None), n + 2))
    rows[np.arange(k)[:, None], starts[:, None] + np.arange(3)] = coef  # no repeats in a row
    if free is not None:
        rows[-1, :n] = free / n
    rows = rows[:, :n]
    return np.asarray(rows @ rows.T)


def transpose_product(starts: np.ndarray, coef: np.ndarray, lam: np.ndarray,
                      n: int) -> np.ndarray:
    """Return C^T lambda (n,) for stencil rows."""
    index = (starts[:, None] + np.arange(3)).ravel()
    return np.bincount(index, weights=(coef * lam[:, None]).ravel(), minlength=n + 2)[:n]


def stencil_values(starts: np.ndarray, coef: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Return C z for stencil rows."""
    padded = np.concatenate([z, np.zeros(2)])
    return np.asarray(np.einsum('ij,ij->i', coef, padded[starts[:, None] + np.arange(3)]))


@lru_cache(maxsize=8)
def dense_constraints(n: int, bend1: float, bending: float, average_min: float,
                      average_max: float) -> Tuple[np.ndarray, ...]:
    """Return (identity, slab rows, their upper and lower bounds, places in sides), once."""
    eye = np.eye(n)
    rows, upper, places = [np.zeros((0, n))], [np.zeros(0)], [np.arange(n)]
    if math.isfinite(bend1) and n >= 2:
        rows.append(eye[1:] - eye[:-1])
        upper.append(np.full(n - 1, bend1))
        places.append(n + np.arange(n - 1))
    if math.isfinite(bending) and n >= 3:
        rows.append(eye[:-2] - 2.0 * eye[1:-1] + eye[2:])
        upper.append(np.full(n - 2, bending))
        places.append(n + max(n - 1, 0) + np.arange(n - 2))
    lower = [-np.concatenate(upper)]
    if math.isfinite(average_min) or math.isfinite(average_max):
        rows.append(np.full((1, n), 1.0 / n))
        upper.append(np.array([min(average_max, 1e30)]))
        lower.append(np.array([max(average_min, -1e30)]))
        places.append(np.array([n + max(n - 1, 0) + max(n - 2, 0)]))  # the last of sides
    # Writable: daqp takes memoryviews (it does not change them: test_limits_exact).
    return (eye, np.vstack(rows), np.concatenate(upper), np.concatenate(lower),
            np.concatenate(places))
