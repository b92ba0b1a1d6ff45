"""
The plots of an identification report, for people (matplotlib's object API on the Agg canvas).

``responses.png``: measured against fitted response at bumped actuators; ``mapping.png``:
the centres found from the bumps against the fitted mapping, and their residuals from it;
``step_response.png``: the identified step response in time, with the measured response of
the strongest bump;
``residuals.png``: the residual profiles (time x lane) and their 2-sigma over time.

A multi-beam identification (:func:`write_multi_plots`) draws the first three per identified
pair, ``<measurement>_<beam>_responses.png`` and so on (lanes are the measurement's bins), and
``pairs.png``: every pair's identified step response on the grid of measurements x beams, the
``response: none`` pairs marked with the test's reason.
"""

from pathlib import Path
import textwrap
from typing import Callable, Dict, List

from cd_identify.dynamics import fopdt_state
from cd_identify.identify import Identification, uniform_centres
from cd_identify.multi import MultiIdentification
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

__all__ = ['write_identification_plots', 'write_multi_plots']

#: Most bumped actuators drawn in responses.png.
MAX_PANELS = 12


def _responses(ident: Identification, units: Dict[str, str], path: Path) -> None:
    sp, win = ident.spatial, ident.spatial.windows
    rows = np.unique(np.linspace(0, win.actuators.size - 1,
                                 min(MAX_PANELS, win.actuators.size)).astype(int))
    cols = 4 if rows.size > 4 else rows.size
    n_rows = -(-rows.size // cols)
    fig = Figure(figsize=(3.2 * cols, 2.4 * n_rows))
    axes = fig.subplots(n_rows, cols, squeeze=False, sharey=True)
    for ax, row in zip(axes.ravel(), rows):
        keep = win.mask[row]
        lanes = win.anchor[row] + win.offsets[keep]
        ax.plot(lanes, win.values[row, keep], '.', ms=3, label='measured')
        fine = np.linspace(lanes.min(), lanes.max(), 200)
        ax.plot(fine, sp.gains[row] * sp.shape(fine - sp.centres[row]), '-', label='fitted')
        ax.set_title(f'actuator {win.actuators[row]}', fontsize=9)
        ax.set_xlabel('lane')
    for ax in axes.ravel()[rows.size:]:
        ax.axis('off')
    for ax in axes[:, 0]:
        ax.set_ylabel(f"response [{units['measurement']} per {units['actuator']}]", fontsize=7)
    axes.ravel()[0].legend(fontsize=8)
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def _mapping(ident: Identification, path: Path) -> None:
    """Centres found against the fitted mapping (top) and their residuals from it (bottom)."""
    sp, mp, n = ident.spatial, ident.mapping, ident.data.n_actuators
    fig = Figure(figsize=(7, 6))
    top, bottom = fig.subplots(2, 1, sharex=True)
    index = np.arange(n)
    top.plot(index, uniform_centres(n, ident.data.n_lanes), '--', color='grey',
             label='uniform over the scan')
    top.plot(index, mp.centres, '-', label=f'fitted ({mp.kind})')
    top.errorbar(sp.actuators, sp.centres, yerr=2 * np.nan_to_num(sp.centres_se), fmt='.',
                 ms=4, label='found from the bumps (2 se)')
    top.set_ylabel('centre lane')
    top.legend(fontsize=8)
    band = 2 * np.nan_to_num(mp.centres_se)
    bottom.fill_between(index, -band, band, color='C0', alpha=0.2, label='fitted (2 se)')
    bottom.axhline(0.0, color='C0', lw=0.8)
    bottom.errorbar(sp.actuators, sp.centres - mp.centres[sp.actuators],
                    yerr=2 * np.nan_to_num(sp.centres_se), fmt='.', ms=4, color='C1',
                    label='found - fitted (2 se)')
    bottom.set_xlabel('actuator index')
    bottom.set_ylabel('found - fitted [lanes]')
    bottom.set_title(f'RMS {mp.rms_residual_lanes:.3f} lanes', fontsize=9)
    bottom.legend(fontsize=8)
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def _unit_step(ident: Identification, samples: int = 60) -> tuple:
    """Return the times (min) and the identified p(t) step response."""
    dyn, t_s = ident.dynamics, ident.data.sample_time_s
    k = np.arange(samples)
    return k * t_s / 60.0, fopdt_state(np.ones((k.size, 1)), dyn.theta_s, dyn.tau_s, t_s)[:, 0]


def _step(ident: Identification, units: Dict[str, str], path: Path) -> None:
    data, dyn = ident.data, ident.dynamics
    t_s = data.sample_time_s
    minutes, step = _unit_step(ident)
    g = int(np.argmax(np.max(np.abs(ident.responses), axis=0)))
    lane = int(np.argmax(np.abs(ident.responses[:, g])))
    drive = fopdt_state(ident.excitation.signals[:, [g]], dyn.theta_s, dyn.tau_s, t_s)[:, 0]
    y = data.profiles[:, lane]
    fig = Figure(figsize=(10, 3.6))
    left, right = fig.subplots(1, 2)
    left.step(minutes, step, where='post')
    left.set_xlabel('time after a unit step [min]')
    left.set_ylabel('p(t) step response [-]')
    left.set_title(f'theta = {dyn.theta_s:.1f} s, tau = {dyn.tau_s:.1f} s',
                   fontsize=9)
    t_min = np.arange(data.n_samples) * t_s / 60.0
    right.plot(t_min, y - y[0], '.', ms=3, label=f'measured, lane {lane}')
    right.plot(t_min, ident.responses[lane, g] * drive, '-', label='model, this signal only')
    right.set_xlabel('time [min]')
    right.set_ylabel(f"profile change [{units['measurement']}]")
    right.legend(fontsize=8)
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def _residuals(ident: Identification, units: Dict[str, str], path: Path) -> None:
    data, dyn = ident.data, ident.dynamics
    z = fopdt_state(ident.excitation.signals, dyn.theta_s, dyn.tau_s, data.sample_time_s)
    fitted = z @ ident.responses.T
    residual = data.profiles - fitted
    residual = residual - residual.mean(axis=0)
    t_min = np.arange(data.n_samples) * data.sample_time_s / 60.0
    fig = Figure(figsize=(8, 6))
    top, bottom = fig.subplots(2, 1, sharex=True)
    limit = float(np.percentile(np.abs(residual), 99)) or 1.0
    image = top.imshow(residual.T, aspect='auto', origin='lower', cmap='RdBu_r',
                       vmin=-limit, vmax=limit, extent=(t_min[0], t_min[-1], 0, data.n_lanes))
    fig.colorbar(image, ax=top, label=f"residual [{units['measurement']}]")
    top.set_ylabel('lane')
    bottom.plot(t_min, 2.0 * residual.std(axis=1))
    bottom.set_xlabel('time [min]')
    bottom.set_ylabel(f"residual 2-sigma [{units['measurement']}]")
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def _draw_all(out_dir: Path, prefix: str,
              plots: Dict[str, Callable[[Path], None]]) -> List[str]:
    names = []
    for name, draw in plots.items():
        draw(Path(out_dir) / (prefix + name))
        names.append(prefix + name)
    return names


def write_identification_plots(ident: Identification, out_dir: Path,
                               units: Dict[str, str]) -> List[str]:
    """Draw the four plots into ``out_dir``; return their file names."""
    return _draw_all(out_dir, '', {'responses.png': lambda p: _responses(ident, units, p),
                                   'mapping.png': lambda p: _mapping(ident, p),
                                   'step_response.png': lambda p: _step(ident, units, p),
                                   'residuals.png': lambda p: _residuals(ident, units, p)})


def _pairs(result: MultiIdentification, units: Callable[[str, str], Dict[str, str]],
           path: Path) -> None:
    """Every pair's step response (measurement rows, beam columns); none pairs marked."""
    beams, measurements = list(result.beams), list(result.measurements)
    fig = Figure(figsize=(3.6 * len(beams), 2.6 * len(measurements)))
    axes = fig.subplots(len(measurements), len(beams), squeeze=False, sharex=True)
    for pair in result.pairs:
        ax = axes[measurements.index(pair.measurement), beams.index(pair.beam)]
        ax.set_title(f'{pair.measurement} / {pair.beam}', fontsize=9)
        if pair.ident is None:
            ax.text(0.5, 0.5, 'response: none\n' + textwrap.fill(pair.reason, 48),
                    ha='center', va='center', fontsize=6, transform=ax.transAxes)
            ax.set_facecolor('0.92')
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        minutes, step = _unit_step(pair.ident)
        peak = float(np.max(np.abs(pair.ident.model().interaction_matrix())))
        dyn = pair.ident.dynamics
        ax.step(minutes, step * peak, where='post',
                label=f'theta {dyn.theta_s:.1f} s, tau {dyn.tau_s:.1f} s')
        shown = units(pair.measurement, pair.beam)
        ax.set_ylabel(f"largest response [{shown['measurement']} per {shown['actuator']}]",
                      fontsize=6)
        ax.legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel('time after a unit step [min]')
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def write_multi_plots(result: MultiIdentification, out_dir: Path,
                      units: Callable[[str, str], Dict[str, str]]) -> List[str]:
    """
    Draw ``pairs.png`` and each identified pair's plots into ``out_dir``; return the names.

    ``units(measurement, beam)`` gives a pair's ``actuator`` and ``measurement`` units.
    """
    names = _draw_all(out_dir, '', {'pairs.png': lambda p: _pairs(result, units, p)})
    for pair in result.pairs:
        ident, shown = pair.ident, units(pair.measurement, pair.beam)
        if ident is None:
            continue
        names += _draw_all(out_dir, f'{pair.measurement}_{pair.beam}_', {
            'responses.png': lambda p: _responses(ident, shown, p),
            'mapping.png': lambda p: _mapping(ident, p),
            'step_response.png': lambda p: _step(ident, shown, p)})
    return names
