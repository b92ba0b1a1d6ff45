"""
Before/after plots of a model's profiles and setpoints, for people (matplotlib on Agg).

:func:`plot_profiles`: each measurement's profile before and after, across the machine (mm when
the model gives the bin width, else bins), with the on-sheet range shaded; :func:`plot_setpoints`:
each beam's zone positions before and after, with its limits. ``predict`` writes both
(:func:`plot_prediction`), ``demo --scenario moisture_two_beams`` one curve per loop.
"""

from pathlib import Path
from typing import Dict

from cd_control.predict.steady_state import Prediction
from cd_core.metrics import two_sigma
from cd_core.model import CdModel
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

__all__ = ['plot_prediction', 'plot_profiles', 'plot_setpoints', 'save']


def save(fig: Figure, path: Path) -> None:
    """Lay out and write a figure (PNG, 90 dpi)."""
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)


def plot_profiles(path: Path, model: CdModel, before: np.ndarray,
                  after: Dict[str, np.ndarray]) -> None:
    """Write each measurement's profile before and after (label -> stacked profile)."""
    fig = Figure(figsize=(9, 2.8 * len(model.measurements)))
    axes = fig.subplots(len(model.measurements), 1, squeeze=False)[:, 0]
    for ax, part, meas in zip(axes, model.measurement_slices(), model.measurements):
        scale = meas.bin_width_mm or 1.0
        where, sheet = np.arange(meas.n_bins) * scale, meas.on_sheet
        ax.axvspan(meas.first * scale, meas.last * scale, color='0.93', label='sheet')
        for label, profile in {'before': before, **after}.items():
            ax.plot(where[sheet], profile[part][sheet], lw=0.8,
                    label=f'{label}, 2-sigma {two_sigma(profile[part][sheet]):.3g}')
        ax.set(xlabel='cross direction [mm]' if meas.bin_width_mm else 'cross direction [bin]',
               ylabel=f'{meas.name} [{meas.units or "units"}]')
        ax.legend(fontsize=7, loc='upper right')
    save(fig, path)


def plot_setpoints(path: Path, model: CdModel, before: np.ndarray,
                   after: Dict[str, np.ndarray]) -> None:
    """Write each beam's positions before and after (label -> stacked setpoints), with limits."""
    fig = Figure(figsize=(9, 2.6 * len(model.beams)))
    axes = fig.subplots(len(model.beams), 1, squeeze=False)[:, 0]
    for ax, part, beam in zip(axes, model.beam_slices(), model.beams):
        zones = np.arange(1, beam.n_zones + 1)
        for label, setpoints in {'before': before, **after}.items():
            ax.step(zones, setpoints[part], where='mid', lw=0.8, label=label)
        for bound in (beam.minimum, beam.maximum):
            if np.all(np.isfinite(bound)):
                ax.step(zones, bound, where='mid', color='grey', ls='--', lw=0.7)
        ax.set(xlabel=f'{beam.name} zone', ylabel=f'position [{beam.units or "units"}]')
        ax.legend(fontsize=7, loc='upper right')
    save(fig, path)


def plot_prediction(out: Path, model: CdModel, profile: np.ndarray, positions: np.ndarray,
                    result: Prediction) -> None:
    """Write ``profiles.png`` and ``setpoints.png`` of a prediction into ``out``."""
    plot_profiles(Path(out) / 'profiles.png', model, np.asarray(profile, dtype=float),
                  {f'after ({result.strategy})': result.profile})
    at_limit = int(np.count_nonzero(result.at_limit))
    plot_setpoints(Path(out) / 'setpoints.png', model, np.asarray(positions, dtype=float),
                   {f'after: {at_limit} at a limit': result.setpoints})
