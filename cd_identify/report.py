"""
The identification report as JSON-ready data: every parameter, its standard error, the fit.

Written by ``identify`` as ``identification.json`` beside the model file. Standard errors:
theta and tau from the curvature of the profiled residual; xi, a, b from the Jacobian of the
spatial fit (``null`` where the Jacobian does not determine one); gains and centres given the
shared shape; the mapping from its weighted least squares. Nothing here imports rclpy.
"""

import math
from typing import Any, Dict, Optional

from cd_identify.identify import Identification
import numpy as np

__all__ = ['compare_with', 'report_dict']


def _num(value: Any) -> Optional[float]:
    value = float(value)
    return value if math.isfinite(value) else None


def _list(values: np.ndarray) -> list:
    return [_num(v) for v in np.asarray(values, dtype=float).ravel()]


def _geometry(ident: Identification) -> Dict[str, Any]:
    """Return width and centres in mm when the lane width is known (else only the input)."""
    units = ident.options.units
    out: Dict[str, Any] = {'lane_width_mm': units.lane_width_mm,
                           'actuator_spacing_mm': units.actuator_spacing_mm}
    if units.lane_width_mm:
        out['width_mm'] = _num(ident.spatial.width_lanes * units.lane_width_mm)
        spacing = np.diff(ident.mapping.centres) * units.lane_width_mm
        out['centre_spacing_mm'] = {'min': _num(spacing.min()), 'max': _num(spacing.max())}
    return out


def report_dict(ident: Identification, units: Dict[str, str]) -> Dict[str, Any]:
    """Return the report of an identification (see the module docstring)."""
    data, dyn, sp, mp = ident.data, ident.dynamics, ident.spatial, ident.mapping
    t_s = data.sample_time_s
    return {
        'data': {'n_samples': data.n_samples, 'n_lanes': data.n_lanes,
                 'n_actuators': data.n_actuators, 'sample_time_s': t_s,
                 'excitation_groups': [g.tolist() for g in ident.excitation.groups],
                 'drift_model': ident.drift},
        'units': units,
        'dynamics': {'theta_s': _num(dyn.theta_s), 'theta_samples': _num(dyn.theta_s / t_s),
                     'theta_se_s': _num(dyn.theta_se_s), 'tau_s': _num(dyn.tau_s),
                     'tau_se_s': _num(dyn.tau_se_s)},
        'response': {'form_written': ident.options.response,
                     'damped_cosine': {'width_lanes': _num(sp.width_lanes),
                                       'attenuation': _num(sp.attenuation),
                                       'divergence': _num(sp.divergence),
                                       'standard_errors': _list(sp.shape_se)},
                     'table': _list(sp.table), 'r_squared': _num(sp.r_squared)},
        'mapping': {'kind': mp.kind,
                    'coefficients': dict(zip(('first_centre_lane', 'last_centre_lane', 'bow',
                                              'shrinkage'), _list(mp.coefficients))),
                    'standard_errors': _list(mp.standard_errors),
                    'rms_residual_lanes': _num(mp.rms_residual_lanes),
                    'tests': {k: {n: _num(v) for n, v in t.items()}
                              for k, t in mp.tests.items()},
                    'centres': _list(mp.centres), 'centres_se': _list(mp.centres_se),
                    'measured': {'actuators': sp.actuators.tolist(),
                                 'centres': _list(sp.centres),
                                 'standard_errors': _list(sp.centres_se),
                                 'minus_fitted_lanes': _list(
                                     sp.centres - mp.centres[sp.actuators])}},
        'gains': {'actuators': sp.actuators.tolist(), 'values': _list(sp.gains),
                  'standard_errors': _list(sp.gains_se),
                  'peak_response_per_gain': _num(sp.shape(np.zeros(1))[0]),
                  'all': _list(ident.gains),
                  'identified': ident.gains_identified.tolist()},
        'geometry': _geometry(ident),
        'noise_std': _num(ident.noise_std),
        'quality': {k: _num(v) for k, v in ident.quality.items()},
        'not_identified': sp.weak,
        'notes': list(ident.notes)}


def compare_with(ident: Identification, true_model: Any) -> Dict[str, float]:
    """
    Return identified against true figures (a model with the same sizes).

    Keys: dead time (s, identified and true), tau (relative error), centres (RMS lanes over all
    actuators), gain (largest relative error of the peak response over the identified
    actuators).
    """
    sp = ident.spatial
    peak = ident.model().interaction_matrix()
    truth = true_model.interaction_matrix()
    cols = sp.actuators
    ident_peak, true_peak = np.max(np.abs(peak[:, cols]), axis=0), np.max(
        np.abs(truth[:, cols]), axis=0)
    return {'theta_s': ident.dynamics.theta_s, 'true_theta_s': true_model.theta_s,
            'tau_relative_error': ident.dynamics.tau_s / true_model.tau_s - 1.0,
            'centres_rms_lanes': float(np.sqrt(np.mean(
                (ident.mapping.centres - true_model.actuator_centres) ** 2))),
            'gain_max_relative_error': float(np.max(np.abs(ident_peak / true_peak - 1.0)))}
