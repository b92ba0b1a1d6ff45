"""
The ``bringup`` executable: design, plant_sim and svd_controller from one params file.

``bringup [--params-file F] [--namespace NS] [--mode lockstep|realtime] [--time-scale X]
[--record DIR [--storage mcap|sqlite3]] [--processes] [--duration S | --steps N]
[--ros-args ...]`` starts the nodes ``design``, ``plant_sim`` and ``svd_controller`` (and the
``recorder`` with ``--record``), every one with the same ROS arguments: ``--params-file F -r
__ns:=NS``, ``-p mode:=`` / ``-p time_scale:=`` for plant_sim, then the extra ``--ros-args``.
F defaults to ``config/paper_machine.yaml`` (the source tree's, else the installed share folder's).

By default the nodes live in this process, in one MultiThreadedExecutor (each node's arguments
are its ``cli_args``; as in ros2/demos' lifespan.py, the nodes share one executor), the recorder
in a thread of its own (:class:`RecorderThread`). With
``--processes`` each runs as its own child process through its executable (``design``,
``plant_sim``, ``svd_controller``, ``record``: next to this script in ``lib/cd_control``, else on
PATH, else the module's ``main`` through ``python -c``); their output is forwarded with a
``[name]`` prefix. ``--monitor`` also starts ``cd_monitor``. ``--managed`` makes plant_sim
and svd_controller lifecycle nodes (:mod:`cd_core.ros.lifecycle`) and drives them through their
``change_state`` services: configure both, then activate svd_controller and plant_sim
(:class:`cd_core.ros.lifecycle.LifecycleDriver`).

It runs until SIGINT or SIGTERM, ``--duration`` wall seconds or plant step ``--steps``, then
shuts down cleanly and exits 0: children get SIGINT, then SIGTERM, then SIGKILL (10 s and 5 s
apart, :mod:`cd_control.launch.supervise`), all are reaped, the bag is closed. A node
that dies (a child exits, a callback raises) ends the run with exit 1 and one line naming it,
its exit status and its last stderr line; bad arguments or files give exit 2.
"""

import argparse
import json
from pathlib import Path
import signal
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from cd_control.bags.recorder import BagRecorder, RecorderConfig, RecorderError, STORAGES
from cd_control.launch.bringup_plan import (MANAGED, NODE_PROGRAMS, NODES, OPTIONAL_TOPICS, Plan,
                                            plan_of, RECORDED_TOPICS)
from cd_control.launch.cli import OneLineParser, parse_program_args
from cd_control.launch.scenarios import ScenarioError
from cd_control.launch.supervise import (Child, exit_reason, program_command, stop_children,
                                         StopSignals)
from cd_control.nodes.cd_monitor import MonitorNode
from cd_control.nodes.mpc_controller import MpcControllerNode
from cd_control.nodes.record import RecorderNode
from cd_control.nodes.svd_controller import ManagedSvdControllerNode, SvdControllerNode
from cd_core.ros.lifecycle import LifecycleDriver
from cd_design.node import DesignNode
from cd_plant_sim.managed import ManagedPlantSimNode
from cd_plant_sim.node import PlantSimNode
from cd_plant_sim.plant_params import MODES
import rclpy
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

__all__ = ['Child', 'NODE_PROGRAMS', 'NODES', 'Plan', 'RECORDED_TOPICS', 'RecorderThread',
           'StepWatcher', 'StopSignals', 'build_nodes', 'main', 'run_in_process', 'run_processes',
           'start_children', 'stop_children']

#: Wall period of the supervision loop.
POLL_S = 0.05


class _Executor(MultiThreadedExecutor):
    """A MultiThreadedExecutor whose shutdown waits for the callbacks still running."""

    def shutdown(self, timeout_sec: Optional[float] = None) -> bool:
        """Stop, and wait for the worker pool (rclpy 7.1's shutdown does not wait for it)."""
        pool = getattr(self, '_executor', None)
        if pool is not None:  # first: running callbacks still use the executor's guards
            pool.shutdown(wait=True)
        return super().shutdown(timeout_sec)


class StepWatcher(Node):
    """Node ``bringup``: follows ``plant_sim/status`` and says when step ``steps`` is reached."""

    def __init__(self, steps: Optional[int], **kwargs: Any) -> None:
        super().__init__('bringup', **kwargs)
        self.steps = steps
        self.step = -1
        self.create_subscription(String, 'plant_sim/status', self._on_status, 10)

    @property
    def done(self) -> bool:
        """Return whether the plant reached the wanted step."""
        return self.steps is not None and self.step >= self.steps

    def _on_status(self, msg: String) -> None:
        try:
            self.step = int(json.loads(msg.data)['step'])
        except (ValueError, KeyError, TypeError):
            pass


