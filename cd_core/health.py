"""
What each node's ``/diagnostics`` entry says: level, message and key-values (pure, no rclpy).

One function per node turns the node's own status (the dict of its JSON status topic) into a
:class:`Health`, the content of one diagnostic_msgs/DiagnosticStatus in the way
diagnostic_updater fills it: OK / WARN / ERROR, a one-line message naming the worst problem, and
string key-values. Rates (per wall second) come from two successive statuses; a count that grew
since the previous report (rejected inputs, held steps) raises a WARN for that report.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Dict, List, Mapping, Optional, Sequence

__all__ = ['ERROR', 'Health', 'LEVEL_NAMES', 'OK', 'STALE', 'WARN', 'controller_health',
           'design_health', 'grown', 'monitor_health', 'plant_health', 'rate',
           'recorder_health']

#: diagnostic_msgs/DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}


@dataclass
class Health:
    """One diagnostic entry: level, message and key-values (all values as text)."""

    level: int = OK
    message: str = 'OK'
    values: Dict[str, str] = field(default_factory=dict)

    def add(self, key: str, value: Any) -> None:
        """Add a key-value; floats with 6 significant digits, None as ``''``."""
        if value is None:
            text = ''
        elif isinstance(value, float):
            text = 'nan' if math.isnan(value) else f'{value:.6g}'
        else:
            text = str(value)
        self.values[key] = text

    def add_keys(self, status: Mapping[str, Any], keys: Sequence[str]) -> None:
        """Add ``status[key]`` for each key (None, shown as ``''``, where it is missing)."""
        for key in keys:
            self.add(key, status.get(key))

    def flag(self, level: int, message: str) -> None:
        """Raise the level to ``level`` (never lower it); the worst problem gives the message."""
        if level > self.level or (level == self.level and self.message == 'OK'):
            self.level, self.message = level, message
        elif level == self.level and level > OK:
            self.message = f'{self.message}; {message}'


def rate(key: str, status: Mapping[str, Any], previous: Optional[Mapping[str, Any]],
         elapsed_s: float) -> Optional[float]:
    """Return the growth of a counter per second between two statuses, or None."""
    if previous is None or not elapsed_s > 0:
        return None
    now, before = status.get(key), previous.get(key)
    if not isinstance(now, (int, float)) or not isinstance(before, (int, float)):
        return None
    return max(0.0, (now - before) / elapsed_s)


def grown(keys: Sequence[str], status: Mapping[str, Any],
          previous: Optional[Mapping[str, Any]]) -> List[str]:
    """Return the counters among ``keys`` that grew since the previous status."""
    if previous is None:
        return [k for k in keys if (status.get(k) or 0) > 0]
    return [k for k in keys if (status.get(k) or 0) > (previous.get(k) or 0)]


def plant_health(status: Mapping[str, Any], previous: Optional[Mapping[str, Any]],
                 elapsed_s: float) -> Health:
    """Return plant_sim's entry from its ``~/status`` dict (and the previous one)."""
    health = Health()
    health.add('state', status.get('lifecycle', 'active'))
    health.add_keys(status, ('mode', 'step', 'time_s', 'waiting', 'rejected_setpoints',
                             'held_steps', 'model'))
    health.add('steps_per_s', rate('step', status, previous, elapsed_s))
    if 'rejected_setpoints' in grown(['rejected_setpoints'], status, previous):
        health.flag(WARN, f"rejected actuator_setpoints ({status.get('last_rejection')})")
    if 'held_steps' in grown(['held_steps'], status, previous):
        health.flag(WARN, 'stale input: no setpoints in time, holding the actuators')
    if status.get('lifecycle', 'active') != 'active':
        health.flag(WARN, f"lifecycle state {status.get('lifecycle')}: not simulating")
    return health


