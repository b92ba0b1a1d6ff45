"""
The sampled-loop figures of a design: what guards the loop that runs.

Every design reports, beside the paper's continuous analysis (``Design.mu_peak`` and friends),
the analysis of the loop as the node runs it: the largest closed-loop pole magnitude over all
controlled modes (:mod:`cd_design.sampled`), and the robust-performance and robust-stability mu
of the sampled mode loop up to Nyquist as the upper bound that holds for every stable LTI
perturbation of the weights (:mod:`cd_design.harmonic`, ``bound``: ``exact_lti_upper``). Beside
it, labelled, the analysis that holds the perturbation constant through the hold
(``constant_hold_*``): a lower bound of the same mu, so ``mu_gap`` (upper minus lower) says how
far the two can be apart. For the IMC methods it adds the sampled nominal lambda limit, the
fastest robustly stable lambda of both sampled analyses and the mu-optimal lambdas of the exact
bound and of the paper's continuous analysis. For ``full_block`` the uncertainty is a full block,
whose sampled mu is not computed here: the report says so in ``note`` and leaves the mu fields
empty (nominal stability is still checked).
"""

from dataclasses import asdict, dataclass
import math
from typing import Any, Dict, Mapping, Optional

from cd_core.lti import Lti
from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.frequency_grid import mu_peaks, plant_frequency_grid
from cd_design.harmonic import harmonic_peaks
from cd_design.sampled import SampledPlant, spectral_radii
from cd_design.sampled_tuning import sampled_loops
from cd_design.tuning import rs_peaks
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
        Robust-performance and robust-stability peaks of the sampled mode loop (refined), the
        upper bound that holds for LTI perturbations (``bound``).
    mu_peak_omega_rad_s, mu_rs_peak_omega_rad_s : float or None
        Where they are, rad/s (at most the Nyquist frequency pi / T).
    peak_at_grid_end : bool
        A peak lies at an end of the grid (the grid does not cover the worst frequency).
    nominal_lambda_limit_s, lambda_rs_limit_s : float or None
        IMC: the smallest lambda of a stable sampled loop; the fastest robustly stable one on
        the upper bound.
    lambda_star_s, continuous_lambda_star_s : float or None
        IMC: the lambda minimizing the upper bound, and the paper's continuous mu-optimal one.
    bound : str
        Which bound guards the loop: ``exact_lti_upper`` (:mod:`cd_design.harmonic`).
    constant_hold_mu_peak, constant_hold_mu_rs_peak : float or None
        The same peaks with Delta constant through the hold (a lower bound of the LTI mu).
    constant_hold_lambda_rs_limit_s : float or None
        IMC: the fastest robustly stable lambda of the constant-hold analysis.
    mu_gap : float or None
        mu_peak minus constant_hold_mu_peak: how far the upper and the lower bound are apart.
    estimator_alpha : float
        The scanner's MD/CD filter weight in the analysed loop (1: the whole profile measured).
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
    bound: str = 'exact_lti_upper'
    constant_hold_mu_peak: Optional[float] = None
    constant_hold_mu_rs_peak: Optional[float] = None
    constant_hold_lambda_rs_limit_s: Optional[float] = None
    mu_gap: Optional[float] = None
    estimator_alpha: float = 1.0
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
                     note: str = '', omega_rad_s: Optional[np.ndarray] = None,
                     estimator_alpha: float = 1.0) -> SampledReport:
    """
    Return the sampled figures of a mode bank: nominal stability of every mode, mu of the first.

    With k_i = k / sigma_i (IMC, DK) every mode loop is the same, so mu of the first controlled
    mode is every mode's; ``with_mu`` False (full_block) reports nominal stability alone. The
    mu fields are the exact LTI upper bound, the constant-hold analysis beside them.
    ``omega_rad_s``: the grid up to Nyquist (default: the plant's 400-point sampled grid);
    ``estimator_alpha``: the scanner's MD/CD filter in the loop (1: none).
    """
    plant = SampledPlant(theta_s, tau_s, bank.sample_time_s, estimator_alpha)
    rows = np.flatnonzero(controlled)
    radius = float(np.max(spectral_radii(
        plant, [unit_controller(bank, int(i), float(sigma[i])) for i in rows])))
    if not with_mu:
        return SampledReport(spectral_radius=float(radius), estimator_alpha=estimator_alpha,
                             note=note)
    first = int(rows[0])
    controller = unit_controller(bank, first, float(sigma[first]))
    omega = (plant_frequency_grid(theta_s, tau_s, bank.sample_time_s) if omega_rad_s is None
             else np.asarray(omega_rad_s, dtype=float))
    loops = sampled_loops(plant, [controller], weights)
    hold_rp, hold_rs = mu_peaks(loops, omega, 1)[0][0], rs_peaks(loops, omega, 1)[0]
    rp, rs = harmonic_peaks(plant, [controller, controller], weights, omega, (True, False))
    return SampledReport(spectral_radius=float(radius), mu_peak=rp.value,
                         mu_peak_omega_rad_s=rp.omega_rad_s, mu_rs_peak=rs.value,
                         mu_rs_peak_omega_rad_s=rs.omega_rad_s,
                         peak_at_grid_end=any(p.at_grid_end
                                              for p in (rp, rs, hold_rp, hold_rs)),
                         constant_hold_mu_peak=hold_rp.value,
                         constant_hold_mu_rs_peak=hold_rs.value,
                         mu_gap=rp.value - hold_rp.value, estimator_alpha=estimator_alpha,
                         note=note)
