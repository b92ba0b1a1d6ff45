"""
The spatial response, the centres and the gains of the bumped actuators.

Input: the nonparametric responses H (m x q) of the q excitation signals, found by linear least
squares once the dynamics are known (:mod:`cd_identify.dynamics`). Each bumped actuator j owns
a window of lanes around its prior centre (half the distance to the next actuator of its group,
at most ``reach``), where H holds g_j b(x - c_j) plus noise (Gorinevsky and Gheorghe, 2003: the
same shape for every actuator, its own gain and centre). A window whose energy is not above the
noise (chi-square test) is not fitted: that actuator is reported as not identified.

The fit is one nonlinear least-squares problem over the shared damped-cosine parameters
(xi, a, b) and a gain and centre per actuator, residuals scaled by the standard error of H.
J^T J is an arrowhead (3 shared columns, then 2 x 2 blocks per actuator), so each
Levenberg-Marquardt step is solved through its 3 x 3 Schur complement: O(K) work for K
actuators. Standard errors from (J^T J)^-1 s^2 through the same blocks.
The nonparametric table is the mean of the windows, normalised by their gains and folded about
their fitted centres. Nothing here imports rclpy.
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence

from cd_core.model_forms import damped_cosine
from cd_identify.data import IdentifyError, NoResponse
import numpy as np
from scipy import stats

__all__ = ['SIGNIFICANCE', 'SpatialFit', 'fit_spatial', 'windows']

#: Divergences b the spatial fit starts from (the best fit is kept).
DIVERGENCE_STARTS = (0.05, 0.25, 0.5)
#: False-alarm probability of the test 'this window holds a response, not only noise'.
SIGNIFICANCE = 1e-6


@dataclass
class Windows:
    """Padded windows of H around each bumped actuator (rows), offsets -R..R lanes."""

    actuators: np.ndarray
    anchor: np.ndarray
    offsets: np.ndarray
    values: np.ndarray
    mask: np.ndarray
    scale: np.ndarray


@dataclass
class SpatialFit:
    """
    The identified spatial response.

    Attributes
    ----------
    width_lanes, attenuation, divergence : float
        xi, a, b of the damped cosine (unit gain).
    shape_se : numpy.ndarray
        Standard errors of (xi, a, b); NaN where the Jacobian does not determine one.
    actuators : numpy.ndarray
        Indices of the actuators whose response was fitted.
    gains, gains_se : numpy.ndarray
        g_j and its standard error given the shared shape, per fitted actuator (sorted).
    centres, centres_se : numpy.ndarray
        Fitted centre lanes c_j (0-based) and standard errors given the shape.
    table : numpy.ndarray
        Nonparametric response at 0, 1, ..., R lanes from the centre (unit gain as g_j).
    weak : list of int
        Bumped actuators whose window held no response above the noise.
    windows : Windows
        The data fitted (for the report).
    r_squared : float
        Of the windows against the fitted responses.

    """

    width_lanes: float
    attenuation: float
    divergence: float
    shape_se: np.ndarray
    actuators: np.ndarray
    gains: np.ndarray
    gains_se: np.ndarray
    centres: np.ndarray
    centres_se: np.ndarray
    table: np.ndarray
    weak: List[int]
    windows: Optional[Windows]
    r_squared: float

    def shape(self, x: np.ndarray) -> np.ndarray:
        """Return the unit-gain response at distances x (lanes)."""
        return damped_cosine(x, self.width_lanes, self.attenuation, self.divergence)


def windows(responses: np.ndarray, response_se: np.ndarray, groups: Sequence[np.ndarray],
            prior_centres: np.ndarray, reach_lanes: int) -> Windows:
    """Return the window of every bumped actuator (see the module docstring)."""
    m = responses.shape[0]
    offsets = np.arange(-reach_lanes, reach_lanes + 1)
    rows, anchors, values, masks, scales = [], [], [], [], []
    for g, group in enumerate(groups):
        centres = prior_centres[group]
        for j, c in zip(group, centres):
            others = np.abs(np.delete(centres, np.flatnonzero(group == j)) - c)
            half = min(reach_lanes, int(np.floor(others.min() / 2.0)) if others.size else
                       reach_lanes)
            anchor = int(round(c))
            lanes = anchor + offsets
            mask = (np.abs(offsets) <= half) & (lanes >= 0) & (lanes < m)
            rows.append(j)
            anchors.append(anchor)
            values.append(np.where(mask, responses[np.clip(lanes, 0, m - 1), g], 0.0))
            masks.append(mask)
            scales.append(response_se[g])
    order = np.argsort(rows)  # by actuator index, whatever the grouping
    return Windows(np.array(rows)[order], np.array(anchors)[order], offsets,
                   np.array(values)[order], np.array(masks)[order], np.array(scales)[order])


def _significant(win: Windows) -> np.ndarray:
    """Return which windows hold more energy than noise would, at :data:`SIGNIFICANCE`."""
    energy = np.sum((win.values / win.scale[:, None]) ** 2 * win.mask, axis=1)
    dof = win.mask.sum(axis=1)
    return stats.chi2.sf(energy, np.maximum(dof, 1)) < SIGNIFICANCE


def _initial_width(win: Windows, peaks: np.ndarray) -> float:
    """Return xi from the first zero crossing of the mean normalised window (b = 0: xi / 2)."""
    mean = np.sum(win.values / peaks[:, None] * win.mask, axis=0) / np.maximum(
        win.mask.sum(axis=0), 1)
    right = mean[win.offsets >= 0]
    crossing = np.flatnonzero(right <= 0.0)
    if crossing.size == 0 or crossing[0] == 0:
        return float(max(win.offsets.max(), 2))
    k = crossing[0]
    zero = (k - 1) + right[k - 1] / (right[k - 1] - right[k])
    return float(max(2.0 * zero, 1.0))


def _model(shape: np.ndarray, gains: np.ndarray, shifts: np.ndarray, win: Windows
           ) -> np.ndarray:
    x = win.offsets[None, :] - shifts[:, None]
    return gains[:, None] * damped_cosine(x, *shape)


def _jacobians(shape, gains, shifts, win, weight):
    """
    Return the weighted residual and its Jacobian blocks by forward differences.

    Each actuator's rows depend on its own gain and shift only, so one perturbation of all
    gains (or all shifts) at once gives every one of those columns.
    """
    base = _model(shape, gains, shifts, win)
    residual = (base - win.values) * weight
    j_shape = np.empty(base.shape + (3,))
    for i in range(3):
        step = 1e-6 * max(abs(shape[i]), 1e-2)
        bumped = shape.copy()
        bumped[i] += step
        j_shape[..., i] = (_model(bumped, gains, shifts, win) - base) * weight / step
    j_gain = damped_cosine(win.offsets[None, :] - shifts[:, None], *shape) * weight
    j_shift = (_model(shape, gains, shifts + 1e-6, win) - base) * weight / 1e-6
    return residual, j_shape, j_gain, j_shift


def _normal_blocks(j_shape, j_gain, j_shift):
    """Return the arrowhead blocks of J^T J: A (3 x 3), B (K x 3 x 2), D (K x 2 x 2)."""
    local = np.stack([j_gain, j_shift], axis=-1)
    shape_t = j_shape.transpose(0, 2, 1)
    b = shape_t @ local  # batched matrix products: much faster than einsum here
    d = local.transpose(0, 2, 1) @ local
    a = (shape_t @ j_shape).sum(axis=0)
    return a, b, d, local


def _lm_step(a, b, d, g_shape, g_local, damping):
    """Solve (J^T J + damping diag) delta = -J^T r through the Schur complement."""
    a = a + damping * np.diag(np.diag(a) + 1e-12)
    idx = np.arange(2)
    d = d.copy()
    d[:, idx, idx] += damping * (d[:, idx, idx] + 1e-12)
    d_inv = np.linalg.inv(d)
    bd = np.einsum('kij,kjl->kil', b, d_inv)
    schur = a - np.einsum('kil,kml->im', bd, b)
    rhs = -g_shape + np.einsum('kil,kl->i', bd, g_local)
    d_shape = np.linalg.solve(schur, rhs)
    d_local = np.einsum('kij,kj->ki', d_inv, -g_local - np.einsum('kij,i->kj', b, d_shape))
    return d_shape, d_local


def _solve(start_shape, gains, shifts, win, weight, low, high, iterations=60):
    """Levenberg-Marquardt on the arrowhead problem; returns parameters and the final blocks."""
    shape = start_shape.copy()
    residual, js, jg, jd = _jacobians(shape, gains, shifts, win, weight)
    cost = float(np.sum(residual ** 2))
    damping = 1e-3
    for _ in range(iterations):
        a, b, d, local = _normal_blocks(js, jg, jd)
        g_shape = (js.transpose(0, 2, 1) @ residual[:, :, None]).sum(axis=0)[:, 0]
        g_local = (local.transpose(0, 2, 1) @ residual[:, :, None])[:, :, 0]
        d_shape, d_local = _lm_step(a, b, d, g_shape, g_local, damping)
        new_shape = np.clip(shape + d_shape, low, high[:3])
        new_gains = gains + d_local[:, 0]
        new_shifts = np.clip(shifts + d_local[:, 1], -high[3], high[3])
        new_res = (_model(new_shape, new_gains, new_shifts, win) - win.values) * weight
        new_cost = float(np.sum(new_res ** 2))
        if new_cost < cost:
            converged = cost - new_cost <= 1e-12 * cost
            shape, gains, shifts = new_shape, new_gains, new_shifts
            residual, js, jg, jd = _jacobians(shape, gains, shifts, win, weight)
            cost, damping = new_cost, max(damping / 10.0, 1e-9)
            if converged:
                break
        else:
            damping *= 10.0
            if damping > 1e8:
                break
    return shape, gains, shifts, residual, _normal_blocks(js, jg, jd)


def _standard_errors(blocks, residual, n_params):
    """Return the standard errors of shape and per-actuator parameters from (J^T J)^-1 s^2."""
    a, b, d, _ = blocks
    dof = max(residual.size - n_params, 1)
    variance = float(np.sum(residual ** 2)) / dof
    d_inv = np.linalg.inv(d)
    bd = np.einsum('kij,kjl->kil', b, d_inv)
    schur = a - np.einsum('kil,kml->im', bd, b)
    # A parameter the Jacobian does not see (b at 0, where d b(x)/d b = 0) has no se.
    blind = np.diag(a) <= 1e-12 * max(float(np.max(np.diag(a))), 1e-300)
    s_inv = np.linalg.pinv(schur, rcond=1e-12)
    shape_var = np.diag(s_inv).copy()
    shape_var[blind] = np.nan
    # Per actuator: given the shared shape (the gains' common scale trades against the shape
    # near b = 0, which the shape's own standard errors show).
    local_var = np.einsum('kii->ki', d_inv)
    return (np.sqrt(np.clip(shape_var, 0.0, None) * variance),
            np.sqrt(np.clip(local_var, 0.0, None) * variance))


def _at(values: np.ndarray, mask: np.ndarray, position: np.ndarray) -> np.ndarray:
    """
    Return each row of ``values`` at fractional indices ``position`` (rows x G), NaN outside.

    Cubic convolution (Keys, a = -1/2) where the four lanes around are in the window, linear
    where only the two are: linear interpolation would flatten a sharp peak.
    """
    size = values.shape[1]
    base = np.floor(position).astype(int)
    t = position - base
    rows = np.arange(values.shape[0])[:, None]

    def tap(k):
        index = base + k
        inside = (index >= 0) & (index < size)
        clipped = np.clip(index, 0, size - 1)
        return values[rows, clipped], inside & mask[rows, clipped]
    (v0, m0), (v1, m1), (v2, m2), (v3, m3) = (tap(k) for k in (-1, 0, 1, 2))
    cubic = 0.5 * ((-t ** 3 + 2 * t ** 2 - t) * v0 + (3 * t ** 3 - 5 * t ** 2 + 2) * v1
                   + (-3 * t ** 3 + 4 * t ** 2 + t) * v2 + (t ** 3 - t ** 2) * v3)
    linear = (1.0 - t) * v1 + t * v2
    return np.where(m0 & m1 & m2 & m3, cubic, np.where(m1 & m2, linear, np.nan))


def _table(win: Windows, gains: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Return the folded, gain-normalised mean response at 0..R lanes from the centres."""
    grid = np.arange(win.offsets.max() + 1, dtype=float)
    reach = float(win.offsets.max())
    scaled = win.values / gains[:, None]
    # Lane offset o lies at index o + R of a window; distance g on each side of the centre
    # c = anchor + shift is the offset shift + g or shift - g.
    sides = [_at(scaled, win.mask, reach + shifts[:, None] + sign * grid[None, :])
             for sign in (1.0, -1.0)]
    stacked = np.concatenate(sides, axis=0)
    count = np.sum(np.isfinite(stacked), axis=0)
    total = np.nansum(stacked, axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def fit_spatial(responses: np.ndarray, response_se: np.ndarray, groups: Sequence[np.ndarray],
                prior_centres: np.ndarray, reach_lanes: int) -> SpatialFit:
    """
    Fit the damped cosine, the gains and the centres of the bumped actuators.

    Raises
    ------
    NoResponse
        When no bumped actuator's window holds a response above the noise.
    IdentifyError
        When the responses have both signs (the profile moved against some bumps: a sign or
        mapping error).

    """
    win = windows(responses, response_se, groups, prior_centres, reach_lanes)
    significant = _significant(win)
    weak = sorted(int(j) for j in win.actuators[~significant])
    if not np.any(significant):
        raise NoResponse('no response above the noise at any bumped actuator: the bumps '
                         'are too small for the noise, or the profile does not react '
                         f'(tested {win.actuators.size} actuator windows at p = '
                         f'{SIGNIFICANCE:g})')
    win = Windows(win.actuators[significant], win.anchor[significant], win.offsets,
                  win.values[significant], win.mask[significant], win.scale[significant])
    centre = win.offsets == 0
    peaks = win.values[:, centre].ravel()
    if np.any(peaks > 0) and np.any(peaks < 0):
        wrong = win.actuators[np.sign(peaks) != np.sign(np.median(peaks))]
        raise IdentifyError(f'responses of both signs: the profile moved against the bump at '
                            f'actuators {wrong.tolist()[:10]} (wrong sign of the actuator or of '
                            'the data, or a mapping far from the prior)')
    xi0 = _initial_width(win, peaks)
    reach = float(win.offsets.max())
    low = np.array([0.5, 0.0, 0.0])
    high = np.array([4.0 * reach, 50.0, 2.0, reach / 2.0])
    weight = win.mask / win.scale[:, None]
    # b = 0 is a saddle (d b(x)/d b = 0 there), where a descent can stall: start from
    # several divergences, each with the width its first zero crossing implies.
    best = None
    for b0 in DIVERGENCE_STARTS:  # a few steps from each start, then the best one on
        start = np.array([max(xi0 * 0.5 / (0.5 + b0), low[0]), 0.5, b0])
        fit = _solve(start, peaks.copy(), np.zeros(peaks.size), win, weight, low, high,
                     iterations=8)
        if best is None or np.sum(fit[3] ** 2) < np.sum(best[3] ** 2):
            best = fit
    shape, gains, shifts, residual, blocks = _solve(best[0], best[1], best[2], win, weight,
                                                    low, high)
    shape_se, local_se = _standard_errors(blocks, residual, 3 + 2 * peaks.size)
    fitted = _model(shape, gains, shifts, win)
    data = win.values[win.mask]
    r2 = 1.0 - float(np.sum((fitted[win.mask] - data) ** 2)) / float(
        np.sum((data - data.mean()) ** 2))
    return SpatialFit(width_lanes=float(shape[0]), attenuation=float(shape[1]),
                      divergence=float(shape[2]), shape_se=shape_se, actuators=win.actuators,
                      gains=gains, gains_se=local_se[:, 0], centres=win.anchor + shifts,
                      centres_se=local_se[:, 1], table=_table(win, gains, shifts), weak=weak,
                      windows=win, r_squared=r2)
