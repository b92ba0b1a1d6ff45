"""
The actuator-to-lane mapping from the fitted centres: edge offsets plus shrinkage.

The mapping of :mod:`cd_core.model_forms` is linear in its four coefficients (first and last
centre, bow, shrinkage), so it is a weighted linear least-squares fit to the measured centres
(weights 1 / se^2). What the data can carry decides what is fitted, and the result says so:

- 4 or more identified centres spread over at least half the actuators: all four terms;
- 2 or 3 centres (or bunched ones): the edge offsets only (a linear mapping), shrinkage and
  bow not identified;
- 1 centre: no mapping is fitted; the prior mapping is kept and the one measured offset from
  it is reported.

Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
from typing import List

from cd_core.model_forms import mapping_basis
import numpy as np

__all__ = ['MappingFit', 'fit_mapping']

#: Fewest centres for the full (bow and shrinkage) fit.
FULL_FIT_POINTS = 4


@dataclass
class MappingFit:
    """
    The identified mapping.

    Attributes
    ----------
    kind : str
        ``shrinkage`` (four terms), ``linear`` (edge offsets) or ``prior`` (not fitted).
    coefficients : numpy.ndarray
        first_centre_lane, last_centre_lane, bow, shrinkage (lanes).
    standard_errors : numpy.ndarray
        Of the coefficients (NaN for terms not fitted).
    centres : numpy.ndarray
        The mapping evaluated at every actuator (n,).
    rms_residual_lanes : float
        RMS of measured centres minus the mapping (NaN with fewer points than terms).
    notes : list of str
        What was not identified, in words.

    """

    kind: str
    coefficients: np.ndarray
    standard_errors: np.ndarray
    centres: np.ndarray
    rms_residual_lanes: float
    notes: List[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """Return the ``actuator_centres`` mapping of a model file."""
        first, last, bow, shrink = (float(c) for c in self.coefficients)
        return {'rule': 'shrinkage', 'first_centre_lane': first, 'last_centre_lane': last,
                'bow': bow, 'shrinkage': shrink}


def _prior_coefficients(prior: np.ndarray) -> np.ndarray:
    basis = mapping_basis(prior.size)
    coefficients, *_ = np.linalg.lstsq(basis, prior, rcond=None)
    return coefficients


def fit_mapping(actuators: np.ndarray, centres: np.ndarray, centres_se: np.ndarray,
                prior: np.ndarray) -> MappingFit:
    """
    Fit the mapping to the centres of the identified actuators.

    Parameters
    ----------
    actuators : numpy.ndarray
        Indices of the actuators with a measured centre.
    centres, centres_se : numpy.ndarray
        Measured centre lanes and standard errors.
    prior : numpy.ndarray
        The prior centres of all n actuators (e.g. the uniform mapping).

    """
    n = prior.size
    basis = mapping_basis(n)
    se = np.where(np.isfinite(centres_se) & (centres_se > 0), centres_se, np.nan)
    fallback = np.nanmedian(se) if np.any(np.isfinite(se)) else 1.0
    weights = 1.0 / np.where(np.isfinite(se), se, fallback)
    spread = (actuators.max() - actuators.min()) / max(n - 1, 1) if actuators.size else 0.0
    notes: List[str] = []
    if actuators.size >= FULL_FIT_POINTS and spread >= 0.5:
        terms, kind = [0, 1, 2, 3], 'shrinkage'
    elif actuators.size >= 2:
        terms, kind = [0, 1], 'linear'
        notes.append(f'mapping: {actuators.size} centres spanning {spread:.0%} of the sheet '
                     'identify the edge offsets only (a linear mapping); bow and shrinkage '
                     f'need >= {FULL_FIT_POINTS} centres spread over half the actuators')
    else:
        coefficients = _prior_coefficients(prior)
        offset = (float(centres[0] - prior[actuators[0]]) if actuators.size else float('nan'))
        notes.append(f'mapping not fitted: {actuators.size} identified centre(s) cannot '
                     f'determine a mapping; the prior is kept (measured offset of actuator '
                     f'{actuators.tolist()}: {offset:+.2f} lanes)')
        return MappingFit('prior', coefficients, np.full(4, np.nan), prior.copy(),
                          float('nan'), notes)
    design = basis[actuators][:, terms] * weights[:, None]
    coef, *_ = np.linalg.lstsq(design, centres * weights, rcond=None)
    full = np.zeros(4)
    full[terms] = coef
    residual = centres - basis[actuators] @ full
    dof = actuators.size - len(terms)
    standard = np.full(4, np.nan)
    if dof > 0:
        chi2 = float(np.sum((residual * weights) ** 2)) / dof
        cov = np.linalg.pinv(design.T @ design) * max(chi2, 1.0)
        standard[terms] = np.sqrt(np.diag(cov))
    rms = float(np.sqrt(np.mean(residual ** 2))) if dof > 0 else float('nan')
    mapped = basis @ full
    if np.any(np.diff(mapped) <= 0):
        notes.append('mapping fit is not increasing across the sheet; the prior is kept')
        return MappingFit('prior', _prior_coefficients(prior), np.full(4, np.nan), prior.copy(),
                          rms, notes)
    return MappingFit(kind, full, standard, mapped, rms, notes)
