"""
Small pieces the benchmarks share (imported as ``benchlib`` from ``bench/``; not a benchmark).

:func:`median_seconds` is the wall time of a call, median of several runs; :func:`stop_child`
ends a child process the way a user does (SIGINT), and kills it if it does not stop.
"""

import signal
import statistics
import subprocess
import time
from typing import Any, Callable

__all__ = ['median_seconds', 'stop_child']


def median_seconds(func: Callable[[], Any], repeats: int,
                   clock: Callable[[], float] = time.perf_counter) -> float:
    """Return the median time (s) of ``repeats`` calls of ``func()`` (``clock``: wall time)."""
    times = []
    for _ in range(repeats):
        start = clock()
        func()
        times.append(clock() - start)
    return statistics.median(times)


def stop_child(child: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Send SIGINT to ``child``, wait up to ``timeout_s`` (s), then kill it."""
    child.send_signal(signal.SIGINT)
    try:
        child.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()
