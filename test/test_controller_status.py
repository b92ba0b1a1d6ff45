"""
The svd_controller's count of limit failures (issue 10: no silent fallback).

Reference: a constraint set that is empty by construction (a previous profile beyond the bend
limit, a move limit too small to get back), so every projection must fail; the count and the
warnings follow from the number of such samples.
"""

from cd_control.nodes.svd_controller_status import LimitFailures, WARNING_PERIOD_S
from cd_core.limits import ActuatorLimits
from cd_core.qp import QpError
import numpy as np
import pytest


class Logger:
    """Collects warnings with their keyword arguments, as rclpy's logger takes them."""

    def __init__(self):
        self.warnings = []

    def warning(self, text, **kwargs):
        """Keep one warning."""
        self.warnings.append((text, kwargs))


def fail_once(limits):
    """Run one projection that cannot succeed (the set is empty): the QP layer says so."""
    previous = np.zeros(20)
    previous[10] = 1.0
    with pytest.raises(QpError):
        limits.report(previous + 0.5, previous)


def test_failures_are_counted_across_new_limits_and_logged_throttled():
    """Two failures, new limits (new counters), one more: 3 counted; a warning per new batch."""
    logger = Logger()
    failures = LimitFailures(logger)
    limits = ActuatorLimits(max_move=0.001, max_bending=0.05)
    failures.check(limits)
    assert failures.count == 0 and logger.warnings == []
    fail_once(limits)
    fail_once(limits)
    failures.check(limits)
    assert failures.count == 2
    replaced = ActuatorLimits(max_move=0.002, max_bending=0.05)  # a parameter change
    fail_once(replaced)
    failures.check(replaced)
    failures.check(replaced)  # nothing new
    assert failures.count == 3
    assert len(logger.warnings) == 2
    assert all(kw == {'throttle_duration_sec': WARNING_PERIOD_S} for _, kw in logger.warnings)
    assert 'no exact projection in 3 sample(s)' in logger.warnings[-1][0]
