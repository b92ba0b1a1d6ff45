"""
The ROS side of the ``demo``: the closed loop in lockstep, recorded in simulated time.

:func:`record_loop` starts the nodes of ``bringup`` (in this process, or one child process each)
with a scenario's parameters, a :class:`cd_control.nodes.record.RecorderNode` writing through a
:class:`SimTimeRecorder`, and the :class:`Director` node ``demo``, which shows the progress and
sends the scenario's timed parameter changes through the nodes' parameter services (rclpy
AsyncParameterClient, so they appear in ``/parameter_events`` and in the bag).

The bag's clock is the simulation's: the k-th message of each per-sample plant topic is stamped
k sample times after the start, every other message with the latest sample's time, so the
analysis and plots are in simulated time however fast the loop ran. plant_sim starts only once
the recorder is subscribed to every topic: in one process it joins the executor then; with
child processes it starts in realtime mode with a negligible time scale and is switched to
lockstep through its parameter service.
"""

from dataclasses import dataclass, field
from pathlib import Path
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, TextIO

from cd_control.bags.recorder import BagRecorder, RecorderConfig
from cd_control.launch.bringup import (build_nodes, NODES, Plan, RECORDED_TOPICS, start_children,
                                       stop_children)
from cd_control.launch.scenarios import find_config, Scenario
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64
import yaml

__all__ = ['DemoError', 'Director', 'Progress', 'SAMPLE_TOPICS', 'SimTimeRecorder',
           'record_loop']

#: Plant topics with one message per sample, stamped by their own count.
SAMPLE_TOPICS = ('profile', 'actuator_positions', 'disturbance', 'plant_sim/status')
READY_TIMEOUT_S = 60.0
#: Wall seconds without a new sample after which the loop counts as stalled.
STALL_S = 30.0
#: plant_sim's time scale while it waits for the switch to lockstep (--processes).
PAUSED_TIME_SCALE = 1e-6


class DemoError(Exception):
    """A demo that cannot run or finish; the message says why."""


class SimTimeRecorder(BagRecorder):
    """
    A BagRecorder that stamps messages with the simulated time, and stops after N samples.

    Parameters
    ----------
    config : RecorderConfig
        Where and how to write.
    sample_time_s : float
        The plant's sample time.
    samples : int
        Samples to keep (profiles 0 .. samples - 1); later per-sample messages are dropped.
    sample_topics : sequence of str
        Fully qualified names of the per-sample topics; the first is the profile.

    """

    def __init__(self, config: RecorderConfig, sample_time_s: float, samples: int,
                 sample_topics: Sequence[str]) -> None:
        super().__init__(config)
        self.start_ns = time.time_ns()
        self._period_ns = int(round(sample_time_s * 1e9))
        self.samples = samples
        self._profile = sample_topics[0]
        self._seen = dict.fromkeys(sample_topics, 0)
        self.sample = -1

    def write(self, name: str, timestamp_ns: int, data: bytes) -> bool:
        """Write a message at its simulated time (the wall timestamp is ignored)."""
        if name in self._seen:
            k = self._seen[name]
            if k >= self.samples:
                return False
            self._seen[name] = k + 1
            if name == self._profile:
                self.sample = k
        else:
            k = max(self.sample, 0)
        return super().write(name, self.start_ns + k * self._period_ns, data)


class Progress:
    """A progress bar in simulated minutes: redrawn in place on a TTY, a few lines otherwise."""

    WIDTH = 20

    def __init__(self, stream: TextIO, total_min: float, units: str) -> None:
        self.stream = stream
        self.total_min = total_min
        self.units = units
        self.tty = bool(getattr(stream, 'isatty', lambda: False)())
        self._next_quarter = 0
        self._last_draw = -1.0

    def line(self, t_min: float, sigma2: Optional[float]) -> str:
        """Return the bar, e.g. ``[#####.....] 30/60 min, 2-sigma 0.05 lbs``."""
        filled = int(round(self.WIDTH * min(1.0, t_min / self.total_min)))
        text = (f"[{'#' * filled}{'.' * (self.WIDTH - filled)}] {round(t_min, 1):g}/"
                f'{self.total_min:g} min')
        return text + ('' if sigma2 is None else f', 2-sigma {sigma2:.3g} {self.units}')

    def update(self, t_min: float, sigma2: Optional[float]) -> None:
        """Show the progress at simulated minute t_min."""
        done = t_min >= self.total_min - 1e-9
        if self.tty:
            now = time.monotonic()
            if done or now - self._last_draw >= 0.1:
                self._last_draw = now
                self.stream.write('\r' + self.line(t_min, sigma2) + '\x1b[K')
                self.stream.flush()
        elif t_min >= self._next_quarter * self.total_min / 4.0 - 1e-9 or done:
            while self._next_quarter * self.total_min / 4.0 <= t_min + 1e-9:
                self._next_quarter += 1
            self.stream.write(self.line(t_min, sigma2) + '\n')
            self.stream.flush()

    def close(self) -> None:
        """End the line of the bar on a TTY."""
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


