"""
The QoS profiles of the package's topics (docs/interfaces.md), one definition for every node.

``DATA_QOS``: reliable, keep last 10 (profiles, setpoints, positions, status). ``LATCHED_QOS``:
reliable, transient local, keep last 1, so a subscriber started later still gets the last message
(the design topics, a perturbed plant's true gain, the identification's plan).
"""

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['DATA_QOS', 'LATCHED_QOS']

DATA_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
