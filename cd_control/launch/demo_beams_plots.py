"""
The plots of ``demo --scenario moisture_two_beams``, for people (matplotlib on the Agg canvas).

``profiles.png``: the measured profile before and each loop's profile after, simulated (line)
and predicted (dashed); ``setpoints.png``: each beam's positions before and after per loop, with
the limits; ``two_sigma.png``: the 2-sigma of each loop against time with its prediction.
"""

from pathlib import Path
from typing import Any, Dict

from cd_core.model import CdModel
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

__all__ = ['write_plots']


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def write_plots(out: Path, model: CdModel, start: Dict[str, np.ndarray],
                predicted: Dict[str, Any], loops: Dict[str, Dict[str, Any]],
                sample_time_s: float) -> None:
    """Write profiles.png, setpoints.png and two_sigma.png into ``out``."""
    meas = model.measurements[0]
    sheet = meas.on_sheet
    where = np.arange(meas.n_bins) * (meas.bin_width_mm or 1.0)
    fig = Figure(figsize=(9, 2.4 * (len(loops) + 1)))
    axes = fig.subplots(len(loops) + 1, 1, sharex=True, sharey=True)
    axes[0].plot(where[sheet], start['profile'][:meas.n_bins][sheet], lw=0.8)
    axes[0].set_title(f"before: 2-sigma {2 * np.std(start['profile'][:meas.n_bins][sheet]):.3f}"
                      f' {meas.units}', fontsize=9)
    for ax, (name, loop) in zip(axes[1:], loops.items()):
        ax.plot(where[sheet], loop['profile'][:meas.n_bins][sheet], lw=0.8, label='simulated')
        ax.plot(where[sheet], predicted[name].profile[:meas.n_bins][sheet], '--', lw=0.8,
                label='predicted')
        ax.set_title(f"after, {name}: 2-sigma {loop['two_sigma'][0]:.3f} {meas.units}",
                     fontsize=9)
        ax.legend(fontsize=7, loc='upper right')
    for ax in axes:
        ax.set_ylabel(f'{meas.name} [{meas.units}]')
    axes[-1].set_xlabel('cross direction [mm]' if meas.bin_width_mm else 'cross direction [bin]')
    _save(fig, Path(out) / 'profiles.png')

    fig = Figure(figsize=(9, 2.6 * len(model.beams)))
    axes = fig.subplots(len(model.beams), 1, squeeze=False)[:, 0]
    for ax, part, beam in zip(axes, model.beam_slices(), model.beams):
        zones = np.arange(1, beam.n_zones + 1)
        ax.step(zones, start['positions'][part], where='mid', lw=1.2, color='k', label='before')
        for name, loop in loops.items():
            ax.step(zones, loop['setpoints'][part], where='mid', lw=0.8, label=name)
        ax.set_xlabel(f'{beam.name} zone')
        ax.set_ylabel(f'position [{beam.units}]')
        ax.legend(fontsize=7, loc='upper right')
    _save(fig, Path(out) / 'setpoints.png')

    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    for name, loop in loops.items():
        minutes = np.arange(len(loop['history'])) * sample_time_s / 60.0
        line, = ax.plot(minutes, loop['history'], lw=1.0, label=f'{name} (simulated)')
        ax.axhline(2 * np.std(predicted[name].profile[:meas.n_bins][sheet]), ls='--', lw=0.8,
                   color=line.get_color(), label=f'{name} (predicted)')
    ax.set_xlabel('time [min]')
    ax.set_ylabel(f'2-sigma of {meas.name} [{meas.units}]')
    ax.legend(fontsize=7)
    _save(fig, Path(out) / 'two_sigma.png')