class Director(Node):
    """Node ``demo``: follows ``profile_2sigma`` and sends the scenario's timed changes."""

    def __init__(self, scenario: Scenario, **kwargs: Any) -> None:
        super().__init__('demo', **kwargs)
        self.two_sigma: Optional[float] = None
        self.pending = list(scenario.actions)
        self.sent: List[Dict[str, Any]] = []
        self.param_clients = {name: AsyncParameterClient(self, name)
                              for name in (*NODES, 'mpc_controller')}
        self.create_subscription(Float64, 'profile_2sigma', self._on_two_sigma, 10)

    def _on_two_sigma(self, msg: Float64) -> None:
        self.two_sigma = float(msg.data)

    def set_remote_parameters(self, node: str, values: Dict[str, Any]) -> Any:
        """Send a parameter set to a node; return the future of its response."""
        return self.param_clients[node].set_parameters(
            [Parameter(k, value=v) for k, v in values.items()])

    def update(self, t_s: float) -> None:
        """Send the actions that are due at simulated time t_s (once their service is up)."""
        while self.pending and self.pending[0].at_s <= t_s + 1e-9:
            action = self.pending[0]
            if not self.param_clients[action.node].services_are_ready():
                return
            self.pending.pop(0)
            future = self.set_remote_parameters(action.node, action.parameters)
            self.sent.append({'at_s': action.at_s, 'node': action.node, 'set': action.parameters,
                              'sent_at_s': t_s, 'future': future})

    def outcomes(self) -> List[Dict[str, Any]]:
        """Return the sent actions with their result; warn about refused ones."""
        done = []
        for item in self.sent:
            entry = {k: v for k, v in item.items() if k != 'future'}
            future = item['future']
            answer = future.result() if future.done() else None
            results = list(answer.results) if answer else []
            entry['successful'] = bool(results) and all(r.successful for r in results)
            entry['reason'] = '; '.join(r.reason for r in results if r.reason) or (
                '' if results else 'no answer')
            if not entry['successful']:
                print(f"demo: {item['node']} refused {item['set']}: {entry['reason']}",
                      file=sys.stderr)
            done.append(entry)
        return done


def _sample_time(params_file: Path, scenario: Scenario) -> float:
    """Return plant_sim's sample time: the scenario's, else the params file's, else 20 s."""
    given = scenario.parameters.get('plant_sim', {}).get('sample_time')
    if given is not None:
        return float(given)
    content = yaml.safe_load(params_file.read_text(encoding='utf8')) or {}
    for key, section in content.items():
        if str(key).split('/')[-1] == 'plant_sim' and isinstance(section, dict):
            return float((section.get('ros__parameters') or {}).get('sample_time', 20.0))
    return 20.0


@dataclass
class _Loop:
    """The nodes, recorder and executor of one recorded demo run (:func:`record_loop`)."""

    director: Director
    recorder: SimTimeRecorder
    executor: SingleThreadedExecutor
    #: Node subclasses by name (the recorder, controllers: their own attributes are read).
    nodes: Dict[str, Any]
    stop: threading.Event
    children: List[Any] = field(default_factory=list)
    plant: Optional[Node] = None
    controller: str = 'svd_controller'  # or 'mpc_controller' (a scenario's controller:)

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: str,
                   each: Optional[Callable[[], None]] = None) -> None:
        """Spin until ``condition()`` or a stop; DemoError after timeout_s or if a child died."""
        deadline = time.monotonic() + timeout_s
        while not condition() and not self.stop.is_set():
            dead = next((c for c in self.children if c.poll() is not None), None)
            if dead is not None:
                raise DemoError(dead.describe())
            if time.monotonic() > deadline:
                raise DemoError(f'{what} within {timeout_s:g} s')
            self.executor.spin_once(timeout_sec=0.05)
            if each is not None:
                each()


