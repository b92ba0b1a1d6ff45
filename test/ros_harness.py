"""
A private rclpy world for one test: a Context, an executor, nodes, and waiting on futures.

Tests wait on futures completed by callbacks or by a polling timer, through
``spin_until_future_complete(..., timeout_sec=...)``; never on sleeps.
"""

import json
from typing import Any, Callable, Dict, List, Optional, Type

import rclpy
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import String

TIMEOUT_S = 20.0


class RosHarness:
    """
    The context, executor and nodes of one test; ``close()`` shuts all of it down.

    ``executor_class``: SingleThreadedExecutor (default) or MultiThreadedExecutor (what
    bringup runs the nodes in; each node's callbacks stay mutually exclusive).
    """

    def __init__(self, executor_class: Type[Executor] = SingleThreadedExecutor) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = executor_class(context=self.context)
        self.nodes: List[Node] = []
        self.probe = self.add(Node('test_probe', context=self.context))

    def add(self, node: Node) -> Any:
        """Add a node (built on ``self.context``) to the executor and return it."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_for(self, future: Future, timeout_s: float = TIMEOUT_S) -> Any:
        """Spin until a future completes; fail the test if it does not in time."""
        self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        assert future.done(), f'timed out after {timeout_s} s'
        return future.result()

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float = TIMEOUT_S) -> None:
        """Spin until a predicate holds, checked by a 10 ms timer that completes a future."""
        future = Future()

        def poll() -> None:
            if not future.done() and predicate():
                future.set_result(True)
        timer = self.probe.create_timer(0.01, poll)
        try:
            self.spin_for(future, timeout_s)
        finally:
            self.probe.destroy_timer(timer)

    def collect(self, msg_type: Any, topic: str, qos: Any) -> List[Any]:
        """Subscribe the probe to a topic; return the list its messages are appended to."""
        received: List[Any] = []
        self.probe.create_subscription(msg_type, topic, received.append, qos)
        return received

    def close(self) -> None:
        """Destroy every node and shut the executor and the context down."""
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


def closed_loop(executor_class: Type[Executor] = SingleThreadedExecutor,
                controller_params: Optional[Dict[str, Any]] = None,
                plant_params: Optional[Dict[str, Any]] = None, client: bool = True) -> RosHarness:
    """
    Return a harness running design, svd_controller and plant_sim (parameter overrides).

    Attributes added: ``design``, ``controller``, ``plant`` (the nodes), ``status`` and
    ``setpoints`` (the controller's messages as they come) and, with ``client``, ``client``
    (a parameter client of svd_controller, its services up).
    """
    from cd_control.nodes.svd_controller import SvdControllerNode
    from cd_core.ros.qos import DATA_QOS
    from cd_design.node import DesignNode
    from cd_plant_sim.node import PlantSimNode
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_msgs.msg import Float64MultiArray

    def overrides(values: Optional[Dict[str, Any]]) -> List[Parameter]:
        return [Parameter(k, value=v) for k, v in (values or {}).items()]

    world: Any = RosHarness(executor_class)
    world.design = world.add(DesignNode(context=world.context))
    world.controller = world.add(SvdControllerNode(
        context=world.context, parameter_overrides=overrides(controller_params)))
    world.plant = world.add(PlantSimNode(context=world.context,
                                         parameter_overrides=overrides(plant_params)))
    world.status = world.collect(String, 'controller/status', DATA_QOS)
    world.setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
    if client:
        world.client = AsyncParameterClient(world.probe, 'svd_controller')
        assert world.client.wait_for_services(timeout_sec=10.0)
    return world


def set_param(world: Any, name: str, value: Any) -> Any:
    """Set one svd_controller parameter through ``world.client``; return the result."""
    from rclpy.parameter import Parameter
    return world.spin_for(world.client.set_parameters([Parameter(name, value=value)])).results[0]


def json_of(msg: String) -> dict:
    """Return the JSON content of a std_msgs/String."""
    return json.loads(msg.data)
