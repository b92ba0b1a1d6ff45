"""
Plots of the design for people (axes labelled with units); matplotlib is loaded on first use.

Nothing a running node needs imports this module: ``design --offline`` loads it when it writes a
plot, so importing :mod:`cd_design.node` loads no matplotlib.
"""

from pathlib import Path
from typing import Optional, TYPE_CHECKING, Union

if TYPE_CHECKING:  # the sweep's module loads python-control; only its type is needed here
    from cd_design.full_block_sweep import EpsilonSweep

__all__ = ['plot_mu_against_epsilon']


def plot_mu_against_epsilon(sweep: 'EpsilonSweep', path: Union[str, Path],
                            title: Optional[str] = None) -> Path:
    """Write a PNG of mu and n_controlled against epsilon (matplotlib Agg, no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 4.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    keep = sweep.epsilon > 0
    ax.semilogx(sweep.epsilon[keep], sweep.mu[keep], 'o-', ms=2.5, color='C0',
                label='best shared-scale mu')
    ax.axhline(1.0, color='grey', lw=0.8, ls='--')
    ax.set(xlabel='epsilon: singular value threshold (units of P_CD)',
           ylabel='peak mu, full-block uncertainty (-)')
    ax.grid(True, which='both', lw=0.3)
    twin = ax.twinx()
    twin.semilogx(sweep.epsilon[keep], sweep.n_controlled[keep], color='C1', lw=1.0,
                  label='controlled modes')
    twin.set_ylabel('number of controlled modes (-)')
    ax.set_title(title or f'full-block mu against epsilon ({sweep.controller})')
    lines = ax.get_lines()[:1] + twin.get_lines()
    ax.legend(lines, [str(line.get_label()) for line in lines], loc='upper left', fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(str(path), format='png')
    return path