def build_nodes(context: Context, plan: Plan, names: Sequence[str] = NODES,
                recorder: Optional[BagRecorder] = None,
                topics: Sequence[str] = RECORDED_TOPICS) -> Dict[str, Node]:
    """
    Build the named nodes in a context, each with :meth:`Plan.node_args` as its cli_args.

    Raises
    ------
    RuntimeError
        ``'<node>: <reason>'`` when a node cannot start (bad parameter, model, ROS argument);
        the nodes built so far are destroyed.

    """
    kinds = {'design': DesignNode, 'plant_sim': PlantSimNode,
             'svd_controller': SvdControllerNode, 'cd_monitor': MonitorNode,
             'mpc_controller': MpcControllerNode}
    if plan.managed:
        kinds.update(plant_sim=ManagedPlantSimNode, svd_controller=ManagedSvdControllerNode)
    nodes: Dict[str, Node] = {}
    for name in names:
        try:
            kwargs = {'context': context, 'cli_args': plan.node_args(name)}
            nodes[name] = (RecorderNode(recorder, topics, optional=OPTIONAL_TOPICS, **kwargs)
                           if name == 'recorder'
                           else kinds[name](**kwargs))
        except Exception as err:  # noqa: B902 - parameter, model and rcl errors alike
            for node in nodes.values():
                node.destroy_node()
            raise RuntimeError(f'{name}: ' + str(err).replace('\n', ' ')) from err
    return nodes


class RecorderThread:
    """
    The recorder node with its own executor in its own thread, which opens and closes the bag.

    sqlite3 connections refuse use from any other thread than their creator's, so the bag must
    not be written from a MultiThreadedExecutor's pool.
    """

    def __init__(self, context: Context, plan: Plan) -> None:
        self.context, self.plan = context, plan
        self.error: Optional[str] = None
        self._started, self._stop = threading.Event(), threading.Event()
        self._thread = threading.Thread(target=self._run, name='recorder', daemon=True)

    def start(self) -> None:
        """Open the bag and start recording; raise RuntimeError when it cannot."""
        self._thread.start()
        self._started.wait()
        if self.error is not None:
            self._thread.join()
            raise RuntimeError(self.error)

    def _run(self) -> None:
        try:
            recorder = BagRecorder(RecorderConfig(self.plan.record, self.plan.storage))
            recorder.start()
        except RecorderError as err:
            self.error = str(err)
            self._started.set()
            return
        executor, node = SingleThreadedExecutor(context=self.context), None
        try:
            node = build_nodes(self.context, self.plan, ['recorder'], recorder)['recorder']
            executor.add_node(node)
            self._started.set()
            while not self._stop.is_set() and self.context.ok():
                executor.spin_once(timeout_sec=POLL_S)
        except Exception as err:  # noqa: B902 - reported by start() or stop()
            self.error = str(err) if isinstance(err, RuntimeError) else f'recorder: {err}'
        finally:
            self._started.set()
            executor.shutdown()
            if node is not None:
                node.destroy_node()
            try:
                recorder.close()
            except RecorderError as err:
                self.error = str(err)

    def stop(self) -> Optional[str]:
        """Stop recording and close the bag; return what went wrong, if anything."""
        self._stop.set()
        self._thread.join()
        return self.error


