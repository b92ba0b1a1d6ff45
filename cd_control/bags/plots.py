"""
The PNG plots of an analyzed run, for a process engineer to read at a glance.

Drawn with matplotlib's object API on the Agg canvas (no pyplot, no display, no global state):

- ``profile_map.png``: the profile as a heat map, lanes across, time up;
- ``two_sigma.png``: 2-sigma against time, the best achievable level dashed, each lambda or
  epsilon change a labelled vertical line;
- ``profiles.png``: the first (open-loop) and the final profile, and the best achievable one;
- ``actuators.png``: the final actuator setpoint profile;
- ``singular_values.png``: the singular values of P_CD (log scale), controlled ones filled,
  with the epsilon line;
- ``mu.png``: mu against frequency in rad/min (as Fig. 5 of the paper), when the design
  summary carries ``mu_curve`` = {``omega_rad_s``, ``mu``};
- the performance monitor's plots (``monitor_*.png``, :mod:`cd_control.monitor.plots`).

A plot whose data was not recorded is left out. Time is in minutes for runs over 10 minutes.
"""

from pathlib import Path
from typing import List, Optional, Sequence, Tuple

from cd_control.bags.analysis import Analysis, ParameterChange
from cd_control.monitor.plots import figure, monitor_figures, time_scale
from cd_core.metrics import two_sigma
from matplotlib.figure import Figure
import numpy as np

__all__ = ['plot_actuators', 'plot_mu', 'plot_profile_map', 'plot_profiles',
           'plot_singular_values', 'plot_two_sigma', 'write_plots']

#: Most rows drawn in the heat map; longer runs are thinned evenly.
MAX_MAP_ROWS = 1000


def plot_profile_map(t_s: np.ndarray, profiles: np.ndarray, units: str) -> Figure:
    """Return the heat map of the profiles (lanes x time)."""
    step = max(1, int(np.ceil(len(t_s) / MAX_MAP_ROWS)))
    t_s, profiles = t_s[::step], profiles[::step]
    scale, unit = time_scale(float(t_s[-1] - t_s[0]) if len(t_s) else 0.0)
    centre = float(np.nanmean(profiles))
    spread = float(np.nanmax(np.abs(profiles - centre))) or 1.0
    fig, (ax,) = figure(grid=False)
    lanes = np.arange(1, profiles.shape[1] + 1)
    mesh = ax.pcolormesh(lanes, t_s / scale, profiles, shading='nearest', cmap='RdBu_r',
                         vmin=centre - spread, vmax=centre + spread, rasterized=True)
    fig.colorbar(mesh, ax=ax, label=f'profile [{units}]')
    ax.set(xlabel='lane (1 = front side)', ylabel=f'time [{unit}]', title='CD profile over time')
    return fig


def plot_two_sigma(t_s: np.ndarray, two_sigma: np.ndarray, units: str,
                   best: Optional[float] = None,
                   changes: Sequence[ParameterChange] = ()) -> Figure:
    """Return 2-sigma against time, with the best achievable level and the retuning times."""
    scale, unit = time_scale(float(t_s[-1] - t_s[0]) if len(t_s) else 0.0)
    fig, (ax,) = figure()
    ax.plot(t_s / scale, two_sigma, color='tab:blue', lw=1.5, label='profile 2-sigma')
    if best is not None:
        ax.axhline(best, color='tab:green', ls='--', lw=1.2,
                   label=f'best achievable {best:.3g} {units}')
    for change in changes:
        name = change.name.split('.')[-1]
        value = f'{change.value:g} s' if name == 'lambda' and isinstance(
            change.value, (int, float)) else f'{change.value}'
        ax.axvline(change.t_s / scale, color='tab:red', ls=':', lw=1.2)
        ax.annotate(f'{name} = {value}', (change.t_s / scale, 1.0), xycoords=('data',
                    'axes fraction'), rotation=90, va='top', ha='right', fontsize=8,
                    color='tab:red')
    ax.set_ylim(bottom=0.0)
    ax.set(xlabel=f'time [{unit}]', ylabel=f'2-sigma [{units}]',
           title='Profile 2-sigma (dotted lines: retuning)')
    ax.legend(loc='upper right')
    return fig


def plot_profiles(first: np.ndarray, final: np.ndarray, units: str,
                  best: Optional[np.ndarray] = None) -> Figure:
    """Return the first and final profiles (and the best achievable) against lane."""
    fig, (ax,) = figure()
    lanes = np.arange(1, first.size + 1)
    two = [two_sigma(p) for p in (first, final)]
    ax.plot(lanes, first, color='tab:gray', lw=1.2, label=f'initial (2-sigma {two[0]:.3g})')
    ax.plot(lanes, final, color='tab:blue', lw=1.5, label=f'final (2-sigma {two[1]:.3g})')
    if best is not None:
        ax.plot(lanes, best, color='tab:green', ls='--', lw=1.2,
                label=f'best achievable (2-sigma {two_sigma(best):.3g})')
    ax.set(xlabel='lane (1 = front side)', ylabel=f'profile [{units}]',
           title='Initial and final CD profiles')
    ax.legend(loc='best')
    return fig


