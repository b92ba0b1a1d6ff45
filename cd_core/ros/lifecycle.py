"""
Managed (lifecycle) versions of the package's nodes, with ``rclpy.lifecycle``.

:func:`managed` makes a subclass of a node class and ``rclpy.lifecycle.LifecycleNode``: the node
is built (parameters declared and checked, topics created) but stays quiet until it is
configured and activated through the standard lifecycle services (``~/change_state``,
``~/get_state``, as ``ros2 lifecycle set /plant_sim activate`` uses). The node class supplies
what each state means through three hooks:

- ``_lifecycle_pause()``: called at construction and on deactivate, cleanup and shutdown
  (plant_sim stops simulating; svd_controller holds the actuators);
- ``_lifecycle_resume()``: called on activate;
- ``_lifecycle_reset()``: called on cleanup (back to unconfigured).

``self.lifecycle`` holds the primary state (``unconfigured``, ``inactive``, ``active``,
``finalized``). A hook that raises fails the transition (the reason is logged).
"""

import time
from typing import Any, List, Optional, Sequence, Tuple, Type

from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.task import Future

__all__ = ['LIFECYCLE_STATES', 'LifecycleDriver', 'ManagedMixin', 'TRANSITIONS',
           'change_state_request', 'managed']

LIFECYCLE_STATES = ('unconfigured', 'inactive', 'active', 'finalized')
TRANSITIONS = ('configure', 'activate', 'deactivate', 'cleanup', 'shutdown')
#: Wall seconds a driver waits for a lifecycle service's reply before asking the node's state.
RESPONSE_TIMEOUT_S = 5.0