def _watcher(plan: Plan, steps: Optional[int]) -> Tuple[Context, StepWatcher, Any]:
    """Return a private context, the StepWatcher in it and its LifecycleDriver (or None)."""
    context = Context()
    rclpy.init(args=['bringup', '--ros-args', *plan.ros_args], context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    watcher = StepWatcher(steps, context=context, namespace=plan.namespace or None)
    return context, watcher, LifecycleDriver(watcher, MANAGED) if plan.managed else None


def _until_done(stop: threading.Event, duration: Optional[float], watcher: Optional[StepWatcher],
                driver: Any, failed: Callable[[], Optional[str]], wait: Callable[[], Any],
                alive: Callable[[], bool] = lambda: True) -> Optional[str]:
    """Wait until a stop, the duration, the steps or ``not alive()`` (None) or a failure."""
    deadline = None if duration is None else time.monotonic() + duration
    while alive() and not stop.is_set() and not (watcher is not None and watcher.done):
        if deadline is not None and time.monotonic() >= deadline:
            return None
        failure = failed() or (driver.failure if driver is not None else None)
        if failure:
            return failure
        wait()
    return None


def run_in_process(plan: Plan, steps: Optional[int] = None, duration: Optional[float] = None,
                   stop: Optional[threading.Event] = None) -> int:
    """
    Run the nodes in this process (a private context, one MultiThreadedExecutor).

    Returns
    -------
    int
        0 after a stop, the steps or the duration; 1 when a node failed; 2 when one could not
        start.

    """
    context, watcher, driver = _watcher(plan, steps)
    nodes: Dict[str, Node] = {'bringup': watcher}
    recorder, failure = None, None
    executor = _Executor(context=context)
    try:
        try:
            nodes.update(build_nodes(context, plan, plan.nodes()))
            if plan.record is not None:
                recorder = RecorderThread(context, plan)
                recorder.start()
        except RuntimeError as err:
            print(f'bringup: {err}', file=sys.stderr)
            recorder = None
            return 2
        for node in nodes.values():
            executor.add_node(node)
        failure = _until_done(stop or threading.Event(), duration, watcher, driver,
                              lambda: None, lambda: executor.spin_once(timeout_sec=POLL_S),
                              context.ok)
    except Exception as err:  # noqa: B902 - a callback raised: that node is dead
        failure = f'a node failed: {type(err).__name__}: {err}'.replace('\n', ' ')
    finally:
        executor.shutdown()
        stopped = recorder.stop() if recorder is not None else None
        failure = '; '.join(f for f in (failure, stopped) if f)
        for node in nodes.values():
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    if failure:
        print(f'bringup: {failure}', file=sys.stderr)
        return 1
    return 0


def start_children(plan: Plan, names: Sequence[str], who: str = 'bringup') -> List[Child]:
    """Start the named nodes' executables with their ROS arguments; return the children."""
    children = []
    for name in names:
        own = ['-o', str(plan.record), '-s', plan.storage, *RECORDED_TOPICS] \
            if name == 'recorder' else []
        if plan.managed and name in MANAGED:
            own = ['--managed']
        child = Child(name, program_command(*NODE_PROGRAMS[name]) + own + plan.node_args(name))
        print(f"{who}: started {name} (pid {child.proc.pid}): {' '.join(child.command)}",
              file=sys.stderr, flush=True)
        children.append(child)
    return children


def run_processes(plan: Plan, steps: Optional[int] = None, duration: Optional[float] = None,
                  stop: Optional[threading.Event] = None) -> int:
    """Run each node as a child process and supervise them; return the exit code."""
    names = plan.nodes() + (['recorder'] if plan.record is not None else [])
    children = start_children(plan, names)
    context = watcher = driver = executor = None
    try:
        if steps is not None or plan.managed:  # else no ROS in this process
            context, watcher, driver = _watcher(plan, steps)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(watcher)
        stop = stop or threading.Event()
        failure = _until_done(
            stop, duration, watcher, driver,
            lambda: next((c.describe() for c in children if c.poll() is not None), None),
            (lambda: executor.spin_once(timeout_sec=POLL_S)) if executor is not None
            else (lambda: stop.wait(POLL_S)))
    finally:
        stop_children(children)
        if executor is not None:
            executor.shutdown()
            watcher.destroy_node()
            rclpy.try_shutdown(context=context)
    if failure:
        print(f'bringup: {failure}', file=sys.stderr)
        return 1
    # 0, or ended by the forwarded signal itself (e.g. still importing when it came).
    unclean = [c for c in children
               if c.proc.returncode not in (0, -signal.SIGINT, -signal.SIGTERM)]
    for child in unclean:
        print(f'bringup: {child.name} did not stop cleanly: {exit_reason(child.proc.returncode)}',
              file=sys.stderr)
    return 1 if unclean else 0


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog='bringup', description='Start design, plant_sim and '
                           'svd_controller (and the recorder) from one params file. Arguments '
                           'after --ros-args go to every node.')
    parser.add_argument('--params-file', type=Path, metavar='FILE',
                        help='ROS params file (default: config/paper_machine.yaml)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='namespace of every node and topic, e.g. /pm1')
    parser.add_argument('--mode', choices=MODES, help="plant_sim's mode (default: the file's)")
    parser.add_argument('--time-scale', type=float, metavar='X',
                        help='simulated seconds per wall second in realtime mode')
    parser.add_argument('--processes', action='store_true',
                        help='one child process per node instead of one process')
    parser.add_argument('--record', type=Path, metavar='DIR', help='record into a new bag DIR')
    parser.add_argument('--storage', choices=STORAGES, default='mcap',
                        help='bag storage (default mcap)')
    parser.add_argument('--duration', type=float, metavar='S', help='stop after S wall seconds')
    parser.add_argument('--steps', type=int, metavar='N', help='stop after plant step N')
    parser.add_argument('--monitor', action='store_true', help='also start cd_monitor')
    parser.add_argument('--managed', action='store_true', help='plant_sim and svd_controller '
                        'as lifecycle nodes, configured and activated by bringup')
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """
    Start the nodes, supervise them until a stop (``argv`` without the program name).

    Returns 0 after a clean shutdown, 1 when a node died, 2 for bad arguments or files.
    """
    args = parse_program_args(_parser(), argv)
    if isinstance(args, int):
        return args
    try:
        plan = plan_of(args)
    except (ValueError, ScenarioError) as err:
        print(f'bringup: {err}', file=sys.stderr)
        return 2
    run = run_processes if args.processes else run_in_process
    with StopSignals() as signals:
        return run(plan, args.steps, args.duration, signals.event)


if __name__ == '__main__':
    sys.exit(main())
