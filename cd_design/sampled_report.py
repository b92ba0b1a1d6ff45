"""
The sampled-loop figures of a design (issue 11): what guards the loop that runs.

Every design reports, beside the paper's continuous analysis (``Design.mu_peak`` and friends),
the analysis of the loop as the node runs it (:mod:`cd_design.sampled`): the largest closed-loop
pole magnitude over all controlled modes, and the robust-performance and robust-stability mu of
the sampled mode loop up to Nyquist. For the IMC methods it adds the sampled nominal lambda
limit, the sampled fastest robustly stable lambda and both mu-optimal lambdas. For
``full_block`` the uncertainty is a full block, whose sampled mu is not computed here: the
report says so in ``note`` and leaves the mu fields empty (nominal stability is still checked).
"""

from dataclasses import asdict, dataclass
import math
from typing import Any, Dict, Mapping, Optional

from cd_core.lti import Lti
from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.sampled import SampledPlant, spectral_radii
from cd_design.sampled_tuning import analyse_sampled_loop
import numpy as np

__all__ = ['SampledReport', 'mode_loop_report', 'unit_controller']


@dataclass(frozen=True)
class SampledReport:
    """
    The sampled loop's figures (None where a figure does not apply).

    Attributes
    ----------
    spectral_radius : float
        max |closed-loop pole| over every controlled mode; < 1 is nominal stability.
    mu_peak, mu_rs_peak : float or None
        Robust-performance and robust-stability mu peaks of the sampled mode loop (refined).
    mu_peak_omega_rad_s, mu_rs_peak_omega_rad_s : float or None
        Where they are, rad/s (at most the Nyquist frequency pi / T).
    peak_at_grid_end : bool
        A peak lies at an end of the grid (the grid does not cover the worst frequency).
    nominal_lambda_limit_s, lambda_rs_limit_s : float or None
        IMC: the smallest lambda of a stable sampled loop; the fastest robustly stable one.
    lambda_star_s, continuous_lambda_star_s : float or None
        IMC: the mu-optimal lambda of the sampled loop and of the paper's continuous analysis.
    note : str
        What the report leaves out, and why.

    """

    spectral_radius: float
    mu_peak: Optional[float] = None
    mu_peak_omega_rad_s: Optional[float] = None
    mu_rs_peak: Optional[float] = None
    mu_rs_peak_omega_rad_s: Optional[float] = None
    peak_at_grid_end: bool = False
    nominal_lambda_limit_s: Optional[float] = None
    lambda_rs_limit_s: Optional[float] = None
    lambda_star_s: Optional[float] = None
    continuous_lambda_star_s: Optional[float] = None
    note: str = ''

    def to_dict(self) -> Dict[str, Any]:
        """Return the JSON-serializable mapping (None for what does not apply)."""
        return {key: (None if isinstance(value, float) and not math.isfinite(value) else value)
                for key, value in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> 'SampledReport':
        """Return the report of :meth:`to_dict` (unknown keys are an error)."""
        return cls(**dict(values))

    def with_lambdas(self, **lambdas: Optional[float]) -> 'SampledReport':
        """Return a copy with the IMC lambda fields set."""
        return SampledReport(**{**asdict(self), **lambdas})


def unit_controller(bank: SisoBank, row: int, sigma: float) -> Lti:
    """Return mode ``row``'s controller scaled back to sigma = 1 (k = sigma_i k_i, eq. 25)."""
    return Lti(bank.a[row], bank.b[row][:, None], sigma * bank.c[row][None, :],
               np.array([[sigma * bank.d[row]]]), bank.sample_time_s)


def mode_loop_report(bank: SisoBank, sigma: np.ndarray, controlled: np.ndarray, theta_s: float,
                     tau_s: float, weights: Weights, with_mu: bool = True,
                     note: str = '', omega_rad_s: Optional[np.ndarray] = None) -> SampledReport:
    """
    Return the sampled figures of a mode bank: nominal stability of every mode, mu of the first.

    With k_i = k / sigma_i (IMC, DK) every mode loop is the same, so mu of the first controlled
    mode is every mode's; ``with_mu`` False (full_block) reports nominal stability alone.
    ``omega_rad_s``: the grid up to Nyquist (default: the plant's 400-point sampled grid).
    """
    plant = SampledPlant(theta_s, tau_s, bank.sample_time_s)
    rows = np.flatnonzero(controlled)
    radius = float(np.max(spectral_radii(
        plant, [unit_controller(bank, int(i), float(sigma[i])) for i in rows])))
    if not with_mu:
        return SampledReport(spectral_radius=float(radius), note=note)
    first = int(rows[0])
    analysis = analyse_sampled_loop(plant, unit_controller(bank, first, float(sigma[first])),
                                    weights, omega_rad_s)
    return SampledReport(spectral_radius=float(radius), mu_peak=analysis.rp.value,
                         mu_peak_omega_rad_s=analysis.rp.omega_rad_s,
                         mu_rs_peak=analysis.rs.value,
                         mu_rs_peak_omega_rad_s=analysis.rs.omega_rad_s,
                         peak_at_grid_end=analysis.rp.at_grid_end or analysis.rs.at_grid_end,
                         note=note)
