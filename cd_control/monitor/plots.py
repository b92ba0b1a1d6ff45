"""
The performance monitor's plots in the ``analyze`` report (matplotlib object API, Agg canvas).

- ``monitor_variance.png``: MD, CD and residual variance of the sliding window against time
  (TAPPI TIP 1101 split, log scale);
- ``monitor_spectrum.png``: the last profile's spatial power spectrum, the controllable
  cut-off marked, the controllable and the uncontrollable band shaded;
- ``monitor_cusum.png``: the per-scan 2-sigma with its baseline, and the CUSUM statistic with
  its alarm threshold;
- ``monitor_actuators.png``: the picketing index of the actuators and the model-mismatch
  indicator against time.

A plot whose figures were not computed (no design, no positions) is left out.
"""

from typing import Any, Dict, Mapping, Tuple

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

__all__ = ['FIGSIZE', 'figure', 'monitor_figures', 'time_scale']

FIGSIZE = (9.0, 5.0)
DPI = 110


def figure(rows: int = 1, grid: bool = True) -> tuple:
    """Return a report figure on the Agg canvas and its ``rows`` axes (sharing the x axis)."""
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes if grid else ():
        ax.grid(alpha=0.3, which='both')  # minor lines only where a log axis has minor ticks
    return fig, axes


def time_scale(span_s: float) -> Tuple[float, str]:
    """Return (seconds per unit, unit) of a time axis: minutes for runs over 10 minutes."""
    return (60.0, 'min') if span_s > 600.0 else (1.0, 's')


def _series(monitor: Mapping[str, Any], name: str, scale: float) -> tuple:
    pairs = np.asarray(monitor['series'].get(name) or np.zeros((0, 2)), dtype=float)
    return pairs[:, 0] / scale, pairs[:, 1]


def _time_axis(monitor: Mapping[str, Any]) -> tuple:
    times = [p[0] for values in monitor['series'].values() for p in values]
    return time_scale((max(times) - min(times)) if times else 0.0)


def plot_variance(monitor: Mapping[str, Any], units: str) -> Figure:
    """Return the MD / CD / residual variances of the window against time."""
    scale, unit = _time_axis(monitor)
    fig, (ax,) = figure()
    for name, label, color in (('md_variance', 'MD', 'tab:orange'),
                               ('cd_variance', 'CD', 'tab:blue'),
                               ('residual_variance', 'residual', 'tab:gray')):
        t, v = _series(monitor, name, scale)
        ax.semilogy(t, np.maximum(v, 1e-300), color=color, lw=1.4, label=label)
    ax.set(xlabel=f'time [{unit}]', ylabel=f'variance [{units}$^2$]',
           title='Variance of the sliding window: MD, CD, residual (TAPPI TIP 1101)')
    ax.legend(loc='upper right')
    return fig


def plot_spectrum(spectrum: Mapping[str, Any], units: str) -> Figure:
    """Return the last profile's spatial power spectrum with the controllable cut-off."""
    freqs = np.asarray(spectrum['cycles_per_lane'], dtype=float)
    power = np.asarray(spectrum['power'], dtype=float)
    fig, (ax,) = figure()
    ax.semilogy(freqs[1:], np.maximum(power[1:], 1e-300), color='tab:blue', lw=1.0)
    cutoff = spectrum.get('cutoff')
    if isinstance(cutoff, float) and np.isfinite(cutoff):
        ax.axvline(cutoff, color='tab:red', ls='--', lw=1.2,
                   label=f'controllable cut-off {cutoff:.3g} cycles/lane')
        ax.axvspan(0.0, cutoff, color='tab:green', alpha=0.08, label='controllable band')
        ax.legend(loc='upper right')
    ax.set(xlabel='spatial frequency [cycles/lane]', ylabel=f'power [{units}$^2$]',
           title='Spatial power spectrum of the last profile')
    return fig


def plot_cusum(monitor: Mapping[str, Any], units: str) -> Figure:
    """Return the scan 2-sigma and the CUSUM statistic with its threshold and alarm."""
    scale, unit = _time_axis(monitor)
    fig, (top, bottom) = figure(2)
    top.plot(*_series(monitor, 'scan_2sigma', scale), color='tab:blue', lw=1.4)
    baseline = monitor['final'].get('cusum_baseline')
    if isinstance(baseline, float):
        top.axhline(baseline, color='tab:green', ls='--', lw=1.0,
                    label=f'baseline {baseline:.3g} {units}')
        top.legend(loc='upper right')
    top.set(ylabel=f'scan 2-sigma [{units}]', title='CD 2-sigma and its CUSUM alarm')
    bottom.plot(*_series(monitor, 'cusum', scale), color='tab:purple', lw=1.4)
    if monitor.get('cusum_threshold') is not None:
        bottom.axhline(monitor['cusum_threshold'], color='tab:red', ls='--', lw=1.0,
                       label='alarm threshold h')
        bottom.legend(loc='upper left')
    if monitor.get('cusum_alarm_t_s') is not None:
        bottom.axvline(monitor['cusum_alarm_t_s'] / scale, color='tab:red', lw=1.2)
    bottom.set(ylabel=f'CUSUM [{units}]', xlabel=f'time [{unit}]')
    return fig


def plot_actuator_health(monitor: Mapping[str, Any]) -> Figure:
    """Return the picketing index and the model-mismatch indicator against time."""
    scale, unit = _time_axis(monitor)
    fig, (top, bottom) = figure(2)
    top.plot(*_series(monitor, 'picketing_index', scale), color='tab:orange', lw=1.4)
    top.set(ylabel='picketing index [-]', title='Actuator picketing and model mismatch')
    bottom.plot(*_series(monitor, 'mismatch', scale), color='tab:brown', lw=1.4)
    bottom.set(ylabel='model mismatch [-]', xlabel=f'time [{unit}]')
    return fig


def monitor_figures(monitor: Mapping[str, Any], units: str) -> Dict[str, Figure]:
    """Return the monitor's plots by file stem, for the figures the run allowed."""
    series = monitor.get('series', {})
    figures = {}
    if series.get('cd_variance'):
        figures['monitor_variance'] = plot_variance(monitor, units)
        figures['monitor_cusum'] = plot_cusum(monitor, units)
    if monitor.get('spectrum'):
        figures['monitor_spectrum'] = plot_spectrum(monitor['spectrum'], units)
    if series.get('picketing_index') or series.get('mismatch'):
        figures['monitor_actuators'] = plot_actuator_health(monitor)
    return figures
