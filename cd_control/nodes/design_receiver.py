"""
How the controller-side nodes take a design: the latched design topics, or a design file.

``svd_controller``, ``mpc_controller`` and ``cd_monitor`` all follow the design node's latched
topics ``design/U``, ``design/V``, ``design/sigma`` (and ``design/modes`` for the controller)
and ``design/summary`` (reliable, transient-local, keep last 1), or read ``design_file``
instead. :class:`DesignParts` keeps the latest part of each topic, decoded and checked, and says
when a full set is there; what a node then checks (shapes, the design hash it runs) stays with
the node. :func:`read_design_file` loads a file with one error type for every way it can fail.
"""

import json
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

from cd_control.svd.design_input import check_summary, DesignRejected, parse_summary
from cd_core.ros import codec
from cd_core.ros.qos import LATCHED_QOS
from cd_design.design_files import Design, DesignFileError, load_design
import numpy as np
from rclpy.node import Node
from rclpy.subscription import Subscription
from std_msgs.msg import Float64MultiArray, String

__all__ = ['checked_summary', 'DesignParts', 'json_summary', 'read_design_file', 'REQUIRED']

#: The parts without which no design is complete (``modes`` is optional).
REQUIRED = ('U', 'V', 'sigma', 'summary')


def checked_summary(text: str) -> Dict[str, Any]:
    """Return a summary the controllers can use (DesignRejected naming a bad field)."""
    summary = parse_summary(text)
    check_summary(summary)
    return summary


def json_summary(text: str) -> Dict[str, Any]:
    """Return any JSON object as the summary (ValueError otherwise): the monitor's reading."""
    summary = json.loads(text)
    if not isinstance(summary, dict):
        raise ValueError('design/summary is not a JSON object')
    return summary


class DesignParts:
    """
    The latest part of each design topic, decoded; subscribes to the topics on ``node``.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose subscriptions receive the parts.
    on_part : callable
        Called with the topic's key ('U', 'V', 'sigma', 'modes' or 'summary') and the message.
    arrays : sequence of str
        The array topics to follow under ``design/``.
    follow : bool
        Subscribe now (False: only once :meth:`follow` is called; a node reading a design file
        does not follow the topics).

    """

    def __init__(self, node: Node, on_part: Callable[[str, Any], None],
                 arrays: Sequence[str] = ('U', 'V', 'sigma'), follow: bool = True) -> None:
        self.parts: Dict[str, Any] = {}
        self._node, self._on_part, self._arrays = node, on_part, tuple(arrays)
        self._subscriptions: List[Subscription] = []
        if follow:
            self.follow()

    @property
    def following(self) -> bool:
        """Return whether the design topics are subscribed."""
        return bool(self._subscriptions)

    def follow(self) -> None:
        """
        Subscribe to the design topics (nothing if already); the latched parts come again.

        A node that reads a design file does not follow the topics: every subscription adds
        wait-set entries (and QoS event handlers) that each sample's executor pass pays for.
        """
        if self._subscriptions:
            return
        node, on_part = self._node, self._on_part
        self._subscriptions = [
            node.create_subscription(Float64MultiArray, f'design/{key}',
                                     lambda msg, k=key: on_part(k, msg), LATCHED_QOS)
            for key in self._arrays]
        self._subscriptions.append(node.create_subscription(
            String, 'design/summary', lambda msg: on_part('summary', msg), LATCHED_QOS))

    def unfollow(self) -> None:
        """Drop the design topics' subscriptions and the parts kept from them."""
        for subscription in self._subscriptions:
            self._node.destroy_subscription(subscription)
        self._subscriptions = []
        self.parts = {}

    def offer(self, key: str, msg: Any, decode_summary: Callable[[str], Dict[str, Any]],
              rows: Optional[Mapping[str, int]] = None) -> bool:
        """
        Decode and keep one part; return whether U, V, sigma and a summary are all there.

        Raises
        ------
        DesignRejected, ValueError, codec.CodecError
            For a part that cannot be decoded (``decode_summary``'s errors for the summary,
            a matrix that is not 2-D or whose row count is not ``rows[key]``, when ``rows`` is
            given); the part kept before stays.

        """
        if key == 'summary':
            part: Any = decode_summary(msg.data)
        elif key == 'sigma':
            part = codec.from_msg(msg, what='design/sigma')
        else:
            # With ``rows``, every matrix must be 2-D (of that many rows, where given).
            shape = None if rows is None else (rows.get(key), None)
            part = codec.from_msg(msg, shape, what=f'design/{key}')
        self.parts[key] = part
        return all(k in self.parts for k in REQUIRED)

    def arrays(self) -> tuple:
        """Return (U, V, sigma as a vector, summary) of the parts kept."""
        parts = self.parts
        return parts['U'], parts['V'], np.ravel(parts['sigma']), parts['summary']


def read_design_file(path: str, convert: Callable[[Design], Any] = lambda design: design) -> Any:
    """
    Return ``convert`` of the design in a file or folder.

    Raises
    ------
    DesignRejected
        Saying why the file cannot be read or converted (``convert``'s own DesignRejected
        passes through unchanged).

    """
    try:
        return convert(load_design(path))
    except DesignRejected:
        raise
    except DesignFileError as err:
        raise DesignRejected(f'design_file {path}: {err}') from err
    except Exception as err:  # noqa: B902 - a corrupt file must not escape as a crash
        reason = str(err).replace('\n', ' ') or type(err).__name__
        raise DesignRejected(f'design_file {path} is unreadable: {reason}') from err
