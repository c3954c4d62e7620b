"""``gimbal_controller`` node: the platform servo (core/servo.py), nulling the comagnetometer-indicated
rotation; one torque command per IMU sample, and a gimbal-lock watch on the middle gimbal angle.

With a ``platform:`` scenario (four gimbals, Sect. 3.1): ``servo.PlatformController`` on the
comagnetometer signal (Eq. 2 output, ``/ssins/comag/signal``) instead of the single-inertia PID on
the IMU rate, the scenario's servo design (``servo_*`` parameters unused), its divergence monitor
(``platform.ControllerMonitor``: the run fails), the gimbal-lock watch on the inner gimbal pick-off.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import Imu

from ..core import platform as pf
from ..core.servo import PlatformController, ServoController, ServoGains
from . import adapters as ad
from . import contract as t
from . import flow
from .consumer import CONSUMER_SCENARIO_PARAMS, StreamEnd, consumer_io, stream_scenario
from .diagnostics import diagnostic_array
from .params import FRAME_PARAMS, RUN_PARAMS, NodeParameterError, Param, declare_all, declare_frames
from .process import EXIT_INCOMPLETE, EXIT_OK, Finished, NodeRuntimeError, run_node

if TYPE_CHECKING:
    from collections.abc import Sequence

NODE_NAME = "gimbal_controller"
_G = ServoGains()
OWN_PARAMS = (
    Param("servo_inertia", _G.inertia, "single-inertia servo: stable-element inertia, kg m^2 (without platform:)"),
    Param("servo_bandwidth_hz", _G.bandwidth_hz, "single-inertia servo: loop bandwidth, Hz"),
    Param("servo_zeta", _G.zeta, "single-inertia servo: damping ratio"),
    Param("servo_integral_ratio", _G.integral_ratio, "single-inertia servo: integral corner / bandwidth"),
    Param("ack_every", 20, "lockstep: one ack per this many samples", lambda v: v >= 1, "must be >= 1"),
    Param("gimbal_lock_warn_deg", 80.0, "warn when the watched gimbal angle exceeds this, deg",
          lambda v: 0 < v < 90, "must be in (0, 90) deg"),
    Param("diagnostics_period_s", 60.0, "sim seconds between /diagnostics", lambda v: v > 0, "must be > 0"),
)
PARAMS = CONSUMER_SCENARIO_PARAMS + OWN_PARAMS + FRAME_PARAMS + RUN_PARAMS


class GimbalControllerNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        p = declare_all(self, OWN_PARAMS)           # checked before waiting for a stream's scenario
        self.frames = declare_frames(self)
        gains = ServoGains(inertia=p["servo_inertia"], bandwidth_hz=p["servo_bandwidth_hz"], zeta=p["servo_zeta"],
                           integral_ratio=p["servo_integral_ratio"])
        try:
            servo = ServoController(gains)
        except ValueError as exc:
            raise NodeParameterError(f"parameters 'servo_*': {exc}") from None
        scn = stream_scenario(self)
        self.dt = 1.0 / scn.imu_rate
        self.platform = scn.platform
        self.servo = servo if self.platform is None else PlatformController(self.platform)
        self.monitor = pf.ControllerMonitor(self.platform) if self.platform is not None else None
        ack_every = p["ack_every"]
        self.lock_deg = p["gimbal_lock_warn_deg"]
        self.diag_period = p["diagnostics_period_s"]
        q = t.DATA_QOS
        self.pub_cmd = self.create_publisher(Vector3Stamped, t.TOPIC_GIMBAL_COMMAND, q)
        self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, q)
        if self.platform is None:
            topic_in, what, topic_lock, self.lock_gimbal = t.TOPIC_IMU, "sensor_msgs/Imu", t.TOPIC_GIMBAL_ANGLES, \
                "middle"
            self.sub_in = self.create_subscription(Imu, t.TOPIC_IMU, self._on_imu, q, raw=True)
        else:
            topic_in, what, topic_lock, self.lock_gimbal = t.TOPIC_COMAG_SIGNAL, \
                "geometry_msgs/Vector3Stamped", t.TOPIC_GIMBAL_PICKOFFS, "inner"
            self.sub_in = self.create_subscription(Vector3Stamped, topic_in, self._on_signal, q, raw=True)
        self.sub_angles = self.create_subscription(Vector3Stamped, topic_lock, self._on_angles, q)
        io = consumer_io(
            self, scn, {self.sub_in: topic_in, self.sub_angles: topic_lock}, [self.sub_in],
            ack_every=ack_every, frames=self.frames.by_topic,
            waits_for=f"{self.sub_in.topic_name} ({what} from sensor_simulator "
            "or bag play)")
        self.guard, self.acker, self.roster, self.waiting = io.guard, io.acker, io.roster, io.waiting
        self.end = StreamEnd(self, self._on_end)
        self._cmd = Vector3Stamped()
        self._cmd.header.frame_id = self.frames.sensor
        self._cmd_writer = ad.CdrWriter(self._cmd, ["vector"])
        self.gaps = flow.StampGaps()           # samples missed (realtime pacing: a consumer never blocks)
        self.commands = 0
        self._t = 0.0
        self._next_diag = self.diag_period
        self.lock_angle_deg = 0.0             # the watched gimbal: middle (single inertia) or inner (platform)
        self.max_lock_angle_deg = 0.0
        self.near_lock = False
        self.lock_events = 0
        design = (f"bandwidth {gains.bandwidth_hz:g} Hz, zeta {gains.zeta:g}, integral ratio "
                  f"{gains.integral_ratio:g}, inertia {gains.inertia:g} kg m^2" if self.platform is None else
                  f"four-gimbal platform, {pf.describe(self.platform)} (the scenario's; servo_* unused)")
        self.get_logger().info(f"servo: {design}, dt {self.dt:g} s; input {self.sub_in.topic_name}, output "
                               f"{self.pub_cmd.topic_name}")

    def _on_imu(self, data, info):
        """A serialized sensor_msgs/Imu, read in place (raw subscription); the command goes out raw."""
        got = self._checked(data, ad.imu_from_cdr, info)
        if got is not None:
            self._command(got[0], self.servo.update(got[1], self.dt))

    def _on_signal(self, data, info):
        """A serialized Vector3Stamped comagnetometer signal (platform scenario), read in place."""
        got = self._checked(data, ad.vector3_from_cdr, info)
        if got is None:
            return
        ns, y = got
        tau = self.servo.update(y)
        try:
            self.monitor.check(y, self.servo.theta_hat, ns * 1e-9)
        except pf.PlatformDivergence as exc:
            raise NodeRuntimeError(str(exc)) from None
        self._command(ns, tau)

    def _checked(self, data, decode, info):
        """(stamp ns, vector) of a raw message on the input topic, or None (dropped and counted)."""
        topic = self.sub_in.topic_name
        self.waiting.arrived = True
        try:
            ns, frame, v = decode(data)[:3]
        except (struct.error, ValueError):
            self.guard.drop(topic, "unreadable message")
            return None
        seq = info.get("publication_sequence_number")
        return (ns, v) if self.guard.check_parts(topic, ns, frame, v, seq=seq) else None

    def _command(self, ns, tau):
        """Publish the torque command (N m) computed from the sample stamped ``ns``; ack it."""
        k = ad.index_of_ns(ns, self.dt)
        missed = self.gaps.see(k)
        if missed:
            self.guard.warn(self.sub_in.topic_name, "gap in the sample stamps (controller goes on)",
                            f" ({missed} missed before sample {k}; {self.gaps.missed} so far)")
        self.pub_cmd.publish(self._cmd_writer.encode(ns, tau))
        self.commands += 1
        self.acker.done(ns)
        self.end.progress(ns)
        self._t = ns * 1e-9
        if self._t >= self._next_diag - 1e-9:
            self._next_diag = (math.floor(self._t / self.diag_period + 1e-9) + 1) * self.diag_period
            self.publish_diagnostics()

    def _on_angles(self, msg, info):
        a = msg.vector
        if not self.guard.check(self.sub_angles.topic_name, msg.header, (a.x, a.y, a.z),
                                seq=info.get("publication_sequence_number")):
            return
        self.lock_angle_deg = math.degrees(a.y if self.platform is None else a.x)
        self.max_lock_angle_deg = max(self.max_lock_angle_deg, abs(self.lock_angle_deg))
        near = abs(self.lock_angle_deg) > self.lock_deg
        if near:
            axis = "y" if self.platform is None else "x"
            self.get_logger().warning(
                f"gimbal-lock proximity: {self.lock_gimbal} gimbal angle {self.lock_angle_deg:.2f} deg "
                f"(|{axis}| > {self.lock_deg:g} deg) at t = {ad.stamp_to_sec(msg.header.stamp):.3f} s",
                throttle_duration_sec=5.0)
        if near != self.near_lock:
            self.near_lock = near
            self.lock_events += near
            self.publish_diagnostics()

    def diagnostic_values(self) -> dict[str, Any]:
        g = self.lock_gimbal
        vals = {"commands_published": self.commands, "sim_time_s": self._t,
                "samples_missing": self.gaps.missed, f"{g}_gimbal_deg": self.lock_angle_deg,
                f"max_abs_{g}_gimbal_deg": self.max_lock_angle_deg,
                "gimbal_lock_warn_deg": self.lock_deg, "gimbal_lock_events": self.lock_events}
        vals.update(self.guard.diagnostic_values())
        vals.update(self.roster.diagnostic_values())
        return vals

    def publish_diagnostics(self) -> None:
        if self.near_lock:
            level, text = DiagnosticStatus.WARN, (f"gimbal-lock proximity: {self.lock_gimbal} gimbal "
                                                  f"{self.lock_angle_deg:.1f} deg")
        elif self.guard.total:
            level, text = DiagnosticStatus.WARN, f"{self.guard.total} input messages dropped"
        else:
            level, text = DiagnosticStatus.OK, "OK"
        self.pub_diag.publish(diagnostic_array(self, "ssins: gimbal controller", self.diagnostic_values(),
                                               level=level, message=text, stamp_ns=round(self._t * 1e9)))

    def _on_end(self, end_ns):
        """The producer's stream ended: a command for every sample up to it, else exit status 3."""
        missing = self.gaps.missed + max(0, ad.index_of_ns(end_ns, self.dt) - self.gaps.last
                                          if self.gaps.last is not None else ad.index_of_ns(end_ns, self.dt) + 1)
        self.get_logger().info(f"end of stream: {self.commands} commands"
                               + (f"; INCOMPLETE: {missing} samples missed, exit status {EXIT_INCOMPLETE}"
                                  if missing else "; complete"))
        raise Finished(EXIT_INCOMPLETE if missing else EXIT_OK)

    def on_shutdown(self) -> None:
        if self.context.ok():
            self.publish_diagnostics()


def main(args: Sequence[str] | None = None) -> int:
    return run_node(GimbalControllerNode, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
