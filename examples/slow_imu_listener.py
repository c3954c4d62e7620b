#!/usr/bin/env python3
"""A user's plain rclpy node (no space_stable_ins import), slow on purpose: ``work_s`` (2 ms) of work per IMU
message, then one Vector3Stamped on /my/imu_seen with the IMU message's stamp (vector.x: how many it has
seen, vector.y: the message's x specific force).

In lockstep with ``lockstep_on=["/my/imu_seen"]`` the simulator never runs more than its window (200 samples)
ahead of this node, so the node loses nothing; its subscription is reliable with a depth (1000) above the
window.
"""

import time

import rclpy
from geometry_msgs.msg import Vector3Stamped
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu


class SlowListener(Node):
    def __init__(self):
        super().__init__("slow_listener")
        self.work_s = self.declare_parameter("work_s", 0.002).value
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(Vector3Stamped, "/my/imu_seen", qos)
        self.create_subscription(Imu, "/ssins/imu", self.on_imu, qos)
        self.seen = 0

    def on_imu(self, msg):
        time.sleep(self.work_s)             # the node's work
        self.seen += 1
        out = Vector3Stamped()
        out.header = msg.header
        out.vector.x = float(self.seen)
        out.vector.y = msg.linear_acceleration.x
        self.pub.publish(out)


def main():
    rclpy.init()
    node = SlowListener()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
