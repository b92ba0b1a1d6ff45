"""
The ``main()`` of every node executable of the package, in the ros2/demos style.

``--help`` answers before rclpy starts; SIGINT and SIGTERM shut the context down (rclpy's
handlers), which ends the spin with a clean exit 0; a bad argument, parameter or file gives a
one-line reason on stderr and exit 2.
"""

import argparse
from pathlib import Path
import sys
import time
from typing import Any, Callable, List, Optional, Sequence, TextIO, Tuple, Type
import warnings

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

__all__ = ['ignore_half_built_futures', 'run_node', 'shut_down', 'spin_node',
           'Spin', 'split_ros_args', 'stopped_by_signal', 'WarningsToLog']

#: A node's own spin: (executor, node) -> exit code.
Spin = Callable[[SingleThreadedExecutor, Node], int]

#: How long a failure is given to turn out a signal's doing, in s (the signal thread shuts the
#: context down within a few ms of the KeyboardInterrupt; see ``stopped_by_signal``).
SIGNAL_SHUTDOWN_WAIT_S = 1.0


def split_ros_args(name: str, args: Optional[Sequence[str]]) -> Tuple[List[str], List[str]]:
    """
    Return (the full argv, the program's own arguments after removing ``--ros-args``).

    Raises
    ------
    SystemExit
        With code 2 and a one-line reason when the ROS arguments cannot be parsed.

    """
    argv = list(sys.argv if args is None else args)
    try:
        return argv, remove_ros_args(argv)[1:]
    except Exception as err:  # noqa: B902 - rcl reports bad --ros-args as RCLError types
        print(f'{name}: bad ROS arguments: {err}'.replace('\n', ' '), file=sys.stderr)
        raise SystemExit(2) from err


def run_node(name: str, parser: argparse.ArgumentParser,
             make_node: Callable[[argparse.Namespace], Node],
             errors: Tuple[Type[BaseException], ...],
             args: Optional[Sequence[str]] = None, qp_solvers: Tuple[str, ...] = (),
             spin: Optional[Spin] = None) -> int:
    """
    Parse arguments, start rclpy, spin one node until shutdown, and return the exit code.

    Parameters
    ----------
    name : str
        Program name for messages.
    parser : argparse.ArgumentParser
        The program's own options (``--help`` exits 0 here, before rclpy starts).
    make_node : callable
        Builds the node from the parsed options.
    errors : tuple of exception types
        Errors of bad parameters or files: printed on one line, exit 2.
    args : sequence of str, optional
        Command line with the program name first; ``sys.argv`` by default.
    qp_solvers : tuple of str
        The QP solvers the node may need (:func:`cd_core.qp.require_qp_solvers`): a missing one
        is one line on stderr and exit 1, before rclpy starts.
    spin : callable, optional
        ``spin(executor, node) -> exit code`` in place of ``executor.spin()``, for a node that
        ends by itself (bump_test's experiment).

    """
    try:
        argv, own = split_ros_args(name, args)
    except SystemExit as stop:  # --help (0) or an argparse error (2)
        return stop.code if isinstance(stop.code, int) else 0 if stop.code is None else 2
    options = parser.parse_args(own)
    if qp_solvers:
        from cd_core.qp import QpSolverMissing, require_qp_solvers  # scipy: only when needed
        try:
            require_qp_solvers(qp_solvers)
        except QpSolverMissing as err:
            print(f'{name}: cannot start: {err}', file=sys.stderr)
            return 1
    return spin_node(name, argv, lambda: make_node(options), errors, spin)


def spin_node(name: str, argv: Sequence[str], make_node: Callable[[], Node],
              errors: Tuple[Type[BaseException], ...] = (),
              spin: Optional[Spin] = None) -> int:
    """
    Start rclpy with ``argv``, spin the node ``make_node()`` builds until shutdown, and clean up.

    Returns
    -------
    int
        0 after a clean shutdown (SIGINT, SIGTERM), 1 when rcl refuses to create the node,
        2 for bad ROS arguments or one of ``errors``.

    """
    sys.unraisablehook = ignore_half_built_futures
    try:
        rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.ALL)
    except Exception as err:  # noqa: B902 - as above
        print(f'{name}: bad ROS arguments: {err}'.replace('\n', ' '), file=sys.stderr)
        return 2
    with warnings.catch_warnings():  # restores showwarning for an in-process caller
        to_log = WarningsToLog(get_logger(name))
        warnings.showwarning = to_log.show
        return _spin(name, make_node, errors, to_log, spin)


