"""
Read a rosbag2 bag of a CD control run and compute its figures of merit; no rclpy, no plots.

The bag is read by :mod:`cd_control.bags.reader` (rosbags' ``AnyReader``; topics by relative name
under one namespace; times in seconds since the bag's first message).

Definitions (the keys of :func:`compute_metrics`'s dict, written as ``metrics.json``):

- ``open_loop_2sigma``, ``final_2sigma``: 2-sigma (:func:`cd_core.metrics.two_sigma`) of
  the first and the last profile; ``two_sigma_over_time``: ``[t_s, 2-sigma]`` per profile.
- ``settling_time_s``: from the first profile to the first sample after which 2-sigma stays
  within ``SETTLING_BAND`` (5 %) of the final 2-sigma.
- ``best_achievable_2sigma``: 2-sigma of (I - U_c U_c^T) d, d the last ``disturbance`` message
  (else the first profile), U_c the columns of the last ``design/U`` whose singular value is
  controlled: sigma_i > max(epsilon, max(m, n) eps sigma_1), the rule of
  :meth:`cd_design.svd.PlantSvd.controlled`; epsilon from ``--epsilon`` or the summary JSON.
  It is the bound of the nominal model: ``best_achievable.plant`` says so, and
  ``best_achievable.plant_uncertainty`` gives the perturbation the plant ran with (from
  ``plant_sim/status``); a perturbed plant has other output directions and another bound.
- ``max_actuator_excursion``: max |u|; ``max_bending``: max |u_{j-1} - 2 u_j + u_{j+1}| over
  every ``actuator_setpoints`` message.
- ``saturation``: from the ``saturated`` field of the ``controller/status`` JSON (a count, or
  a list of indices or flags).
- ``parameter_changes`` / ``parameter_declared``: ``lambda`` and ``epsilon`` values changed /
  declared in ``/parameter_events``, with node name and time.
- ``monitor``: the figures of ``cd_monitor`` (:mod:`cd_control.monitor.figures`) replayed over the
  run: ``final`` (last values, with the per-mode ``gain_ratio``), ``series`` (``[t_s, value]``
  per figure), ``cusum_alarm_t_s``, ``cusum_threshold`` and the last profile's ``spectrum``.

Whatever cannot be computed is ``None`` with the reason in ``notes``.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from cd_control.bags.reader import (BagData, BagError, Design, find_topics, ParameterChange,
                                    read_bag, ROLES)
from cd_control.monitor.performance import MonitorDesign, replay
from cd_core.limits import bending
from cd_core.metrics import best_achievable, two_sigma
from cd_design.svd import controlled_modes
import numpy as np

__all__ = ['Analysis', 'BagData', 'BagError', 'Design', 'ParameterChange', 'ROLES',
           'SETTLING_BAND', 'analyze', 'compute_metrics', 'find_topics',
           'max_bending', 'read_bag', 'settling_time', 'true_plant_steady_state']

#: Settling band, relative to the final 2-sigma.
SETTLING_BAND = 0.05


@dataclass
class Analysis:
    """A bag's data, its metrics, and the best achievable profile (None if not computed)."""

    data: BagData
    metrics: Dict[str, Any]
    best_profile: Optional[np.ndarray]
    controlled: Optional[np.ndarray]


