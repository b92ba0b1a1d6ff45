"""
The relay of :mod:`cd_control.nodes.bump_test` between a remapped controller and the plant.

A controller whose output and positions input are remapped into bump_test (per beam on a
multi-beam machine: ``controller/actuator_setpoints/<beam>``,
``controller/actuator_positions/<beam>``) keeps its own topics; :class:`ControllerRelay`
subscribes its setpoints, hands them to the node (which sends them on, with the dither on top
in dither mode) and sends the controller the actuator positions without the dither.
"""

from typing import Callable, Dict, List, Optional, Sequence, Tuple

from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

__all__ = ['ControllerRelay']

#: Samples of sent setpoints kept to tell which one the plant's positions answer.
KEPT_SAMPLES = 4


class ControllerRelay:
    """
    The controller's side of bump_test, per beam (suffix ``/<beam>``, or '' for one beam).

    Parameters
    ----------
    node : rclpy.node.Node
        bump_test.
    suffixes : sequence of str
        The beams' topic suffixes, in the order their setpoints are stacked.
    input_topic, positions_topic : str
        The controller's remapped setpoints and positions topics (suffixes appended).
    forward : callable
        Called with (suffix, message) for every setpoint message of the controller.

    """

    def __init__(self, node: Node, suffixes: Sequence[str], input_topic: str,
                 positions_topic: str,
                 forward: Callable[[str, Float64MultiArray], None]) -> None:
        self._node, self._suffixes, self._forward = node, list(suffixes), forward
        self.input_topics = [input_topic + s for s in self._suffixes]
        self._relayed: Dict[str, np.ndarray] = {}
        self._sent: Dict[str, List[Tuple[np.ndarray, np.ndarray]]] = {
            s: [] for s in self._suffixes}
        self._pubs = {s: node.create_publisher(Float64MultiArray, positions_topic + s,
                                               DATA_QOS) for s in self._suffixes}
        for suffix, topic in zip(self._suffixes, self.input_topics):
            node.create_subscription(Float64MultiArray, topic,
                                     lambda msg, s=suffix: self._on_setpoints(msg, s),
                                     DATA_QOS)

    def controller_publishes(self) -> bool:
        """Return True while a controller publishes the relayed setpoints (of any beam)."""
        return any(self._node.count_publishers(t) > 0 for t in self.input_topics)

    def setpoints(self) -> Optional[np.ndarray]:
        """Return the controller's last setpoints, every beam stacked; None until all came."""
        if len(self._relayed) < len(self._suffixes):
            return None
        return np.concatenate([self._relayed[s] for s in self._suffixes])

    def _on_setpoints(self, msg: Float64MultiArray, suffix: str) -> None:
        try:
            self._relayed[suffix] = codec.finite_or_raise(codec.from_msg(msg),
                                                          'relayed setpoints' + suffix)
        except codec.CodecError as err:
            self._node.get_logger().warning(str(err), throttle_duration_sec=5.0)
            return
        self._forward(suffix, msg)

    def sent(self, suffix: str, setpoints: np.ndarray, dither: np.ndarray) -> None:
        """Remember a beam's setpoints sent to the plant and the dither in them."""
        self._sent[suffix] = (self._sent[suffix] + [(setpoints, dither)])[-KEPT_SAMPLES:]

    def positions(self, suffix: str, positions: np.ndarray) -> None:
        """
        Send the controller a beam's positions, without the dither.

        A controller that sees its actuators somewhere it did not put them re-anchors there,
        which would add each dither step into its own setpoints; without the dither it sees
        the positions it commanded, and the dither's effect on the profile as a disturbance.
        The dither taken off is that of the sent setpoints nearest to the positions.
        """
        offset: np.ndarray = np.zeros_like(positions)
        sent = [(s, d) for s, d in self._sent[suffix] if s.shape == positions.shape]
        if sent:
            gaps = [np.max(np.abs(positions - s)) for s, _ in sent]
            offset = sent[int(np.argmin(gaps))][1]
        self._pubs[suffix].publish(codec.to_msg(positions - offset, ('actuator',)))