def _spin(name: str, make_node: Callable[[], Node], errors: Tuple[Type[BaseException], ...],
          to_log: 'WarningsToLog', spin: Optional[Spin]) -> int:
    # spin_node's body once rclpy is up; warnings go to the node's logger once it exists.
    node = None
    code = 0
    passed_on: Tuple[Type[BaseException], ...] = (KeyboardInterrupt, ExternalShutdownException,
                                                  *errors)
    try:
        executor = SingleThreadedExecutor()
        try:
            node = make_node()
        except passed_on:
            raise
        except Exception as err:  # noqa: B902 - rcl's own refusals (e.g. DDS security)
            if not rclpy.ok():
                raise
            print(f'{name}: cannot start: {err}'.replace('\n', ' '), file=sys.stderr)
            return 1
        to_log.logger = node.get_logger()
        executor.add_node(node)
        if spin is None:
            executor.spin()
        else:
            code = spin(executor, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except errors as err:
        print(f'{name}: {err}'.replace('\n', ' '), file=sys.stderr)
        code = 2
    except Exception:  # noqa: B902 - see below
        # A signal shut the context down while the node was starting (rcl then refuses to
        # create entities) or taking a message: a requested shutdown, not a failure.
        if not stopped_by_signal():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        shut_down()
    return code


class WarningsToLog:
    """
    Python warnings (numpy's RuntimeWarnings among them) as WARN lines of a ROS logger.

    :func:`spin_node` installs :meth:`show` as ``warnings.showwarning``: a warning a node's
    numerics raise (``invalid value encountered in divide``, ``Mean of empty slice``) becomes one
    log line of that node (and ``/rosout``) naming the category and the source line, instead of
    Python's two raw lines on stderr. The warnings filters are untouched, so a warning repeated
    at one place is still shown once.
    """

    def __init__(self, logger: Any) -> None:
        self.logger = logger

    def show(self, message: Any, category: Type[Warning], filename: str, lineno: int,
             file: Optional[TextIO] = None, line: Optional[str] = None) -> None:
        """Log one warning (the signature of ``warnings.showwarning``; ``file`` is unused)."""
        self.logger.warning(f'{category.__name__}: {message} ({Path(filename).name}:{lineno})')


def ignore_half_built_futures(unraisable: 'sys.UnraisableHookArgs') -> None:
    """
    Drop the known-harmless unraisable errors of a signal-stopped node; pass on the rest.

    A SIGINT/SIGTERM's KeyboardInterrupt can land inside ``rclpy.task.Task.__init__`` before
    ``Future.__init__`` ran; the half-built object's ``__del__`` then raises AttributeError
    ('no attribute _exception') and Python prints a traceback on stderr after a clean stop. The
    KeyboardInterrupt can also land inside that ``__del__`` itself; Python reports it as
    unraisable, and rclpy's own handler has shut the context down already, so the node stops
    all the same. Installed as ``sys.unraisablehook`` by :func:`spin_node`.
    """
    function = unraisable.object
    if (isinstance(unraisable.exc_value, (AttributeError, KeyboardInterrupt))
            and getattr(function, '__module__', '') == 'rclpy.task'
            and getattr(function, '__name__', '') == '__del__'):
        return
    sys.__unraisablehook__(unraisable)


def stopped_by_signal(context: Optional[Context] = None,
                      wait_s: float = SIGNAL_SHUTDOWN_WAIT_S) -> bool:
    """
    Return whether the context is shut down, or becomes so within ``wait_s`` (s).

    rclpy's SIGINT/SIGTERM handler shuts the contexts down from its own thread, a few ms after
    (or before) the KeyboardInterrupt reaches the main thread; an error raised in between (a
    ``take_message`` interrupted mid-call, say) is the signal's doing once the context is down.
    Called only on a failure path, so the bounded poll costs a healthy node nothing.
    """
    deadline = time.monotonic() + wait_s
    while rclpy.ok(context=context):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def shut_down(context: Optional[Context] = None) -> None:
    """
    Shut the context down unless it is already (``rclpy.try_shutdown`` without its race).

    ``try_shutdown`` checks and shuts down under the Python lock only; rclpy's signal thread
    calls ``rcl_shutdown`` outside it, so the check can pass and the shutdown find it done
    (RCLError 'rcl_shutdown already called'). That is the shutdown asked for, not a failure.
    """
    try:
        rclpy.try_shutdown(context=context)
    except Exception:  # noqa: B902 - rclpy's RCLError is not exported under a stable name
        if rclpy.ok(context=context):
            raise