def settling_time(t_s: np.ndarray, values: np.ndarray,
                  band: float = SETTLING_BAND) -> Optional[float]:
    """Return the time from t_s[0] until values stay within band x |final| of the final one."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return None
    outside = np.flatnonzero(np.abs(values - values[-1]) > band * abs(values[-1]))
    return 0.0 if outside.size == 0 else float(t_s[outside[-1] + 1] - t_s[0])


def max_bending(u: np.ndarray) -> float:
    """Return max |u_{j-1} - 2 u_j + u_{j+1}| over the rows of u (0 for fewer than 3 columns)."""
    u = np.atleast_2d(np.asarray(u, dtype=float))
    return float(np.abs(bending(u.T)).max()) if u.shape[1] >= 3 else 0.0


def _saturation(status: List[Tuple[float, Dict[str, Any]]]) -> Optional[Dict[str, Any]]:
    counts = []
    for _, entry in status:
        value = entry.get('saturated')
        if isinstance(value, bool) or isinstance(value, (int, float)):
            counts.append(int(value))
        elif isinstance(value, list):
            flags = all(isinstance(v, bool) for v in value)
            counts.append(int(sum(value)) if flags else len(value))
    if not counts:
        return None
    return {'samples': len(counts), 'samples_saturated': int(np.count_nonzero(counts)),
            'max_saturated': max(counts), 'final_saturated': counts[-1],
            'total_saturated': int(sum(counts))}


def _best(data: BagData, epsilon: Optional[float], info: Dict[str, Any],
          notes: List[str]) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    design = data.design
    if design.u is None or design.sigma is None:
        notes.append('best achievable 2-sigma skipped: no design/U and design/sigma recorded')
        return None, None
    source = 'option --epsilon'
    if epsilon is None:
        epsilon, source = design.summary.get('epsilon'), 'design/summary'
    if not isinstance(epsilon, (int, float)) or isinstance(epsilon, bool):
        notes.append('best achievable 2-sigma skipped: no epsilon in design/summary '
                     '(give --epsilon)')
        return None, None
    u, sigma = design.u, design.sigma.ravel()
    m = data.values('profile').shape[1]
    if u.ndim != 2 or u.shape != (m, sigma.size):
        notes.append(f'best achievable 2-sigma skipped: design/U is {u.shape}, expected '
                     f'({m}, {sigma.size}) for {m} lanes and {sigma.size} singular values')
        return None, None
    n = design.v.shape[0] if design.v is not None and design.v.ndim == 2 else m
    mask = controlled_modes(sigma, epsilon, (m, n))
    if 'disturbance' in data.series and data.values('disturbance').shape[1] == m:
        d, d_source = data.values('disturbance')[-1], 'last disturbance message'
    else:
        d, d_source = data.values('profile')[0], 'first profile'
    info.update(epsilon=float(epsilon), epsilon_source=source,
                n_controlled=int(mask.sum()), disturbance_source=d_source)
    if source == 'design/summary':
        for change in data.changes:
            if change.name.split('.')[-1] == 'epsilon' and change.value != epsilon:
                notes.append(f'{change.node} set epsilon = {change.value} at {change.t_s:.1f} '
                             f's; best achievable uses {epsilon} (choose with --epsilon)')
    nominal = best_achievable(d, u[:, mask])
    true = _true_plant_best(data, d, mask, info, notes)
    if true is not None:
        info['nominal_best_achievable_2sigma'] = two_sigma(nominal)
        return true, mask
    return nominal, mask


def true_plant_steady_state(gain: np.ndarray, d: np.ndarray, u_c: np.ndarray,
                            v_c: np.ndarray) -> np.ndarray:
    """
    Return the steady-state profile an integrating SVD controller leaves on a true plant.

    The controlled modes integrate U_c^T y to zero with moves in span(V_c): y = d + G V_c a
    with U_c^T y = 0, so a = -(U_c^T G V_c)^-1 U_c^T d (least squares if singular). With
    G = U Sigma V^T (the nominal plant) this is (I - U_c U_c^T) d, the nominal bound.
    """
    directions = gain @ v_c
    coef = np.linalg.lstsq(u_c.T @ directions, -(u_c.T @ d), rcond=None)[0]
    return d + directions @ coef


def _true_plant_best(data: BagData, d: np.ndarray, mask: np.ndarray, info: Dict[str, Any],
                     notes: List[str]) -> Optional[np.ndarray]:
    """Return the true plant's best profile if the bag has its gain; say whose bound it is."""
    kinds = {s.get('uncertainty') for _, s in data.plant_status if 'uncertainty' in s}
    info['plant_uncertainty'] = (sorted(kinds)[0] if len(kinds) == 1 else sorted(kinds)) \
        if kinds else 'unknown (no plant_sim/status with uncertainty)'
    info['plant'] = 'nominal model (the design U columns)'
    gain, v = data.true_gain, data.design.v
    m = d.size
    if gain is not None and v is not None and gain.shape == (m, v.shape[0]):
        info['plant'] = 'true plant (steady-state gain from plant_sim/true_gain)'
        return true_plant_steady_state(gain, d, data.design.u[:, mask], v[:, mask])
    perturbed = sorted(k for k in kinds if k != 'none')
    if perturbed:
        notes.append(f"best achievable is the nominal model's bound; the plant ran with "
                     f"uncertainty {', '.join(perturbed)}, but the bag has no usable "
                     'plant_sim/true_gain (and design/V) for the own bound of the true plant')
    return None