def plot_actuators(setpoints: np.ndarray, units: str, bending: Optional[float] = None) -> Figure:
    """Return the final actuator setpoint profile against actuator number."""
    fig, (ax,) = figure()
    index = np.arange(1, setpoints.size + 1)
    ax.step(index, setpoints, where='mid', color='tab:purple', lw=1.5)
    ax.axhline(0.0, color='black', lw=0.6)
    extra = '' if bending is None else f'; largest bending in the run {bending:.3g} {units}'
    ax.set(xlabel='actuator (1 = front side)', ylabel=f'actuator setpoint [{units}]',
           title=f'Final actuator profile (max |u| {np.abs(setpoints).max():.3g} {units}{extra})')
    return fig


def plot_singular_values(sigma: np.ndarray, epsilon: Optional[float],
                         controlled: Optional[np.ndarray], units: str = 'lbs/mils') -> Figure:
    """Return the singular values on a log scale, controlled ones filled, and epsilon."""
    fig, (ax,) = figure()
    index = np.arange(1, sigma.size + 1)
    positive = sigma > 0
    mask = np.ones(sigma.size, bool) if controlled is None else np.asarray(controlled, bool)
    ax.semilogy(index[positive], sigma[positive], color='tab:blue', lw=0.8)
    ax.semilogy(index[positive & mask], sigma[positive & mask], 'o', color='tab:blue', ms=4,
                label=f'controlled ({int((positive & mask).sum())})')
    ax.semilogy(index[positive & ~mask], sigma[positive & ~mask], 'o', mfc='none',
                color='tab:gray', ms=4,
                label=f'not controlled ({int((positive & ~mask).sum())})')
    if epsilon is not None and epsilon > 0:
        ax.axhline(epsilon, color='tab:red', ls='--', label=f'epsilon = {epsilon:g}')
    ax.set(xlabel='mode i', ylabel=f'singular value sigma_i of P_CD [{units}]',
           title='Singular values of the interaction matrix')
    ax.legend(loc='upper right')
    return fig


def plot_mu(omega_rad_s: np.ndarray, mu: np.ndarray) -> Figure:
    """Return mu against frequency in rad/min (log frequency axis)."""
    fig, (ax,) = figure()
    ax.semilogx(np.asarray(omega_rad_s) * 60.0, mu, color='tab:blue', lw=1.5, label='mu')
    ax.axhline(1.0, color='tab:red', ls='--', lw=1.0, label='mu = 1')
    ax.set(xlabel='frequency [rad/min]', ylabel='mu',
           title='Structured singular value against frequency')
    ax.legend(loc='best')
    return fig


def _mu_curve(summary: dict) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    curve = summary.get('mu_curve')
    if not isinstance(curve, dict):
        return None
    try:
        omega = np.asarray(curve['omega_rad_s'], dtype=float).ravel()
        mu = np.asarray(curve['mu'], dtype=float).ravel()
    except (KeyError, TypeError, ValueError):
        return None
    positive = omega > 0
    return (omega[positive], mu[positive]) if omega.size == mu.size and positive.any() else None


def write_plots(analysis: Analysis, out_dir: Path, profile_units: str = 'lbs',
                actuator_units: str = 'mils') -> List[Path]:
    """
    Draw every plot the recorded data allows into out_dir and return the files written.

    Parameters
    ----------
    analysis : Analysis
        From :func:`cd_control.bags.analysis.analyze`.
    out_dir : pathlib.Path
        Existing folder for the PNG files.
    profile_units, actuator_units : str
        Units of the profile and of the actuators, for the axis labels.

    """
    data, metrics = analysis.data, analysis.metrics
    t, profiles = data.times('profile'), data.values('profile')
    sigmas = np.array([v for _, v in metrics['two_sigma_over_time']])
    figures = {
        'profile_map': plot_profile_map(t, profiles, profile_units),
        'two_sigma': plot_two_sigma(t, sigmas, profile_units, metrics['best_achievable_2sigma'],
                                    data.changes),
        'profiles': plot_profiles(profiles[0], profiles[-1], profile_units,
                                  analysis.best_profile)}
    setpoints = data.values('actuator_setpoints')
    if setpoints.size:
        figures['actuators'] = plot_actuators(setpoints[-1], actuator_units,
                                              metrics['max_bending'])
    if data.design.sigma is not None and data.design.sigma.size:
        epsilon = metrics['best_achievable'].get('epsilon', data.design.summary.get('epsilon'))
        figures['singular_values'] = plot_singular_values(
            data.design.sigma.ravel(), epsilon if isinstance(epsilon, (int, float)) else None,
            analysis.controlled, f'{profile_units}/{actuator_units}')
    curve = _mu_curve(data.design.summary)
    if curve is not None:
        figures['mu'] = plot_mu(*curve)
    if metrics.get('monitor'):
        figures.update(monitor_figures(metrics['monitor'], profile_units))
    written = []
    for name, fig in figures.items():
        path = Path(out_dir) / f'{name}.png'
        fig.savefig(path)
        written.append(path)
    return written
