"""
What the ``svd_controller`` node reports: the ``controller/status`` JSON and limit failures.

:func:`controller_status` builds the status dictionary (docs/interfaces.md) from the node's
public, read-only state; :class:`LimitFailures` watches the actuator limits' projection
counters and logs, at most once a minute, when a sample's limits QP was not solved
(:mod:`cd_core.qp`: an empty constraint set, a solver failure), so that the controller held.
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
    """
    Return the status that an SvdControllerNode publishes (its public attributes only).

    A multi-beam model adds ``model``, ``started``, ``two_sigma`` (per measurement) and
    ``zones_at_limit`` (per beam).
    """
    v = node.values
    controller, design, step = node.controller, node.design, node.last_step
    profiles, designs = node.profile_rejections, node.design_rejections
    two_sigma = node.profile_2sigma
    sampled = (design.summary.get('sampled') or {}) if design is not None else {}
    status = {
        'state': node.state,
        'profile_2sigma': None if math.isnan(two_sigma) else two_sigma,
        'modes_controlled': None if controller is None
        else int(np.count_nonzero(controller.controlled)),
        'lambda_s': v['lambda'], 'epsilon': v['epsilon'], 'form': v['controller_form'],
        'mu_rs': node.rs_mu(v['lambda'], v['controller_form']) if node.imc_running()
        else sampled.get('mu_rs_peak', design.summary.get('mu_rs_peak')),
        # The live gate's bound is the exact one for LTI perturbations; a design's own
        # figure is labelled with the bound its file names.
        'mu_rs_analysis': 'exact_lti_upper' if node.imc_running()
        else sampled.get('bound', 'sampled'),
        'enabled': v['enabled'],
        'saturated': 0 if step is None else int(np.count_nonzero(step.saturated)),
        'missing_lanes': 0 if step is None else int(step.missing_lanes),
        'limit_failures': node.limit_failures.count,
        'rejected_profiles': profiles.count, 'rejected_designs': designs.count,
        'last_rejection': profiles.last_reason or designs.last_reason,
        're_anchored': node.re_anchored,
        'off_control': [int(z) for z in v['actuators_off_control']],
        'stuck_zones': [int(z) for z in np.flatnonzero(node.detector.flagged)],
        'design_hash': None if design is None else design.design_hash,
        'samples': node.samples,
        'mode_products': None if controller is None else controller.mode_projection.summary,
        'qos_mismatches': node.qos_watch.mismatches,
        'prewarms': node.prewarms,
        'constraint_handling': v['constraint_handling'],
        'qp_solver': None if controller is None else controller.qp_solver_name,
        # p_0(s) and the delays that make every pair it (cd_control.svd.dead_time).
        'dead_time_compensation': node.compensation.summary(),
    }
    if node.multi_beam:
        status.update(model=node.model.name,
                      started=controller is not None and controller.started,
                      **node.beam_figures)
    return status
