"""
The plots of a ``predict`` report, for people (matplotlib's object API on the Agg canvas).

``profiles.png``: each measurement's profile before and after (predicted), across the machine
(mm when the model gives the bin width, else bins), with the on-sheet range shaded;
``setpoints.png``: each beam's zone positions before and after, with its limits.
"""

from pathlib import Path

from cd_control.predict.steady_state import Prediction
from cd_core.model import CdModel
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

__all__ = ['plot_prediction']


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def _profiles(model: CdModel, before: np.ndarray, result: Prediction, path: Path) -> None:
    fig = Figure(figsize=(9, 2.8 * len(model.measurements)))
    axes = fig.subplots(len(model.measurements), 1, squeeze=False)[:, 0]
    for ax, part, meas in zip(axes, model.measurement_slices(), model.measurements):
        scale = meas.bin_width_mm or 1.0
        where = np.arange(meas.n_bins) * scale
        sheet = meas.on_sheet
        ax.axvspan(meas.first * scale, meas.last * scale, color='0.93', label='sheet')
        ax.plot(where[sheet], before[part][sheet], lw=0.8,
                label=f'before, 2-sigma {2 * np.std(before[part][sheet]):.3g}')
        ax.plot(where[sheet], result.profile[part][sheet], lw=0.8,
                label=f'after ({result.strategy}), 2-sigma '
                      f'{2 * np.std(result.profile[part][sheet]):.3g}')
        ax.set_xlabel('cross direction [mm]' if meas.bin_width_mm else 'cross direction [bin]')
        ax.set_ylabel(f'{meas.name} [{meas.units or "units"}]')
        ax.legend(fontsize=8, loc='upper right')
    _save(fig, path)


def _setpoints(model: CdModel, positions: np.ndarray, result: Prediction, path: Path) -> None:
    fig = Figure(figsize=(9, 2.6 * len(model.beams)))
    axes = fig.subplots(len(model.beams), 1, squeeze=False)[:, 0]
    for ax, part, beam in zip(axes, model.beam_slices(), model.beams):
        zones = np.arange(1, beam.n_zones + 1)
        ax.step(zones, positions[part], where='mid', lw=0.8, label='before')
        ax.step(zones, result.setpoints[part], where='mid', lw=0.8,
                label=f'after: {int(np.count_nonzero(result.at_limit[part]))} at a limit')
        for bound in (beam.minimum, beam.maximum):
            if np.all(np.isfinite(bound)):
                ax.step(zones, bound, where='mid', color='grey', ls='--', lw=0.7)
        ax.set_xlabel(f'{beam.name} zone')
        ax.set_ylabel(f'position [{beam.units or "units"}]')
        ax.legend(fontsize=8, loc='upper right')
    _save(fig, path)


def plot_prediction(out: Path, model: CdModel, profile: np.ndarray, positions: np.ndarray,
                    result: Prediction) -> None:
    """Write ``profiles.png`` and ``setpoints.png`` into ``out``."""
    _profiles(model, np.asarray(profile, dtype=float), result, Path(out) / 'profiles.png')
    _setpoints(model, np.asarray(positions, dtype=float), result, Path(out) / 'setpoints.png')
