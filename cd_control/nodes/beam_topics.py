"""
The topics of a controller node on a multi-beam model (svd_controller, mpc_controller).

:class:`BeamTopics` subscribes ``actuator_positions/<beam>`` and ``profile/<measurement>`` for
every beam and measurement of a multi-beam model (:mod:`cd_core.model`), checks each message
(length, finite positions; refused messages are counted and logged, throttled), and calls the
node back with the stacked arrays once every beam has sent new positions (or every measurement
a profile; a profile waits for the first positions of every beam, whichever comes first); it
publishes the setpoints of every beam (``actuator_setpoints/<beam>``, actuator units) and the
node's JSON status (``<node>/status``). The conversion to and from Float64MultiArray is the
package's codec.
"""

import json
from typing import Any, Callable, Dict, Optional

from cd_core.limits import ActuatorLimits
from cd_core.metrics import two_sigma
from cd_core.model import CdModel
from cd_core.ros import codec
from cd_core.ros.params import RejectionCounter
from cd_core.ros.qos import DATA_QOS
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

__all__ = ['BeamTopics', 'finite_two_sigma']


def finite_two_sigma(profile: np.ndarray) -> Optional[float]:
    """Return the 2-sigma of a profile's finite values; None when none is finite."""
    return two_sigma(profile) if np.any(np.isfinite(profile)) else None


class BeamTopics:
    """
    The per-beam and per-measurement topics of one multi-beam controller node.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the publishers and subscriptions.
    model : CdModel
        The multi-beam model: its beams and measurements name the topics.
    on_positions : callable
        Called with the stacked positions (all beams, actuator units) once every beam has
        sent positions since the last call (a sample's positions, complete).
    on_profile : callable
        Called with the stacked profile (all measurements, their units) once a profile of
        every measurement has arrived since the last call.

    """

    def __init__(self, node: Node, model: CdModel, on_positions: Callable[[np.ndarray], None],
                 on_profile: Callable[[np.ndarray], None]) -> None:
        self.beams = dict(zip((b.name for b in model.beams), model.beam_slices()))
        self.bins = dict(zip((m.name for m in model.measurements), model.measurement_slices()))
        self._model = model
        self._on_positions_cb, self._on_profile_cb = on_positions, on_profile
        self._positions: Dict[str, np.ndarray] = {}
        self._fresh: set = set()  # beams whose positions came since the last callback
        self._profiles: Dict[str, np.ndarray] = {}
        self.rejections = RejectionCounter(node.get_logger(), 'controller input')
        self._pubs = {name: node.create_publisher(Float64MultiArray,
                                                  f'actuator_setpoints/{name}', DATA_QOS)
                      for name in self.beams}
        self._status_pub = node.create_publisher(String, f'{node.get_name()}/status', DATA_QOS)
        for name in self.beams:
            node.create_subscription(Float64MultiArray, f'actuator_positions/{name}',
                                     lambda msg, n=name: self._on_positions(n, msg), DATA_QOS)
        for name in self.bins:
            node.create_subscription(Float64MultiArray, f'profile/{name}',
                                     lambda msg, n=name: self._on_profile(n, msg), DATA_QOS)

    def stacked_positions(self) -> np.ndarray:
        """Return the last positions of every beam, stacked (actuator units)."""
        return np.concatenate([self._positions[b] for b in self.beams])

    def _on_positions(self, beam: str, msg: Float64MultiArray) -> None:
        part, topic = self.beams[beam], f'actuator_positions/{beam}'
        try:
            values = codec.finite_or_raise(codec.from_msg(
                msg, (part.stop - part.start,), what=topic), topic)
        except codec.CodecError as err:
            self.rejections.reject(str(err))
            return
        self._positions[beam] = values
        self._fresh.add(beam)
        if len(self._fresh) == len(self.beams):
            self._fresh = set()
            self._on_positions_cb(self.stacked_positions())
            self._deliver_profile()

    def _on_profile(self, measurement: str, msg: Float64MultiArray) -> None:
        part = self.bins[measurement]
        try:
            values = codec.from_msg(msg, (part.stop - part.start,),
                                    what=f'profile/{measurement}')
        except codec.CodecError as err:
            self.rejections.reject(str(err))
            return
        self._profiles[measurement] = values
        self._deliver_profile()

    def _deliver_profile(self) -> None:
        """
        Hand over a complete profile once every beam's positions are known as well.

        DDS keeps no order between topics: the first profile may come before the first
        positions, and a lockstep plant would wait for setpoints forever if it were dropped.
        """
        if len(self._profiles) < len(self.bins) or len(self._positions) < len(self.beams):
            return
        profile = np.concatenate([self._profiles[m] for m in self.bins])
        self._profiles = {}
        self._on_profile_cb(profile)

    def publish_setpoints(self, setpoints: np.ndarray, limits: ActuatorLimits,
                          profile: np.ndarray) -> Dict[str, Any]:
        """
        Publish every beam's setpoints (stacked, actuator units); return their figures.

        The figures are ``two_sigma`` (per measurement, on the sheet, of ``profile``'s finite
        bins; None when it has none) and ``zones_at_limit`` (per beam, zones at their range
        under ``limits``, which are in the units of ``setpoints``).
        """
        for name, part in self.beams.items():
            self._pubs[name].publish(codec.to_msg(setpoints[part], 'actuator'))
        at_limit = limits.at_range(setpoints)
        sheets = zip(self._model.measurement_slices(), self._model.measurements)
        return {'two_sigma': [finite_two_sigma(profile[s][m.on_sheet]) for s, m in sheets],
                'zones_at_limit': {n: int(np.count_nonzero(at_limit[p]))
                                   for n, p in self.beams.items()}}

    def publish_status(self, status: Dict[str, Any]) -> None:
        """Publish the node's status as JSON."""
        self._status_pub.publish(String(data=json.dumps(status)))
