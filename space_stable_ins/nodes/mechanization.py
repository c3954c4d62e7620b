"""``mechanization`` node: the navigation computer of Eq. 5-8 (core/simulator.py NavComputerCore) on the
IMU stream; per navigation step a fix, velocity and (with the gimbal angles of that stamp) attitude.

A gap in the sample stamps is filled by holding the last sample, so the navigation steps stay
aligned with the truth; every filled sample is counted, and a run with filled samples ends with
exit status 3, never plain OK.  A jump of more than ``max_gap_samples`` is taken only when the next
sample continues from it (a consumer resumed after a pause re-synchronises; a stray future stamp
is dropped).  It finishes at the producer's end of stream (``/ssins/flow/end``).

Hooks for a user's subclass (docs/nodes.md): :meth:`MechanizationNode.process_sample` (input: each
IMU sample before the navigation computer) and :meth:`MechanizationNode.publish_step` (output: each
navigation step's fix and velocity).
"""

from __future__ import annotations

import math
import struct
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu, NavSatFix

from ..core import mechanization as mech
from ..core.covariance import FixCovariance
from ..core.simulator import C_bp_from_angles, NavComputerCore
from . import adapters as ad
from . import contract as t
from .consumer import CONSUMER_SCENARIO_PARAMS, StreamEnd, consumer_io, stream_scenario
from .diagnostics import diagnostic_array
from .params import FRAME_PARAMS, RUN_PARAMS, Param, declare_all, declare_frames
from .process import EXIT_INCOMPLETE, EXIT_OK, Finished, run_node
from .provenance import HeldStart
from .spinner import steady_clock

if TYPE_CHECKING:
    from collections.abc import Sequence

    from ..core.simulator import NavOutput

NODE_NAME = "mechanization"
ATTITUDE_WAIT_S = 5.0       # wall seconds a step waits for its gimbal angles before giving up
OWN_PARAMS = (
    Param("max_gap_samples", 200, "largest gap in the sample stamps filled by holding the last sample",
          lambda v: v >= 1, "must be >= 1"),
    Param("diagnostics_period_s", 60.0, "sim seconds between /diagnostics", lambda v: v > 0, "must be > 0"),
)
PARAMS = CONSUMER_SCENARIO_PARAMS + OWN_PARAMS + FRAME_PARAMS + RUN_PARAMS


def attitude_from_state(x: np.ndarray, t: float, gimbal_angles_rad: Any) -> np.ndarray:
    """``NavComputerCore.attitude`` for a saved navigation state ``x``: roll, pitch, heading (rad)."""
    C_pi = x[mech.C_].reshape(3, 3)
    C_bn = mech.attitude_bn(x[mech.R_], t, C_pi, C_bp_from_angles(gimbal_angles_rad))
    return Rotation.from_matrix(C_bn).as_euler("ZYX")[::-1]


class MechanizationNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        p = declare_all(self, OWN_PARAMS)           # checked before waiting for a stream's scenario
        self.frames = declare_frames(self)
        scn = stream_scenario(self)
        self.scn = scn
        self.dt = 1.0 / scn.imu_rate
        self.spn = scn.samples_per_nav
        self.max_gap = p["max_gap_samples"]
        self.diag_period = p["diagnostics_period_s"]
        self.nav = NavComputerCore(scn)
        self.fix_cov = FixCovariance(scn)       # the error model's 1-sigma, computed as the run reaches it
        q = t.DATA_QOS
        self.pub_fix = self.create_publisher(NavSatFix, t.TOPIC_NAV_FIX, q)
        self.pub_vel = self.create_publisher(Vector3Stamped, t.TOPIC_NAV_VELOCITY, q)
        self.pub_att = self.create_publisher(Vector3Stamped, t.TOPIC_NAV_ATTITUDE, q)
        self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, q)
        # a copy in before the run's first sample must not anchor the run's sequence (provenance.StartHold)
        self._imu_in = HeldStart(t.TOPIC_IMU, self._on_imu, lambda: self.roster.crowded(self._imu_in.topic),
                                 lambda: self.guard.own_stream, ad.cdr_stamp_ns)
        self.sub_imu = self.create_subscription(Imu, t.TOPIC_IMU, self._imu_in, q, raw=True)
        self._imu_in.topic = self.sub_imu.topic_name         # as remapped: the guard's name for it
        self.sub_angles = self.create_subscription(Vector3Stamped, t.TOPIC_GIMBAL_ANGLES,
                                                   self._on_angles, q)
        io = consumer_io(
            self, scn, {self.sub_imu: t.TOPIC_IMU, self.sub_angles: t.TOPIC_GIMBAL_ANGLES}, [self.sub_imu],
            max_ahead=self.max_gap, frames=self.frames.by_topic,
            waits_for=f"{self.sub_imu.topic_name} (sensor_msgs/Imu from sensor_simulator "
            f"or bag play) and {self.sub_angles.topic_name}")
        self.guard, self.acker, self.roster, self.waiting = io.guard, io.acker, io.roster, io.waiting
        self.end = StreamEnd(self, self._on_end)
        self._fix = NavSatFix()
        self._fix.header.frame_id = self.frames.sensor
        self._vel = Vector3Stamped()
        self._vel.header.frame_id = self.frames.ned
        self._att = Vector3Stamped()
        self._att.header.frame_id = self.frames.ned
        self._next = 0                      # index of the next expected sample
        self._last_f = np.zeros(3)
        self._last_w = np.zeros(3)
        self._angles = {}                   # step-end sample index -> gimbal angles
        self._steps = {}                    # step-end index -> [stamp, t, state, done] not acked yet
        self._no_angles = 0
        self._pending_since = None
        self.create_timer(0.5, self._check_pending, clock=steady_clock())
        self.steps = 0
        self.samples_filled = 0
        self.largest_gap = 0
        self.attitude_missing = 0
        self._jump = None                   # (index, f, w, ns) of a jump past max_gap, taken if the next follows
        self._t = 0.0
        self._next_diag = self.diag_period
        self.get_logger().info(
            f"navigation computer: {scn.imu_rate:g} Hz samples, {scn.nav_rate:g} Hz steps, input "
            f"{self.sub_imu.topic_name}; fix covariance: the error model's 1-sigma (core/covariance.py)"
            + "".join(f"; approximation: {a}" for a in self.fix_cov.approximations))

    # ------------------------------------------------------------------ input
    def _on_imu(self, data, info):
        """A serialized sensor_msgs/Imu, read in place (raw subscription: no deserialisation)."""
        topic = self.sub_imu.topic_name
        self.waiting.arrived = True
        try:
            ns, frame, w, f = ad.imu_from_cdr(data)
        except (struct.error, ValueError):
            return self.guard.drop(topic, "unreadable message")
        f, w = np.array(f), np.array(w)
        seq = info.get("publication_sequence_number")
        if not self.guard.finite(topic, f, w) or self.guard.stamp(topic, ns, frame) is None:
            self.guard.own_stream.passed_over(topic, seq)       # it keeps its place in the sequence
            return
        if not self.guard.own(topic, seq, ns):                 # a foreign copy of the stream
            return
        k = ad.index_of_ns(ns, self.dt)
        if k < self._next:
            return self.guard.drop(topic, "duplicate stamp" if k == self._next - 1 else "out-of-order stamp",
                                   f" (sample {k}, expected {self._next})")
        if k - self._next > self.max_gap and self._next == 0:
            self.guard.warn(topic, "the stream started without this node",
                            f": first sample {k}, but the navigation starts at sample 0 (start this node "
                            "before the simulator or bag play; lockstep pacing waits for it)")
            return self.guard.drop(topic, "stamp jump larger than max_gap_samples",
                                   f" (sample {k}, expected {self._next})")
        if k - self._next > self.max_gap:
            jump, self._jump = self._jump, (k, f, w, ns)
            if jump is None or k != jump[0] + 1:         # wait for the next sample to tell a resync from a stray
                if jump is not None:
                    self.guard.drop(topic, "stamp jump larger than max_gap_samples, not followed",
                                    f" (sample {jump[0]}, expected {self._next})")
                return None
            self._jump = None
            self.guard.warn(topic, "stream resumed after a pause: re-synchronised",
                            f" (samples {self._next}..{jump[0] - 1} missing)")
            self._fill_to(jump[0], topic)
            self._take(*jump[1:])
        elif self._jump is not None:
            self.guard.drop(topic, "stamp jump larger than max_gap_samples, not followed",
                            f" (sample {self._jump[0]}, expected {self._next})")
            self._jump = None
        self._fill_to(k, topic)
        self._take(f, w, ns)
        return None

    def _fill_to(self, k, topic):
        """Samples _next..k-1 never came: hold the last sample over them (counted)."""
        if k <= self._next:
            return
        n_gap = k - self._next
        self.samples_filled += n_gap
        self.largest_gap = max(self.largest_gap, n_gap)
        self.guard.warn(topic, "gap in the sample stamps, filled by holding the last sample",
                        f" ({n_gap} missing before sample {k}; {self.samples_filled} filled so far)")
        while self._next < k:
            self.process_sample(self._last_f, self._last_w, round((self._next + 1) * self.dt * 1e9))

    def _take(self, f, w, ns):
        self._last_f, self._last_w = f, w
        self.process_sample(f, w, ns)
        self.end.progress(ns)

    def process_sample(self, f_p: np.ndarray, omega: np.ndarray, ns: int) -> None:
        """Input hook: IMU sample ``_next`` (specific force f_p, m/s^2, and indicated rate, rad/s, in the
        stable-element frame; its stamp in ns) into the navigation computer (Eq. 5)."""
        k = self._next
        self._next += 1
        out = self.nav.add_sample(f_p, omega, self.dt)
        if out is None:
            return
        stamp = ad.ns_to_stamp(ns, Time())
        self.steps += 1
        self._t = out.t
        self.publish_step(stamp, out, self.fix_cov.variances(out.t))
        # the attitude needs the gimbal angles of the same stamp (another topic: they may come later)
        if self.sub_angles.get_publisher_count() == 0 and k not in self._angles:
            self._no_angles += 1
            if self._no_angles == 1:
                self.get_logger().warning(f"nobody publishes {self.sub_angles.topic_name}: "
                                          "navigation steps without attitude")
            self._steps[k] = [stamp, out.t, None, True]
        else:
            self._steps[k] = [stamp, out.t, self.nav.x.copy(), False]
            self._try_attitude(k)
        self._ack()
        if out.t >= self._next_diag - 1e-9:
            self._next_diag = (math.floor(out.t / self.diag_period + 1e-9) + 1) * self.diag_period
            self.publish_diagnostics()

    def publish_step(self, stamp: Any, out: NavOutput, variances_m2: Sequence[float]) -> None:
        """Output hook: one navigation step (``out``: core.simulator NavOutput, llh in rad/m, v_n in m/s NED)
        as a NavSatFix with its diagonal covariance (``variances_m2``: east, north, up in m^2, the
        core.covariance.FixCovariance of the scenario at ``out.t``) and a velocity."""
        for m in (self._fix, self._vel):
            m.header.stamp = stamp
        ad.fill_fix(self._fix, out.llh, variances_m2)
        ad.set_vec(self._vel.vector, out.v_n)
        self.pub_fix.publish(self._fix)
        self.pub_vel.publish(self._vel)

    def _on_angles(self, msg, info):
        a = msg.vector
        ang = (a.x, a.y, a.z)
        topic = self.sub_angles.topic_name
        if not self.guard.check(topic, msg.header, ang, seq=info.get("publication_sequence_number")):
            return
        k = ad.sample_index(msg.header.stamp, self.dt)
        if (k + 1) % self.spn:
            return                              # only the step ends are needed
        if k in self._steps:
            self._angles[k] = ang
            self._try_attitude(k)
            self._ack()
        elif k >= self._next:                   # ahead of the IMU stream
            self._angles[k] = ang
            if len(self._angles) > 1000:        # nobody consumes them (no IMU input?): bound memory
                del self._angles[min(self._angles)]

    def _try_attitude(self, k):
        step = self._steps[k]
        ang = self._angles.pop(k, None)
        if ang is None or step[3]:
            return
        stamp, t, x, _ = step
        self._att.header.stamp = stamp
        ad.set_vec(self._att.vector, attitude_from_state(x, t, ang))
        self.pub_att.publish(self._att)
        step[3] = True

    def _ack(self):
        """Ack the last step up to which everything is published (steps complete in order)."""
        last = None
        while self._steps:
            k = next(iter(self._steps))
            if not self._steps[k][3]:
                break
            last = self._steps.pop(k)[0]
        if last is not None:
            self.acker.done(last)

    def _check_pending(self):
        """Steady timer: give up on attitudes whose angles did not come within ATTITUDE_WAIT_S (and release the
        IMU stream's start hold once it is due)."""
        self._imu_in.poll()
        if not self._steps:
            self._pending_since = None
            return
        first = next(iter(self._steps))
        now = time.monotonic()
        if self._pending_since is None or self._pending_since[0] != first:
            self._pending_since = (first, now)
        elif now - self._pending_since[1] > ATTITUDE_WAIT_S:
            self.attitude_missing += 1
            self.guard.warn(self.sub_angles.topic_name, "no gimbal angles for a navigation step",
                            f" (sample {first}, waited {ATTITUDE_WAIT_S:g} s): attitude not published")
            self._steps[first][3] = True
            self._pending_since = None
            self._ack()

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> dict[str, Any]:
        vals = {"nav_steps": self.steps, "sim_time_s": self._t, "samples_processed": self._next,
                "samples_filled": self.samples_filled, "largest_gap_samples": self.largest_gap,
                "attitude_missing": self.attitude_missing,
                **self._fix_sigmas()}
        vals.update(self.guard.diagnostic_values())
        vals.update(self.roster.diagnostic_values())
        return vals

    def _fix_sigmas(self):
        east, north, up = self.fix_cov.variances(self._t)
        return {"fix_sigma_north_m": math.sqrt(north), "fix_sigma_east_m": math.sqrt(east),
                "fix_sigma_up_m": math.sqrt(up)}

    def publish_diagnostics(self) -> None:
        bad = self.guard.total + self.samples_filled + self.attitude_missing
        self.pub_diag.publish(diagnostic_array(
            self, "ssins: mechanization", self.diagnostic_values(),
            level=DiagnosticStatus.WARN if bad else DiagnosticStatus.OK,
            message=(f"{self.guard.total} dropped, {self.samples_filled} filled, "
                     f"{self.attitude_missing} attitudes missing") if bad else "OK",
            stamp_ns=round(self._next * self.dt * 1e9)))

    def _on_end(self, end_ns):
        """The producer's stream ended: what never came up to it is missing, then finish."""
        self._imu_in.poll(force=True)
        k_end = ad.index_of_ns(end_ns, self.dt)
        missing = max(0, k_end + 1 - self._next)
        if missing:
            self.samples_filled += missing
            self.largest_gap = max(self.largest_gap, missing)
            self.get_logger().warning(f"end of stream at sample {k_end}: samples {self._next}..{k_end} never came")
        incomplete = self.samples_filled > 0
        self.get_logger().info(
            f"end of stream: {self._next} samples processed, {self.steps} navigation steps"
            + (f"; INCOMPLETE: {self.samples_filled} samples filled or missing (largest gap {self.largest_gap}), "
               f"exit status {EXIT_INCOMPLETE}" if incomplete else "; complete"))
        raise Finished(EXIT_INCOMPLETE if incomplete else EXIT_OK)

    def on_shutdown(self) -> None:
        if self.context.ok():
            self.publish_diagnostics()


def main(args: Sequence[str] | None = None) -> int:
    return run_node(MechanizationNode, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