class ManagedMixin:
    """The transition callbacks of a managed node; see :func:`managed`."""

    lifecycle = 'unconfigured'

    def _run_hook(self, hook: str, target: str) -> TransitionCallbackReturn:
        try:
            getattr(self, hook)()
        except Exception as err:  # noqa: B902 - a failed transition, never a dead node
            self.get_logger().error(f'transition to {target} failed: {err}')
            return TransitionCallbackReturn.FAILURE
        self.lifecycle = target
        self.get_logger().info(f'lifecycle: {target}')
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        """
        Destroy the node and its lifecycle state machine.

        rclpy 7.1's LifecycleNode leaves the state machine to the garbage collector; collected
        later (in a forked child, e.g. flake8's worker pool) it crashes CPython 3.12.
        """
        machine = getattr(self, '_state_machine', None)
        super().destroy_node()
        if machine is not None:
            machine.destroy_when_not_in_use()

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Unconfigured -> inactive: the parameters were checked at construction."""
        return self._run_hook('_lifecycle_pause', 'inactive')

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Inactive -> active: resume (and activate managed publishers, if any)."""
        result = self._run_hook('_lifecycle_resume', 'active')
        if result != TransitionCallbackReturn.SUCCESS:
            return result
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Active -> inactive: pause; the actuators hold."""
        self.lifecycle = 'inactive'  # before the hook: no sample may slip through
        result = self._run_hook('_lifecycle_pause', 'inactive')
        if result != TransitionCallbackReturn.SUCCESS:
            return result
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Inactive -> unconfigured: reset the node's run state."""
        return self._run_hook('_lifecycle_reset', 'unconfigured')

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Any -> finalized: pause for good."""
        self.lifecycle = 'finalized'
        return self._run_hook('_lifecycle_pause', 'finalized')


def managed(node_class: Type[Node]) -> Type[Node]:
    """
    Return the managed variant of a node class (a subclass of it and of LifecycleNode).

    The node class's ``super().__init__(name, **kwargs)`` then reaches LifecycleNode, which
    creates the lifecycle services; the node starts paused (``_lifecycle_pause``).
    """

    def __init__(self: Any, **kwargs: Any) -> None:
        node_class.__init__(self, **kwargs)
        self._lifecycle_pause()

    return type(f'Managed{node_class.__name__}', (ManagedMixin, node_class, LifecycleNode),
                {'__init__': __init__, '__doc__': f'{node_class.__name__}, managed (lifecycle).'})


def change_state_request(label: str) -> Any:
    """
    Return a lifecycle_msgs/ChangeState request for a transition by its label.

    ``configure``, ``activate``, ``deactivate``, ``cleanup`` or ``shutdown``: the state machine
    picks the transition of that label from the current state, as ``ros2 lifecycle set`` does.
    """
    if label not in TRANSITIONS:
        raise ValueError(f"unknown transition {label!r} (known: {', '.join(TRANSITIONS)})")
    request = ChangeState.Request()
    request.transition.label = label
    return request


class LifecycleDriver:
    """
    Take managed nodes up through their lifecycle services: configure each, then activate each.

    Asynchronous: :meth:`poll` (called from a timer of ``node``) sends the next request once
    the previous answered, so the driver never blocks an executor. The order of ``targets``
    is the activation order (svd_controller before plant_sim: the first profile is answered).
    A reply can be lost (DDS drops a service response whose reader it has not matched yet:
    'failed to send response (timeout)'); a request unanswered after ``response_timeout_s``
    is followed by a ``get_state`` query, and the step counts as done when the node is in the
    transition's goal state, else the transition is asked again.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose clients call the services.
    targets : sequence of str
        Node names, relative to ``node``'s namespace.
    period_s : float
        Wall period of the polling timer.
    response_timeout_s : float
        Wall seconds to wait for a reply before asking the node's state.

    """

    #: The state each transition leads to.
    GOAL = {'configure': 'inactive', 'activate': 'active'}

    def __init__(self, node: Node, targets: Sequence[str], period_s: float = 0.05,
                 response_timeout_s: float = RESPONSE_TIMEOUT_S) -> None:
        self._node = node
        self._steps: List[Tuple[str, str]] = [(t, 'configure') for t in targets] + \
            [(t, 'activate') for t in targets]
        self._clients = {t: node.create_client(ChangeState, f'{t}/change_state')
                         for t in targets}
        self._state_clients = {t: node.create_client(GetState, f'{t}/get_state')
                               for t in targets}
        self._pending: Optional[Future] = None
        self._asking_state = False  # the pending request is a get_state query
        self._sent_at = 0.0
        self._timeout_s = float(response_timeout_s)
        #: Replies that did not come in time (each followed by a get_state query).
        self.lost_replies = 0
        self.done = False
        self.failure: Optional[str] = None
        self._timer = node.create_timer(period_s, self.poll)

    def poll(self) -> None:
        """Send the next request, take the answer of the last one, or ask after a lost one."""
        if self.done or self.failure:
            return
        if self._pending is not None:
            if not self._pending.done():
                if time.monotonic() - self._sent_at >= self._timeout_s:
                    self._give_up_on_reply()
                return
            self._take_answer()
            if self._pending is not None or self.failure:
                return
        if not self._steps:
            self.done = True
            self._node.destroy_timer(self._timer)
            return
        target, label = self._steps[0]
        if self._clients[target].service_is_ready():
            self._send(self._clients[target], change_state_request(label), asking_state=False)

    def _send(self, client: Any, request: Any, asking_state: bool) -> None:
        self._pending = client.call_async(request)
        self._asking_state, self._sent_at = asking_state, time.monotonic()

    def _give_up_on_reply(self) -> None:
        """Forget an unanswered request and ask the target's state instead."""
        target, _ = self._steps[0]
        client = self._state_clients[target] if self._asking_state else self._clients[target]
        client.remove_pending_request(self._pending)
        self._pending = None
        self.lost_replies += 1
        self._node.get_logger().warning(f'{target}: no reply within {self._timeout_s:g} s; '
                                        'asking its state')
        self._send(self._state_clients[target], GetState.Request(), asking_state=True)

    def _take_answer(self) -> None:
        """Take the answer of a transition or of a state query; step on, or ask again."""
        target, label = self._steps[0]
        result, asked_state = self._pending.result(), self._asking_state
        self._pending = None
        if asked_state:
            if result is not None and result.current_state.label == self.GOAL[label]:
                self._finish_step()
            # else not there yet: poll sends the transition again
            return
        if result is None or not result.success:
            self._steps.pop(0)
            self.failure = f'{target}: lifecycle transition {label} failed'
            return
        self._finish_step()

    def _finish_step(self) -> None:
        target, label = self._steps.pop(0)
        self._node.get_logger().info(f'{target}: {label} done')