def _start_nodes(loop: _Loop, plan: Plan, context: Context, processes: bool) -> None:
    """Start plant, design and controller (in process or as children) and the recorder."""
    director, nodes = loop.director, loop.nodes
    loop.recorder.start()
    loop.executor.add_node(director)
    if processes:
        # plant_sim first: its one realtime profile at start must go out before anyone
        # listens, else the controller answers it and runs a sample ahead.
        plan.mode, plan.time_scale = 'realtime', PAUSED_TIME_SCALE
        loop.children = start_children(plan, ['plant_sim'], 'demo')
        loop.spin_until(lambda: director.count_publishers('plant_sim/status') > 0,
                        READY_TIMEOUT_S, 'plant_sim did not come up')
        loop.children += start_children(plan, ['design', loop.controller], 'demo')
    else:
        nodes.update(build_nodes(context, plan, tuple(
            n if n != 'svd_controller' else loop.controller for n in NODES)))
        loop.plant = nodes.pop('plant_sim')
    nodes['recorder'] = build_nodes(context, plan, ['recorder'], loop.recorder)['recorder']
    for name, node in nodes.items():
        if name != 'demo':
            loop.executor.add_node(node)


def _wait_ready(loop: _Loop) -> None:
    """Spin until the recorder hears every topic and the controller (or plant) is ready."""
    director, nodes = loop.director, loop.nodes
    wanted = {director.resolve_topic_name(t) for t in RECORDED_TOPICS}

    def ready() -> bool:
        if not wanted <= set(nodes['recorder'].recorded_topics):
            return False
        if loop.plant is not None:
            if loop.controller == 'mpc_controller':
                return nodes[loop.controller].mpc is not None
            return nodes[loop.controller].design is not None
        return (all(director.count_subscribers(t) >= 2 for t in
                    ('profile', 'actuator_positions', 'actuator_setpoints'))
                and director.param_clients['plant_sim'].services_are_ready())

    loop.spin_until(ready, READY_TIMEOUT_S, 'the nodes did not come up', nodes['recorder'].scan)


def _run_samples(loop: _Loop, steps: int, sample_time: float, progress: Progress) -> float:
    """Let the plant go, follow the loop sample by sample; return its wall time (s)."""
    director, recorder = loop.director, loop.recorder
    started = time.monotonic()
    if loop.plant is not None:
        loop.executor.add_node(loop.plant)
        loop.nodes['plant_sim'] = loop.plant
    elif not loop.stop.is_set():
        director.set_remote_parameters('plant_sim', {'mode': 'lockstep'})
    last, last_change = -1, time.monotonic()
    while recorder.sample < steps and not loop.stop.is_set():
        loop.spin_until(lambda: recorder.sample != last, STALL_S,
                        f'the loop stalled at sample {last}')
        last = recorder.sample
        director.update(last * sample_time)
        progress.update(last * sample_time / 60.0, director.two_sigma)
        last_change = time.monotonic()
    return last_change - started


def _close(loop: _Loop, context: Context) -> None:
    """Stop the children, destroy every node (started or not), close the bag, shut down."""
    stop_children(loop.children)
    loop.executor.shutdown()
    if loop.plant is not None and 'plant_sim' not in loop.nodes:
        loop.nodes['plant_sim'] = loop.plant  # built, but the run ended before it started
    for node in loop.nodes.values():
        node.destroy_node()
    loop.recorder.close()
    rclpy.try_shutdown(context=context)


def record_loop(scenario: Scenario, bag: Path, minutes: float, processes: bool,
                stream: TextIO, stop: threading.Event, storage: str,
                ros_args: Sequence[str]) -> Dict[str, Any]:
    """Run the loop and record it; return the actions' outcomes and timings."""
    params_file = find_config('paper_machine.yaml')
    sample_time = _sample_time(params_file, scenario)
    steps = max(1, int(round(minutes * 60.0 / sample_time)))
    plan = Plan(params_file, mode='lockstep', ros_args=list(ros_args),
                node_params={n: scenario.node_args(n) for n in (*NODES, 'mpc_controller')})
    context = Context()
    rclpy.init(args=['demo', '--ros-args', *plan.ros_args], context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    director = Director(scenario, context=context, cli_args=plan.node_args('demo'))
    recorder = SimTimeRecorder(RecorderConfig(bag, storage), sample_time, steps + 1,
                               [director.resolve_topic_name(t) for t in SAMPLE_TOPICS])
    loop = _Loop(director, recorder, SingleThreadedExecutor(context=context),
                 {'demo': director}, stop, controller=scenario.controller)
    progress = Progress(stream, minutes, scenario.units()[0])
    timing: Dict[str, Any] = {'steps': steps, 'sample_time_s': sample_time}
    try:
        _start_nodes(loop, plan, context, processes)
        _wait_ready(loop)
        timing['loop_wall_s'] = _run_samples(loop, steps, sample_time, progress)
        for item in director.sent:
            loop.spin_until(item['future'].done, 10.0, 'no parameter service answer')
        timing['actions'] = director.outcomes()
        timing['interrupted'] = stop.is_set()
        timing['samples'] = recorder.sample + 1
    except RuntimeError as err:
        raise DemoError(str(err)) from err
    finally:
        progress.close()
        _close(loop, context)
    return timing
