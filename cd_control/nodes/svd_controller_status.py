"""
What the ``svd_controller`` node reports: the ``controller/status`` JSON and limit failures.

:func:`controller_status` builds the status dictionary (docs/interfaces.md) from the node's
state; :class:`LimitFailures` watches the actuator limits' projection counters and logs, at
most once a minute, when a sample's limits QP was not solved (:mod:`cd_core.qp`: an empty
constraint set, a solver failure), so that the controller held.
"""

import math
from typing import Any, Dict

from cd_core.limits import ActuatorLimits, ProjectionStats
import numpy as np

__all__ = ['controller_status', 'LimitFailures']

#: Shortest time (s) between two warnings about limit failures.
WARNING_PERIOD_S = 60.0


class LimitFailures:
    """Counts the samples whose limits found no exact projection, across limit changes."""

    def __init__(self, logger: Any) -> None:
        self._logger = logger
        self._stats = ProjectionStats()
        self._seen = 0
        self.count = 0  # since the node started

    def check(self, limits: ActuatorLimits) -> None:
        """Take the new failures of ``limits`` into the count; warn (throttled) if any."""
        stats = limits.stats
        if stats is not self._stats:  # new limits (a parameter change): new counters
            self._stats, self._seen = stats, 0
        new = stats.failed - self._seen
        if new > 0:
            self._seen = stats.failed
            self.count += new
            self._logger.warning(
                f'actuator limits: no exact projection in {self.count} sample(s) so far (the '
                'limits QP was not solved: an empty constraint set from the previous setpoints '
                'or a solver failure); the controller held',
                throttle_duration_sec=WARNING_PERIOD_S)


def controller_status(node: Any) -> Dict[str, Any]:
    """Return the status that ``controller/status`` publishes for an SvdControllerNode."""
    v = node._values
    controlled = node.controller.controlled if node.controller is not None else None
    step = node.last_step
    return {
        'state': node.state,
        'profile_2sigma': None if math.isnan(node._profile_2sigma())
        else node._last_2sigma,
        'modes_controlled': None if controlled is None else int(controlled.sum()),
        'lambda_s': v['lambda'], 'epsilon': v['epsilon'], 'form': v['controller_form'],
        'mu_rs': node.rs_mu(v['lambda'], v['controller_form']) if node._imc_running()
        else (node.design.summary.get('sampled') or {}).get(
            'mu_rs_peak', node.design.summary.get('mu_rs_peak')),
        'mu_rs_analysis': 'sampled',
        'enabled': v['enabled'],
        'saturated': 0 if step is None else int(np.count_nonzero(step.saturated)),
        'missing_lanes': 0 if step is None else step.missing_lanes,
        'limit_failures': node.limit_failures.count,
        'rejected_profiles': node._profiles.count, 'rejected_designs': node._designs.count,
        'last_rejection': node._profiles.last_reason or node._designs.last_reason,
        're_anchored': node.re_anchored,
        'off_control': [int(z) for z in v['actuators_off_control']],
        'stuck_zones': [int(z) for z in np.flatnonzero(node.detector.flagged)],
        'design_hash': None if node.design is None else node.design.design_hash,
        'samples': node.samples,
        'mode_products': None if node.controller is None
        else node.controller.mode_projection.summary,
        'qos_mismatches': node.qos_watch.mismatches,
        'prewarms': node.prewarms,
        'constraint_handling': v['constraint_handling'],
        'qp_solver': None if node.controller is None else node.controller.qp_solver_name,
    }
