"""Stand-ins for the graph's nodes, implementing the flow-control contract with dummy data.

For testing the supervisor and the recorder without the real nodes, and for
measuring the transport alone (no navigation maths)::

    python bench/standin.py <role> --ros-args -p scenario_file:=... [-p die_at:=K]

Roles: ``sensor_simulator`` (Imu + gimbal angles per sample, truth fix and
/clock per nav step, latched scenario; at most ``window_samples`` unacked
samples; exits 0 when every consumer acked the last sample),
``gimbal_controller`` (a gimbal command per sample), ``mechanization`` (a nav
fix per nav step), ``error_monitor`` (error position/analytic per nav step:
x = t metres, y = -t metres; writes ``summary_file`` after the last sample).
Consumers ack every ``ack_every`` (20) samples and the last one.  ``die_at`` (sample index) makes
the node SIGKILL itself there (to test the supervisor).
"""

import json
import os
import signal
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from space_stable_ins.nodes import adapters as ad
from space_stable_ins.nodes import contract as t
from space_stable_ins.nodes.params import load_scenario

CONSUMERS = ["gimbal_controller", "mechanization", "error_monitor", "bag_recorder"]


class StandIn(Node):
    def __init__(self, role):
        super().__init__(role)
        from geometry_msgs.msg import Vector3Stamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu, NavSatFix
        from std_msgs.msg import Header, String
        self.role = role
        self.scn = load_scenario(self)
        self.declare_parameter("die_at", -1)
        self.declare_parameter("summary_file", "")
        self.declare_parameter("window_samples", 200)
        self.declare_parameter("consumers", CONSUMERS)
        self.declare_parameter("ack_every", 20)
        self.die_at = int(self.get_parameter("die_at").value)
        self.ack_every = int(self.get_parameter("ack_every").value)
        self.dt = 1.0 / self.scn.imu_rate
        self.m = self.scn.samples_per_nav
        self.n = round(self.scn.duration * self.scn.imu_rate)
        self.T, self.Header, self.V3, self.Imu, self.Fix, self.String, self.Clock = (
            1.0 / self.scn.nav_rate, Header, Vector3Stamped, Imu, NavSatFix, String, Clock)
        self.done = False
        if role == "sensor_simulator":
            self.consumers = list(self.get_parameter("consumers").value)
            self.window = int(self.get_parameter("window_samples").value)
            self.acked = {n: -1 for n in self.consumers}
            self.create_subscription(Header, t.TOPIC_ACK, self._on_ack, t.DATA_QOS)
            self.pub_imu = self.create_publisher(Imu, t.TOPIC_IMU, t.DATA_QOS)
            self.pub_ang = self.create_publisher(Vector3Stamped, t.TOPIC_GIMBAL_ANGLES, t.DATA_QOS)
            self.pub_fix = self.create_publisher(NavSatFix, t.TOPIC_TRUTH_FIX, t.DATA_QOS)
            self.pub_clock = self.create_publisher(Clock, "/clock", t.DATA_QOS)
            self.pub_scn = self.create_publisher(String, t.TOPIC_SCENARIO, t.LATCHED_QOS)
            from diagnostic_msgs.msg import DiagnosticArray
            self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, t.DATA_QOS)
            import yaml
            self.pub_scn.publish(String(data=yaml.safe_dump(self.scn.raw, sort_keys=False)))
        else:
            self.ack_pub = self.create_publisher(Header, t.TOPIC_ACK, t.DATA_QOS)
            self.create_subscription(Imu, t.TOPIC_IMU, self._on_imu, t.DATA_QOS)
            if role == "gimbal_controller":
                self.out = [self.create_publisher(Vector3Stamped, t.TOPIC_GIMBAL_COMMAND, t.DATA_QOS)]
            elif role == "mechanization":
                self.out = [self.create_publisher(NavSatFix, t.TOPIC_NAV_FIX, t.DATA_QOS)]
            else:
                self.out = [self.create_publisher(Vector3Stamped, t.TOPIC_ERROR_POSITION, t.DATA_QOS),
                            self.create_publisher(Vector3Stamped, t.TOPIC_ERROR_ANALYTIC, t.DATA_QOS)]

    # -- consumers -----------------------------------------------------------
    def _on_imu(self, msg):
        k = ad.sample_index(msg.header.stamp, self.dt)
        if k == self.die_at:
            os.kill(os.getpid(), signal.SIGKILL)
        if self.role == "gimbal_controller":
            out = self.V3()
            out.header.stamp = msg.header.stamp
            self.out[0].publish(out)
        elif (k + 1) % self.m == 0:
            t = (k + 1) * self.dt
            if self.role == "mechanization":
                fix = self.Fix()
                fix.header.stamp = msg.header.stamp
                self.out[0].publish(fix)
            else:
                for pub, sign in zip(self.out, (1.0, -1.0), strict=True):
                    v = self.V3()
                    v.header.stamp = msg.header.stamp
                    v.vector.x, v.vector.y = t, sign * t
                    pub.publish(v)
        if (k + 1) % self.ack_every == 0 or k == self.n - 1:
            ack = self.Header(frame_id=self.get_name())
            ack.stamp = msg.header.stamp
            self.ack_pub.publish(ack)
        if k == self.n - 1:
            if self.role == "error_monitor":
                path = self.get_parameter("summary_file").value
                if path:
                    with open(path, "w") as fh:
                        json.dump({"final": True, "standin": True, "n_samples": self.n}, fh)
            self.done = True

    # -- simulator -----------------------------------------------------------
    def _on_ack(self, msg):
        if msg.frame_id in self.acked:
            k = ad.sample_index(msg.stamp, self.dt)
            self.acked[msg.frame_id] = max(self.acked[msg.frame_id], k)

    def ready(self):
        names = {i.node_name for i in self.get_publishers_info_by_topic(t.TOPIC_ACK)}
        return all(n in names for n in self.consumers)

    def run_simulator(self, executor):
        while not self.ready() and not self.stop:
            executor.spin_once(timeout_sec=0.05)
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.05)
        imu, ang, fix, clock = self.Imu(), self.V3(), self.Fix(), self.Clock()
        wall0 = time.monotonic()
        for k in range(self.n):
            if self.stop:
                return 1
            t_wait = time.monotonic()
            while k - min(self.acked.values()) > self.window and not self.stop:
                executor.spin_once(timeout_sec=0.1)
            if time.monotonic() - t_wait > 0.3:
                self.get_logger().warning(f"sample {k}: waited {time.monotonic() - t_wait:.2f} s for acks "
                                          f"({self.acked})")
            if k == self.die_at:
                os.kill(os.getpid(), signal.SIGKILL)
            ad.sec_to_stamp((k + 1) * self.dt, imu.header.stamp)
            ang.header.stamp = imu.header.stamp
            self.pub_imu.publish(imu)
            self.pub_ang.publish(ang)
            if (k + 1) % self.m == 0:
                fix.header.stamp = imu.header.stamp
                clock.clock = imu.header.stamp
                self.pub_fix.publish(fix)
                self.pub_clock.publish(clock)
            if k % 20 == 0:
                executor.spin_once(timeout_sec=0)
        while min(self.acked.values()) < self.n - 1 and not self.stop:
            executor.spin_once(timeout_sec=0.1)
        if not self.stop:         # like the real simulator: final diagnostics with its own timing
            from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
            wall = time.monotonic() - wall0
            st = DiagnosticStatus(name="ssins: sensor simulator", hardware_id="ssins", message="stand-in")
            st.values = [KeyValue(key="samples_published", value=str(self.n)),
                         KeyValue(key="wall_time_s", value=repr(wall))]
            self.pub_diag.publish(DiagnosticArray(status=[st]))
            t_end = time.monotonic() + 0.2
            while time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.05)
        return 1 if self.stop else 0


def main(argv=None):
    argv = list(sys.argv if argv is None else argv)
    role = argv[1]
    stop = []
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = StandIn(role)
    node.stop = stop
    rc = 0
    from rclpy.experimental import EventsExecutor
    ex = EventsExecutor()
    ex.add_node(node)
    try:
        if role == "sensor_simulator":
            rc = node.run_simulator(ex)
        else:
            while not stop:
                ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
