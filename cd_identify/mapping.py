"""
The actuator-to-lane mapping from the measured centres: uniform, shrinkage with bow, or a list.

The mapping of :mod:`cd_core.model_forms` is linear in its four coefficients (first and last
centre, bow, shrinkage), so each candidate is a weighted linear least-squares fit to the
measured centres (weights 1 / se^2). The simplest candidate that fits is kept:

- ``uniform``: first and last centre (evenly spaced zones between them);
- ``shrinkage``: the four terms (needs >= 4 centres spread over at least half the actuators);
- ``list``: the measured centres themselves, the zones between them linearly interpolated and
  those beyond the outermost extrapolated with the end slopes.

A candidate fits when its weighted residual passes the chi-square test at
:data:`MAPPING_SIGNIFICANCE` or its RMS residual is below :data:`MAPPING_TOLERANCE_LANES`
(a misfit no design would notice, whatever the standard errors claim). With one centre no
mapping is fitted: the prior is kept and the measured offset reported. Every candidate's test
is reported. Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
from typing import Dict, List

from cd_core.model_forms import mapping_basis
import numpy as np
from scipy import stats

__all__ = ['MappingFit', 'fit_mapping']

#: Fewest centres for the full (bow and shrinkage) fit.
FULL_FIT_POINTS = 4
#: False-rejection probability of the test 'the centres lie on this mapping'.
MAPPING_SIGNIFICANCE = 1e-3
#: RMS residual (lanes) below which a mapping fits whatever its chi-square says.
MAPPING_TOLERANCE_LANES = 0.1


@dataclass
class MappingFit:
    """
    The identified mapping.

    Attributes
    ----------
    kind : str
        ``uniform``, ``shrinkage``, ``list`` or ``prior`` (not fitted).
    coefficients : numpy.ndarray
        first_centre_lane, last_centre_lane, bow, shrinkage (lanes) of the kept fit (for a
        list: the shrinkage fit closest to it).
    standard_errors : numpy.ndarray
        Of the coefficients (NaN for terms not fitted).
    centres : numpy.ndarray
        The mapping evaluated at every actuator (n,).
    centres_se : numpy.ndarray
        Standard error of the mapping at every actuator (n,), NaN where unknown.
    rms_residual_lanes : float
        RMS of measured centres minus the mapping (NaN with fewer points than terms).
    tests : dict
        Per candidate: ``chi2``, ``dof``, ``p`` and ``rms_lanes`` of its residual.
    notes : list of str
        What was not identified, in words.

    """

    kind: str
    coefficients: np.ndarray
    standard_errors: np.ndarray
    centres: np.ndarray
    centres_se: np.ndarray
    rms_residual_lanes: float
    tests: Dict[str, Dict[str, float]] = field(default_factory=dict)
    notes: List[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """Return the ``actuator_centres`` mapping of a model file."""
        if self.kind in ('list', 'prior'):
            return {'rule': 'list', 'centres': [float(c) for c in self.centres]}
        first, last, bow, shrink = (float(c) for c in self.coefficients)
        return {'rule': 'shrinkage', 'first_centre_lane': first, 'last_centre_lane': last,
                'bow': bow, 'shrinkage': shrink}


def _prior_coefficients(prior: np.ndarray) -> np.ndarray:
    basis = mapping_basis(prior.size)
    coefficients, *_ = np.linalg.lstsq(basis, prior, rcond=None)
    return coefficients


def _candidate(basis: np.ndarray, actuators: np.ndarray, centres: np.ndarray,
               weights: np.ndarray, terms: List[int]) -> dict:
    """Return one weighted least-squares fit: coefficients, their se, the mapping and test."""
    design = basis[actuators][:, terms] * weights[:, None]
    coef, *_ = np.linalg.lstsq(design, centres * weights, rcond=None)
    full = np.zeros(4)
    full[terms] = coef
    residual = centres - basis[actuators] @ full
    dof = actuators.size - len(terms)
    chi2 = float(np.sum((residual * weights) ** 2))
    standard, mapped_se = np.full(4, np.nan), np.full(basis.shape[0], np.nan)
    rms = float(np.sqrt(np.mean(residual ** 2))) if dof > 0 else float('nan')
    p = float(stats.chi2.sf(chi2, dof)) if dof > 0 else float('nan')
    if dof > 0:
        cov = np.linalg.pinv(design.T @ design) * max(chi2 / dof, 1.0)
        standard[terms] = np.sqrt(np.diag(cov))
        sub = basis[:, terms]
        mapped_se = np.sqrt(np.einsum('ij,jk,ik->i', sub, cov, sub))
    fits = dof > 0 and (p > MAPPING_SIGNIFICANCE or rms < MAPPING_TOLERANCE_LANES)
    return {'coef': full, 'se': standard, 'mapped': basis @ full, 'mapped_se': mapped_se,
            'rms': rms, 'fits': fits,
            'test': {'chi2': chi2, 'dof': dof, 'p': p, 'rms_lanes': rms}}


def _listed(n: int, actuators: np.ndarray, centres: np.ndarray, se: np.ndarray
            ) -> tuple:
    """Return the list mapping: measured centres, linear between, end slopes beyond."""
    index = np.arange(n, dtype=float)
    mapped = np.interp(index, actuators, centres)
    mapped_se = np.interp(index, actuators, se)
    for side, (a, b) in (('low', (0, 1)), ('high', (-1, -2))):
        slope = (centres[b] - centres[a]) / (actuators[b] - actuators[a])
        beyond = index < actuators[a] if side == 'low' else index > actuators[a]
        mapped[beyond] = centres[a] + slope * (index[beyond] - actuators[a])
    return mapped, mapped_se


def fit_mapping(actuators: np.ndarray, centres: np.ndarray, centres_se: np.ndarray,
                prior: np.ndarray) -> MappingFit:
    """
    Fit the mapping to the centres of the identified actuators.

    Parameters
    ----------
    actuators : numpy.ndarray
        Indices of the actuators with a measured centre (increasing).
    centres, centres_se : numpy.ndarray
        Measured centre lanes and standard errors.
    prior : numpy.ndarray
        The prior centres of all n actuators (kept when one centre cannot fit a mapping).

    """
    n = prior.size
    basis = mapping_basis(n)
    se = np.where(np.isfinite(centres_se) & (centres_se > 0), centres_se, np.nan)
    fallback = np.nanmedian(se) if np.any(np.isfinite(se)) else 1.0
    se = np.where(np.isfinite(se), se, fallback)
    weights = 1.0 / se
    spread = (actuators.max() - actuators.min()) / max(n - 1, 1) if actuators.size else 0.0
    notes: List[str] = []
    if actuators.size < 2:
        offset = (float(centres[0] - prior[actuators[0]]) if actuators.size else float('nan'))
        notes.append(f'mapping not fitted: {actuators.size} identified centre(s) cannot '
                     f'determine a mapping; the prior is kept (measured offset of actuator '
                     f'{actuators.tolist()}: {offset:+.2f} lanes)')
        return MappingFit('prior', _prior_coefficients(prior), np.full(4, np.nan),
                          prior.copy(), np.full(n, np.nan), float('nan'), {}, notes)
    candidates = {'uniform': _candidate(basis, actuators, centres, weights, [0, 1])}
    if actuators.size >= FULL_FIT_POINTS and spread >= 0.5:
        candidates['shrinkage'] = _candidate(basis, actuators, centres, weights, [0, 1, 2, 3])
    else:
        notes.append(f'mapping: {actuators.size} centres spanning {spread:.0%} of the sheet '
                     'cannot identify bow and shrinkage (they need >= '
                     f'{FULL_FIT_POINTS} centres spread over half the actuators)')
    tests = {k: c['test'] for k, c in candidates.items()}
    kind = next((k for k, c in candidates.items() if c['fits']), 'list')
    if kind == 'list':
        best = candidates['shrinkage' if 'shrinkage' in candidates else 'uniform']
        mapped, mapped_se = _listed(n, actuators, centres, se)
        rms = 0.0
        notes.append(f'mapping: neither {" nor ".join(candidates)} fits the centres (chi-square '
                     f'p <= {MAPPING_SIGNIFICANCE:g}, RMS >= {MAPPING_TOLERANCE_LANES:g} '
                     'lane); the measured centres are kept as a list, interpolated between')
        fit = MappingFit('list', best['coef'], best['se'], mapped, mapped_se, rms, tests, notes)
    else:
        c = candidates[kind]
        fit = MappingFit(kind, c['coef'], c['se'], c['mapped'], c['mapped_se'], c['rms'],
                         tests, notes)
    if np.any(np.diff(fit.centres) <= 0):
        notes.append(f'mapping fit ({kind}) is not increasing across the sheet; the prior is '
                     'kept')
        return MappingFit('prior', _prior_coefficients(prior), np.full(4, np.nan),
                          prior.copy(), np.full(n, np.nan), fit.rms_residual_lanes, tests,
                          notes)
    return fit
