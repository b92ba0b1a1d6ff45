"""
A bare relay, the baseline of the latency benchmark: answers each profile with n values.

``python bench/relay_node.py N``: subscribes ``profile`` and publishes ``actuator_setpoints`` of
N zeros through the same codec and QoS as the controller, doing nothing else.
"""

from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cd_core.ros import codec  # noqa: E402
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402


def main() -> int:
    """Relay until SIGINT or SIGTERM."""
    n = int(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node('relay')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Float64MultiArray, 'actuator_setpoints', qos)
    answer = np.zeros(n)

    def on_profile(msg: Float64MultiArray) -> None:
        codec.from_msg(msg)
        pub.publish(codec.to_msg(answer, 'actuator'))
    node.create_subscription(Float64MultiArray, 'profile', on_profile, qos)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
