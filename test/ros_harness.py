"""
A private rclpy world for one test: a Context, an executor, nodes, and waiting on futures.

Tests wait on futures completed by callbacks or by a polling timer, through
``spin_until_future_complete(..., timeout_sec=...)``; never on sleeps.
"""

import json
from typing import Any, Callable, List, Type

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


def json_of(msg: String) -> dict:
    """Return the JSON content of a std_msgs/String."""
    return json.loads(msg.data)