def _monitor(data: BagData, epsilon: Optional[float], notes: List[str]) -> Dict[str, Any]:
    """Replay the performance monitor (cd_monitor's figures) over the recorded run."""
    design, d = None, data.design
    if d.u is not None and d.v is not None and d.sigma is not None:
        summary = dict(d.summary)
        if epsilon is not None:
            summary['epsilon'] = epsilon
        try:
            design = MonitorDesign(d.u, d.v, d.sigma, summary)
        except ValueError as err:
            notes.append(f'monitor without a design (no cut-off, no mismatch): {err}')
    else:
        notes.append('monitor without a design (no cut-off, no mismatch): design/U, V or '
                     'sigma not recorded')
    if 'actuator_positions' not in data.series:
        notes.append('monitor: no actuator_positions recorded (no picketing, no mismatch)')
    return replay(data.times('profile'), data.values('profile'),
                  data.times('actuator_positions'), data.values('actuator_positions'), design)


def compute_metrics(data: BagData, epsilon: Optional[float] = None
                    ) -> Tuple[Dict[str, Any], Optional[np.ndarray], Optional[np.ndarray]]:
    """
    Return the metrics dict, the best achievable profile and the controlled-mode mask.

    Parameters
    ----------
    data : BagData
        From :func:`read_bag`.
    epsilon : float, optional
        Threshold of the controlled modes; the design summary's by default.

    """
    notes = list(data.notes)
    t, profiles = data.times('profile'), data.values('profile')
    sigmas = np.array([two_sigma(p) for p in profiles])
    info: Dict[str, Any] = {}
    best, mask = _best(data, epsilon, info, notes)
    setpoints = data.values('actuator_setpoints')
    if not setpoints.size:
        notes.append('actuator metrics skipped: no actuator_setpoints recorded')
    saturation = _saturation(data.status)
    if saturation is None:
        notes.append("saturation skipped: no 'saturated' field in controller/status")
    metrics = {
        'bag': str(data.path), 'topics': dict(data.topics), 'start_time_ns': int(data.start_ns),
        'duration_s': data.duration_s, 'n_profiles': int(profiles.shape[0]),
        'n_lanes': int(profiles.shape[1]),
        'open_loop_2sigma': float(sigmas[0]), 'final_2sigma': float(sigmas[-1]),
        'best_achievable_2sigma': None if best is None else two_sigma(best),
        'best_achievable': info,
        'two_sigma_over_time': [[float(a), float(b)] for a, b in zip(t, sigmas)],
        'settling_time_s': settling_time(t, sigmas), 'settling_band': SETTLING_BAND,
        'max_actuator_excursion': float(np.abs(setpoints).max()) if setpoints.size else None,
        'max_bending': max_bending(setpoints) if setpoints.size else None,
        'saturation': saturation,
        'parameter_changes': [vars(c) for c in data.changes],
        'parameter_declared': [vars(c) for c in data.declared],
        'monitor': _monitor(data, epsilon, notes),
        'notes': notes}
    return metrics, best, mask


def analyze(path: Path, namespace: Optional[str] = None,
            epsilon: Optional[float] = None) -> Analysis:
    """Read a bag and compute its metrics (see the module docstring); raises BagError."""
    data = read_bag(path, namespace)
    metrics, best, mask = compute_metrics(data, epsilon)
    return Analysis(data, metrics, best, mask)
