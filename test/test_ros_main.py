"""
The node ``main()`` at signal time (``cd_core.ros.main``): a signal's shutdown is a clean exit.

rclpy's signal handler shuts the context down from its own thread, concurrently with the main
thread (a KeyboardInterrupt for SIGINT). CI saw both halves of that race fail a node's exit:
``try_shutdown`` finding the context shut down between its check and its call (RCLError
'rcl_shutdown already called'), and ``take_message`` interrupted mid-call with the context
still up for a few ms.
"""

import gc
import os
import subprocess
import sys
import textwrap
import types

from cd_core.ros.main import ignore_half_built_futures, shut_down, stopped_by_signal
import pytest
import rclpy
from rclpy.task import Task

# A node whose timer sends this process a signal and raises at once: the error comes before
# rclpy's signal thread has shut the context down, as a take_message interrupted by SIGINT.
_NODE_RAISING = textwrap.dedent("""
    import os, signal, sys
    from cd_core.ros.main import spin_node
    from rclpy.node import Node

    def make_node():
        node = Node('raising')
        def tick():
            if {signal}:
                os.kill(os.getpid(), signal.SIGTERM)
            raise RuntimeError('interrupted mid-call')
        node.create_timer(0.05, tick)
        return node

    sys.exit(spin_node('raising', ['raising'], make_node))
""")


def _run(send_signal: bool) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', _NODE_RAISING.format(signal=send_signal)],
                          env=dict(os.environ, PYTHONUNBUFFERED='1'), capture_output=True,
                          text=True, timeout=60)


@pytest.mark.ros
def test_an_error_at_signal_time_is_a_clean_exit():
    """Exit 0 when the context goes down (SIGTERM) just after the spin raised."""
    done = _run(send_signal=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.ros
def test_an_error_without_a_signal_still_fails():
    """The same error with no signal is a failure: the traceback and a non-zero exit."""
    done = _run(send_signal=False)
    assert done.returncode != 0
    assert 'RuntimeError: interrupted mid-call' in done.stderr, done.stderr


class _RacedContext:
    """Stands in for a Context that the signal thread shut down after try_shutdown's check."""

    def __init__(self, down_after_raise: bool) -> None:
        self.down = False
        self.down_after_raise = down_after_raise

    def try_shutdown(self) -> None:
        self.down = self.down_after_raise
        raise RuntimeError('failed to shutdown: rcl_shutdown already called')

    def ok(self) -> bool:
        return not self.down


# A node whose timer takes the mean of an empty array (numpy's RuntimeWarning 'Mean of empty
# slice') and divides by zero, then stops itself with SIGTERM.
_NODE_WARNING = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from cd_core.ros.main import spin_node
    from rclpy.node import Node

    def make_node():
        node = Node('warning')
        def tick():
            np.mean(np.array([]))
            np.array([1.0]) / 0.0
            os.kill(os.getpid(), signal.SIGTERM)
        node.create_timer(0.05, tick)
        return node

    sys.exit(spin_node('warning', ['warning'], make_node))
""")


@pytest.mark.ros
def test_numpy_warnings_become_log_lines_of_the_node():
    """Each numpy RuntimeWarning is one WARN line of the node's logger; no raw warning text."""
    done = subprocess.run([sys.executable, '-c', _NODE_WARNING],
                          env=dict(os.environ, PYTHONUNBUFFERED='1'), capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if 'Warning' in line]
    # np.mean of nothing warns twice (the empty slice, then its 0/0); the division once.
    assert len(lines) == 3, done.stderr
    assert all(line.startswith('[WARN]') and '[warning]: RuntimeWarning: ' in line
               for line in lines), done.stderr
    assert 'Mean of empty slice' in lines[0] and 'divide by zero' in lines[2], done.stderr
    assert 'np.mean' not in done.stderr, done.stderr  # Python's source-line echo


def test_shut_down_accepts_a_context_the_signal_thread_shut_down():
    """The RCLError of the lost race is swallowed once the context is down."""
    shut_down(context=_RacedContext(down_after_raise=True))


def test_shut_down_passes_on_a_failure_that_left_the_context_up():
    """A shutdown that failed and left the context running is reported."""
    with pytest.raises(RuntimeError, match='rcl_shutdown'):
        shut_down(context=_RacedContext(down_after_raise=False))


@pytest.mark.ros
def test_stopped_by_signal_answers_for_a_live_and_a_shut_down_context():
    """False after the wait for a running context; True at once for one shut down."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        assert stopped_by_signal(context=context, wait_s=0.05) is False
    finally:
        rclpy.try_shutdown(context=context)
    assert stopped_by_signal(context=context, wait_s=0.0) is True


class _RaisesOnDelete:
    """An object whose ``__del__`` raises: an unraisable error the hook must pass on."""

    def __del__(self):
        raise ValueError('a real error in __del__')


def test_only_the_half_built_rclpy_future_is_silenced(monkeypatch, capsys):
    """A Future whose __init__ never ran dies silently; any other unraisable error is shown."""
    monkeypatch.setattr(sys, 'unraisablehook', ignore_half_built_futures)
    half_built = Task.__new__(Task)  # what a KeyboardInterrupt inside Task.__init__ leaves
    del half_built
    gc.collect()
    assert capsys.readouterr().err == ''
    other = _RaisesOnDelete()
    del other
    gc.collect()
    assert 'a real error in __del__' in capsys.readouterr().err


class _InterruptedOnDelete:
    """An object whose ``__del__`` gets the signal's KeyboardInterrupt."""

    def __del__(self):
        raise KeyboardInterrupt


def test_a_signal_landing_in_the_rclpy_task_finaliser_is_silenced(monkeypatch, capsys):
    """The KeyboardInterrupt inside rclpy's Task.__del__ is dropped; in another __del__ shown."""
    monkeypatch.setattr(sys, 'unraisablehook', ignore_half_built_futures)
    interrupted = _InterruptedOnDelete.__del__
    # The finaliser as rclpy names it (module rclpy.task, function __del__), interrupted.
    finaliser = types.FunctionType(interrupted.__code__, interrupted.__globals__, '__del__')
    finaliser.__module__ = 'rclpy.task'
    monkeypatch.setattr(Task, '__del__', finaliser)
    task = Task.__new__(Task)
    del task
    gc.collect()
    assert capsys.readouterr().err == ''
    other = _InterruptedOnDelete()
    del other
    gc.collect()
    assert 'KeyboardInterrupt' in capsys.readouterr().err
