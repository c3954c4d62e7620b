#!/usr/bin/env python3
"""A user's plain rclpy node (no space_stable_ins import): the INS fix (/ssins/nav/fix) republished with the
covariance of the team's own error model, as a navigation filter's output would carry it.

Horizontal sigma per axis: the accelerometer bias b (``accel_bias_ug``) and velocity random walk q
(``vrw_ug_sqrt_hz``) integrated twice, sigma^2(t) = (b t^2 / 2)^2 + q^2 t^3 / 3; up: 1 m.  /my/fix carries it,
/my/fix_overconfident the same fix with sigma / ``overconfidence`` (2): a filter that claims twice the
accuracy it has.  Over 0.003 h the other terms of the default scenario (gyro drift, misalignment) add less
than 0.3 % to this sigma.
"""

import math

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import NavSatFix

G = 9.80665             # m/s^2 per g (1 ug = 1e-6 G)


class IntegrityMonitor(Node):
    def __init__(self):
        super().__init__("integrity_monitor")
        self.b = self.declare_parameter("accel_bias_ug", 1.0).value * 1e-6 * G
        self.q = self.declare_parameter("vrw_ug_sqrt_hz", 1.0).value * 1e-6 * G
        self.k = self.declare_parameter("overconfidence", 2.0).value
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(NavSatFix, "/my/fix", qos)
        self.pub_over = self.create_publisher(NavSatFix, "/my/fix_overconfident", qos)
        self.create_subscription(NavSatFix, "/ssins/nav/fix", self.on_fix, qos)

    def sigma(self, t):
        return math.sqrt((0.5 * self.b * t * t) ** 2 + self.q ** 2 * t ** 3 / 3.0)

    def on_fix(self, fix):
        t = fix.header.stamp.sec + 1e-9 * fix.header.stamp.nanosec
        for pub, s in ((self.pub, self.sigma(t)), (self.pub_over, self.sigma(t) / self.k)):
            fix.position_covariance = [s * s, 0.0, 0.0, 0.0, s * s, 0.0, 0.0, 0.0, 1.0]
            fix.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
            pub.publish(fix)


def main():
    rclpy.init()
    node = IntegrityMonitor()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
