"""
When to warm the controller up before its next profile (the node's ``prewarm_lead``).

On a machine shared with other work the caches are cold again within a millisecond or two of
idle: after the 50 ms between two profiles, the executor's wake-up, the decoding and the numpy
calls of a sample take several times their warm time (``bench/bench_controller.py``; issue 10).
A node that knows when the next profile is due can run the sample's path once on the last data
just before (:meth:`cd_control.svd.controller.SvdController.rehearse`, no state changes), so the
profile meets warm caches. :class:`ArrivalClock` predicts that moment from the recent arrivals:
the median of the last intervals, so one late or lost profile does not move it.
"""

from collections import deque
import statistics
from typing import Deque, Optional

__all__ = ['ArrivalClock', 'HISTORY']

#: Intervals the prediction is the median of.
HISTORY = 8


class ArrivalClock:
    """
    Predict the next profile's arrival from the last ones; say when to warm up before it.

    Parameters
    ----------
    lead_s : float
        How long before the predicted arrival to warm up (s); 0 = never.

    """

    def __init__(self, lead_s: float) -> None:
        self.lead_s = float(lead_s)
        #: How long the last warm-up took (s): it starts that much earlier, so that it ends
        #: ``lead_s`` before the profile (on a large machine it takes milliseconds).
        self.rehearsal_s = 0.0
        self._last: Optional[float] = None
        self._intervals: Deque[float] = deque(maxlen=HISTORY)

    def arrived(self, time_s: float) -> None:
        """Record a profile's arrival (monotonic s)."""
        if self._last is not None and time_s > self._last:
            self._intervals.append(time_s - self._last)
        self._last = time_s

    @property
    def interval_s(self) -> Optional[float]:
        """Return the median of the recent intervals (s), None before two arrivals."""
        return statistics.median(self._intervals) if self._intervals else None

    def warm_up_in(self, now_s: float) -> Optional[float]:
        """
        Return the seconds from ``now_s`` to the warm-up before the next profile, or None.

        The warm-up starts ``lead_s + rehearsal_s`` before the predicted arrival. None when
        off, before two arrivals, when the intervals are not longer than twice that (nothing
        to gain), or when that moment has passed.
        """
        interval, ahead = self.interval_s, self.lead_s + self.rehearsal_s
        last = self._last  # set whenever there is an interval (for the type checker too)
        if not self.lead_s > 0 or interval is None or last is None or interval <= 2.0 * ahead:
            return None
        delay = last + interval - ahead - now_s
        return delay if delay > 0 else None
