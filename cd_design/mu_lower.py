"""
The lower bound of mu, seed eq. (10): max over unit-modulus diagonal Q of rho(Q M).

A check of the D-scaled upper bound of :mod:`cd_design.mu` (for three complex scalar blocks the
two meet): it starts from the phase alignment of the optimal singular vectors of the upper
bound (exact at a smooth optimum) and a phase grid, then refines by a pattern search.
"""

from typing import Optional

import numpy as np

__all__ = ['mu_lower_bound']


def mu_lower_bound(m: np.ndarray, d_scales: Optional[np.ndarray] = None, grid: int = 8,
                   n_starts: int = 3, min_step: float = 1e-7) -> np.ndarray:
    """
    Return a lower bound max over unit-modulus diagonal Q of rho(Q M), eq. (10).

    Parameters
    ----------
    m : array_like
        Shape (N, b, b), b in {2, 3}.
    d_scales : array_like, optional
        Optimal D-scales (N, b) of the upper bound: their singular vectors give the phase
        alignment Q = diag(v_j / u_j), which attains mu at a smooth optimum.
    grid : int
        Phases per block of the starting grid.
    n_starts : int
        Pattern searches per matrix, from the best grid points (and the alignment).
    min_step : float
        A pattern search stops when its phase step (rad) falls below this.

    Returns
    -------
    numpy.ndarray
        The bound, shape (N,); it is attained by some Q, so it never exceeds mu.

    """
    m = np.asarray(m, dtype=complex)
    n, b = m.shape[0], m.shape[-1]

    def rho(phases: np.ndarray, src: np.ndarray) -> np.ndarray:
        q = np.exp(1j * np.concatenate([phases, np.zeros(phases.shape[:-1] + (1,))], axis=-1))
        return np.asarray(np.abs(np.linalg.eigvals(q[..., :, None] * m[src])).max(axis=-1))

    rows = np.arange(n)
    phase, best, src = np.zeros((0, b - 1)), np.zeros(0), np.zeros(0, dtype=int)
    if d_scales is not None:
        d = np.asarray(d_scales, dtype=float)
        u, sv, vh = np.linalg.svd(d[:, :, None] * m / d[:, None, :])
        phases = np.angle(np.conj(vh[:, 0, :])) - np.angle(u[:, :, 0])  # Q = diag(v_j / u_j)
        phase = phases[:, :-1] - phases[:, -1:]
        best = rho(phase, rows)
        src = rows
        # Where rho(Q M) already meets sigma_max(D M D^-1) the two bounds certify mu: done.
        rows = rows[best < (1.0 - 1e-12) * sv[:, 0]]
    axes = np.meshgrid(*([np.linspace(0, 2 * np.pi, grid, endpoint=False)] * (b - 1)),
                       indexing='ij')
    starts = np.broadcast_to(np.stack([a.ravel() for a in axes], axis=1),
                             (rows.size, grid ** (b - 1), b - 1))
    values = rho(starts, rows[:, None])
    order = np.argsort(-values, axis=1)[:, :n_starts]
    local = np.arange(rows.size)[:, None]
    phase = np.concatenate([phase, starts[local, order].reshape(-1, b - 1)])
    best = np.concatenate([best, values[local, order].ravel()])
    src = np.concatenate([src, np.repeat(rows, order.shape[1])])
    searched = np.ones(src.size, dtype=bool)
    if d_scales is not None:
        searched[:n] = np.isin(np.arange(n), rows)
    step = np.full(src.size, np.pi / grid)
    moves = np.array([v for v in np.ndindex(*([3] * (b - 1))) if any(c != 1 for c in v)]) - 1.0
    active = searched
    while np.any(active):
        idx = np.flatnonzero(active)
        improved = np.zeros(idx.size, dtype=bool)
        for move in moves:  # axis and diagonal moves: ridges of rho need not follow the axes
            trial = phase[idx] + step[idx, None] * move[None, :]
            value = rho(trial, src[idx])
            up = value > best[idx] * (1.0 + 1e-14)  # ignore round-off gains
            phase[idx[up]], best[idx[up]] = trial[up], value[up]
            improved |= up
        step[idx[~improved]] *= 0.5
        active[idx] = step[idx] >= min_step
    out = np.zeros(n)
    np.maximum.at(out, src, best)
    return out