def controller_health(status: Mapping[str, Any], previous: Optional[Mapping[str, Any]],
                      elapsed_s: float) -> Health:
    """
    Return a controller's entry from its ``controller/status`` dict (svd_ and mpc_controller).

    With the status's ``dead_time_compensation`` also ``compensation_theta_s``,
    ``compensation_beam_delay_samples`` and ``compensation_measurement_delay_samples``.
    """
    health = Health()
    state = str(status.get('state', ''))
    health.add('state', state)
    if 'lifecycle' in status:
        health.add('lifecycle', status['lifecycle'])
        if status['lifecycle'] != 'active':
            health.flag(WARN, f"lifecycle state {status['lifecycle']}: holding the actuators")
    health.add_keys(status, ('profile_2sigma', 'modes_controlled', 'lambda_s', 'epsilon', 'form',
                             'mu_rs', 'enabled', 'saturated', 'missing_lanes',
                             'rejected_profiles', 'rejected_designs', 're_anchored', 'samples'))
    health.add('samples_per_s', rate('samples', status, previous, elapsed_s))
    applied = status.get('dead_time_compensation') or {}  # the delays a controller applies
    for key in ('theta_s', 'beam_delay_samples', 'measurement_delay_samples'):
        health.add(f'compensation_{key}', applied.get(key))
    if state.startswith('stale') or state == 'no design yet':
        health.flag(ERROR, state)
    elif state.startswith('holding') or state.startswith('disabled') \
            or state.startswith('waiting'):
        health.flag(WARN, state)
    mu_rs = status.get('mu_rs')
    if isinstance(mu_rs, (int, float)) and not mu_rs < 1.0:
        health.flag(WARN, f'running tuning is not robustly stable: mu_rs = {mu_rs:.3f}')
    if (status.get('saturated') or 0) > 0:
        health.flag(WARN, f"{status['saturated']} actuator zones saturated")
    for key in grown(['rejected_profiles', 'rejected_designs'], status, previous):
        health.flag(WARN, f"{key.replace('_', ' ')} ({status.get('last_rejection')})")
    return health


def design_health(status: Mapping[str, Any], previous: Optional[Mapping[str, Any]],
                  elapsed_s: float) -> Health:
    """Return the design node's entry of the summary plus ``published`` (empty: no design)."""
    health = Health()
    health.add('published', status.get('published', 0))
    if not status.get('design_hash'):
        health.flag(ERROR, 'no design published')
        return health
    health.add_keys(status, ('method', 'lambda_s', 'epsilon', 'n_controlled', 'mu_peak',
                             'mu_rs_peak', 'design_hash'))
    # Robust performance slightly above 1 is the paper's own design (mu = 1.028): reported in
    # the values, not a fault. Robust stability lost is one.
    mu_rs = status.get('mu_rs_peak')
    if isinstance(mu_rs, (int, float)) and not mu_rs < 1.0:
        health.flag(ERROR, f'design is not robustly stable: mu_rs = {mu_rs:.3f}')
    return health


def recorder_health(status: Mapping[str, Any], previous: Optional[Mapping[str, Any]],
                    elapsed_s: float) -> Health:
    """Return the recorder's entry from its ``~/status`` dict."""
    health = Health()
    health.add('state', 'recording' if status.get('open_file') else 'idle')
    health.add_keys(status, ('bag', 'storage', 'received', 'written', 'lost', 'last_error'))
    health.add('written_per_s', rate('written', status, previous, elapsed_s))
    health.add('topics', len(status.get('topics', {}) or {}))
    if status.get('last_error'):
        health.flag(ERROR, f"write error: {status['last_error']}")
    if 'lost' in grown(['lost'], status, previous):
        health.flag(WARN, 'messages received but not written')
    if status.get('waiting_for'):
        health.flag(WARN, f"stale input: waiting for {', '.join(status['waiting_for'])}")
    return health


def monitor_health(status: Mapping[str, Any], previous: Optional[Mapping[str, Any]],
                   elapsed_s: float) -> Health:
    """Return cd_monitor's entry from its ``monitor/status`` dict."""
    health = Health()
    health.add('state', status.get('state'))
    health.add_keys(status, ('profiles', 'rejected_profiles', 'cd_2sigma', 'cusum',
                             'cusum_alarm', 'picketing_index', 'mismatch'))
    health.add('profiles_per_s', rate('profiles', status, previous, elapsed_s))
    if status.get('cusum_alarm'):
        health.flag(WARN, 'CD 2-sigma degraded from its baseline (CUSUM alarm)')
    if 'rejected_profiles' in grown(['rejected_profiles'], status, previous):
        health.flag(WARN, 'rejected profiles')
    if status.get('state') != 'monitoring':
        health.flag(WARN, str(status.get('state')))
    return health
