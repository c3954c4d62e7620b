"""``sensor_simulator`` node: vehicle truth, stable element and instruments, in simulated time.

A thin adapter over :class:`core.simulator.SensorSimulatorCore`: one IMU
sample per step, published as fast as the consumers allow (deterministic flow
control, below).  The node runs on wall time (it publishes ``/clock``; it must
not use sim time itself).

Published (QoS ``common.DATA_QOS``; ``/ssins/scenario`` latched):

* ``/ssins/imu`` (sensor_msgs/Imu) per sample k: stamp = sample end time
  t = (k+1) dt, frame ``stable_element``; ``angular_velocity`` = comagnetometer
  indicated rate (rad/s), ``linear_acceleration`` = interval-mean specific
  force (m/s^2); no orientation (``orientation_covariance[0] = -1``, REP 145);
  rate / acceleration covariances diagonal = per-sample variance of the error
  model (``ErrorModel.sample_variances``: white^2/dt + bias-instability sigma^2);
* ``/ssins/gimbal/angles`` (Vector3Stamped, rad: x inner, y middle, z
  stable-element axis), same stamp, every ``gimbal_angles_every_samples``
  samples (default 0 = once per navigation step: Eq. (8) needs them at the
  navigation steps and the servo runs on the comagnetometer signals; one
  message per sample fewer is a quarter of the graph's CPU);
* per navigation step (every ``samples_per_nav`` samples) the truth:
  ``/ssins/truth/fix`` (NavSatFix, zero covariance, frame ``stable_element``),
  ``/ssins/truth/velocity`` (NED m/s, frame ``ned``), ``/ssins/truth/attitude``
  (roll, pitch, heading rad, frame ``ned``);
* ``/clock`` every ``clock_every_samples`` samples (default 0 = once per
  navigation step), value = end time of the last published sample;
* ``/ssins/scenario`` (std_msgs/String, latched): ``yaml.safe_dump`` of the
  scenario mapping with the parameter overrides applied;
* ``/diagnostics``: counts, every ``diagnostics_period_s`` sim seconds and at the end.

Flow control (credit window; the run is deterministic whatever the speed of
the machine).  Sample k is published only when

a. every node listed in ``consumers`` has acked a sample index >= k -
   ``window_samples``.  A consumer acks on ``/ssins/flow/ack``
   (std_msgs/Header, frame_id = its node name, stamp = stamp of the last IMU
   sample it completely processed; see ``common.FlowAcker``);
b. if ``closed_loop``: the gimbal torque command computed from sample
   j = k - ``command_delay_samples`` has arrived on ``/ssins/gimbal/command``
   (its stamp is that of sample j); it is applied at sample k (zero torque for
   k < delay).  If a later command arrived but not that of j (the controller
   dropped sample j), the previous torque is held and the miss counted;
c. if ``use_replay``: the additive gyro drift sample for k has arrived on
   ``/ssins/replay/gyro`` (sensor_msgs/Imu, angular_velocity rad/s, stamp =
   sample end time); a missing one (a later one arrived) counts and is zero.

Start: every consumer must first say *hello* (an ack with stamp 0, i.e.
sample index -1, sent once its input subscriptions are matched; a consumer
whose ack publisher is merely discovered counts as ready after 5 s, with a
warning), and every subscription of our data topics seen in the graph must
be matched (else the first samples could be lost; then 0.25 s more, as the
two directions of DDS endpoint discovery are independent), all within
``start_timeout_s``; otherwise the node exits with status 1 naming the
missing consumers.  While blocked for more than
5 s a throttled warning names what it waits for.  At the end (all n samples
published, n = whole navigation steps of the scenario) it waits for every
consumer to ack the last sample (``finish_timeout_s``), logs "finished" and
exits 0.

Bad input (an ack, command or replay sample with NaN/inf or an out-of-order /
duplicate stamp) is dropped with a throttled warning and counted.  A bad
parameter exits with status 2.
"""

import time

import numpy as np
import yaml
from geometry_msgs.msg import Vector3Stamped
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, NavSatFix
from std_msgs.msg import Header, String

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from ..core import units
from ..core.simulator import SensorSimulatorCore, ServoPlant
from . import common as c

NODE_NAME = "sensor_simulator"
DEFAULT_CONSUMERS = ["gimbal_controller", "mechanization", "error_monitor", "bag_recorder"]
BLOCKED_WARN_S = 5.0        # wall seconds blocked before the "waiting for" warning
SILENT_READY_S = 5.0        # a discovered consumer that never says hello counts as ready after this
MATCH_SETTLE_S = 2.0        # max wait for unmatched subscriptions once all consumers are ready
START_SETTLE_S = 0.25       # all ready and matched for this long before the first sample
CONSUMER_LOST_S = 10.0      # a lagging consumer absent from the graph this long: give up
BURST = 64                  # samples published between two drains of the callbacks

# reasons a sample cannot be published yet
_WINDOW, _COMMAND, _REPLAY = 1, 2, 3


class SensorSimulatorNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.scn = scn = c.load_scenario(self)
        spn = scn.samples_per_nav
        self.dt = 1.0 / scn.imu_rate
        self.spn = spn
        self.n = scn.n_nav * spn
        consumers = c.declare(self, "consumers", list(DEFAULT_CONSUMERS),
                              lambda v: len(v) > 0 and all(v) and len(set(v)) == len(v),
                              "expected a non-empty list of distinct node names")
        self.consumers = list(consumers)
        self.window = c.declare(self, "window_samples", 200, lambda v: v >= spn,
                                f"must be >= the IMU samples per navigation step ({spn}): "
                                "the navigation-rate consumers ack once per step")
        self.delay = c.declare(self, "command_delay_samples", 10, lambda v: v >= 1, "must be >= 1")
        self.closed_loop = c.declare(self, "closed_loop", True)
        self.use_replay = c.declare(self, "use_replay", False)
        self.start_timeout = c.declare(self, "start_timeout_s", 30.0, lambda v: v > 0, "must be > 0")
        self.finish_timeout = c.declare(self, "finish_timeout_s", 60.0, lambda v: v > 0, "must be > 0")
        clock_every = c.declare(self, "clock_every_samples", 0, lambda v: v >= 0, "must be >= 0")
        self.clock_every = clock_every or spn
        angles_every = c.declare(self, "gimbal_angles_every_samples", 0, lambda v: v >= 0, "must be >= 0")
        self.angles_every = angles_every or spn
        self.diag_period = c.declare(self, "diagnostics_period_s", 60.0, lambda v: v > 0, "must be > 0")
        plant = ServoPlant(
            inertia=c.declare(self, "plant_inertia", ServoPlant.inertia, lambda v: v > 0, "must be > 0"),
            friction=c.declare(self, "plant_friction", ServoPlant.friction, lambda v: v >= 0, "must be >= 0"))
        self.core = SensorSimulatorCore(scn, plant=plant)
        self.guard = c.InputGuard(self)

        # publishers
        q = c.DATA_QOS
        self.pub_imu = self.create_publisher(Imu, c.TOPIC_IMU, q)
        self.pub_angles = self.create_publisher(Vector3Stamped, c.TOPIC_GIMBAL_ANGLES, q)
        self.pub_fix = self.create_publisher(NavSatFix, c.TOPIC_TRUTH_FIX, q)
        self.pub_vel = self.create_publisher(Vector3Stamped, c.TOPIC_TRUTH_VELOCITY, q)
        self.pub_att = self.create_publisher(Vector3Stamped, c.TOPIC_TRUTH_ATTITUDE, q)
        self.pub_clock = self.create_publisher(Clock, "/clock", q)
        self.pub_scn = self.create_publisher(String, c.TOPIC_SCENARIO, c.LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, c.TOPIC_DIAGNOSTICS, q)
        self._data_pubs = [self.pub_imu, self.pub_angles, self.pub_fix, self.pub_vel, self.pub_att,
                           self.pub_clock]
        # subscriptions
        self.sub_ack = self.create_subscription(Header, c.TOPIC_ACK, self._on_ack, q)
        self._acked = {name: -2 for name in self.consumers}   # -2: nothing heard yet
        self._unknown_acks = 0
        self._cmds, self._cmd_max = {}, -1
        self._torque = np.zeros(3)
        self.commands_missing = 0
        if self.closed_loop:
            self.sub_cmd = self.create_subscription(Vector3Stamped, c.TOPIC_GIMBAL_COMMAND,
                                                    self._on_command, q)
        self._replay, self._replay_max = {}, -1
        self.replay_missing = 0
        if self.use_replay:
            self.sub_replay = self.create_subscription(Imu, c.TOPIC_REPLAY_GYRO, self._on_replay, q)

        # reusable messages
        gyro_var, accel_var = scn.errors.sample_variances(self.dt)
        self._imu = Imu()
        self._imu.header.frame_id = c.FRAME_STABLE_ELEMENT
        self._imu.orientation_covariance = [-1.0] + [0.0] * 8
        self._imu.angular_velocity_covariance = np.diag(gyro_var).reshape(9).tolist()
        self._imu.linear_acceleration_covariance = np.diag(accel_var).reshape(9).tolist()
        self._ang = Vector3Stamped()
        self._ang.header.frame_id = c.FRAME_STABLE_ELEMENT
        self._fix = NavSatFix()
        self._fix.header.frame_id = c.FRAME_STABLE_ELEMENT
        self._vel = Vector3Stamped()
        self._vel.header.frame_id = c.FRAME_NED
        self._att = Vector3Stamped()
        self._att.header.frame_id = c.FRAME_NED
        self._clock_msg = Clock()

        self.k = 0
        self._next_progress_h = 1
        self._next_diag = self.diag_period
        self._wall0 = None
        self._blocked_since = None
        self._last_block_warn = -1e9
        self._lost_since = {}
        self.get_logger().info(
            f"scenario '{scn.name}': {self.n} samples ({self.n * self.dt / 3600.0:.4g} h at "
            f"{scn.imu_rate:g} Hz, {spn} per navigation step), consumers {self.consumers}, "
            f"window {self.window}, command delay {self.delay} "
            f"({'closed loop' if self.closed_loop else 'open loop, zero torque'})"
            f"{', raw-data replay' if self.use_replay else ''}")

    # ------------------------------------------------------------------ callbacks
    def _on_ack(self, msg):
        name = msg.frame_id
        if name not in self._acked:
            self._unknown_acks += 1
            return
        idx = c.sample_index(msg.stamp, self.dt)
        if idx > self.k - 1:
            self.guard.drop(self.sub_ack.topic_name, f"ack from '{name}' ahead of the published samples",
                            f" (sample {idx}, published {self.k})")
            return
        if idx > self._acked[name]:
            self._acked[name] = idx

    def _on_command(self, msg):
        v = msg.vector
        tau = (v.x, v.y, v.z)
        if not self.guard.check(self.sub_cmd.topic_name, msg.header.stamp, tau):
            return
        j = c.sample_index(msg.header.stamp, self.dt)
        if j >= self.k - self.delay:        # still needed
            self._cmds[j] = np.array(tau)
        if j > self._cmd_max:
            self._cmd_max = j

    def _on_replay(self, msg):
        v = msg.angular_velocity
        d = (v.x, v.y, v.z)
        if not self.guard.check(self.sub_replay.topic_name, msg.header.stamp, d):
            return
        k = c.sample_index(msg.header.stamp, self.dt)
        if k >= self.k:
            self._replay[k] = np.array(d)
        if k > self._replay_max:
            self._replay_max = k

    # ------------------------------------------------------------------ main loop
    def run(self):
        self._spin = c.Spinner(self)
        self.pub_scn.publish(String(data=yaml.safe_dump(self.scn.raw, sort_keys=False)))
        self._wait_for_consumers()
        self._wall0 = time.monotonic()
        while self.k < self.n:
            if not self.context.ok():      # SIGINT/SIGTERM even when never blocked
                raise ExternalShutdownException()
            self._drain()
            sent = 0
            reason = None
            while sent < BURST and self.k < self.n:
                reason = self._try_publish()
                if reason:
                    break
                sent += 1
            if sent:
                self._blocked_since = None
            else:
                self._blocked(reason)
        self._finish()
        return c.EXIT_OK

    def _drain(self):
        self._spin.drain()

    def _try_publish(self):
        """Publish sample k if allowed; returns 0, or the reason it cannot be published yet."""
        k = self.k
        lim = k - self.window
        if lim >= 0:
            for v in self._acked.values():
                if v < lim:
                    return _WINDOW
        j = k - self.delay
        if self.closed_loop and j >= 0 and j not in self._cmds and self._cmd_max <= j:
            return _COMMAND
        if self.use_replay and k not in self._replay and self._replay_max <= k:
            return _REPLAY
        torque = None
        if self.closed_loop and j >= 0:
            cmd = self._cmds.pop(j, None)
            if cmd is not None:
                self._torque = cmd
            else:
                self.commands_missing += 1
                self.guard.drop(self.sub_cmd.topic_name, "command missing, previous torque held",
                                f" (sample {j})")
            torque = self._torque
        drift = None
        if self.use_replay:
            drift = self._replay.pop(k, None)
            if drift is None:
                self.replay_missing += 1
                self.guard.drop(self.sub_replay.topic_name, "replay sample missing, zero drift used",
                                f" (sample {k})")
        self._publish(self.core.step(torque_cmd=torque, extra_drift=drift))
        return 0

    def _publish(self, s):
        k = s.index
        imu = self._imu
        c.sec_to_stamp(s.t_end, imu.header.stamp)
        c.set_vec(imu.angular_velocity, s.omega_ind)
        c.set_vec(imu.linear_acceleration, s.f_p)
        self.pub_imu.publish(imu)
        self.k = k + 1
        if self.k % self.angles_every == 0:
            ang = self._ang
            ang.header.stamp = imu.header.stamp
            c.set_vec(ang.vector, s.gimbal_angles)
            self.pub_angles.publish(ang)
        if self.k % self.spn == 0:
            llh, v_n, euler = self.core.truth(s.t_end)
            for m in (self._fix, self._vel, self._att):
                m.header.stamp = imu.header.stamp
            c.fill_fix(self._fix, llh, (0.0, 0.0, 0.0))
            c.set_vec(self._vel.vector, v_n)
            c.set_vec(self._att.vector, euler)
            self.pub_fix.publish(self._fix)
            self.pub_vel.publish(self._vel)
            self.pub_att.publish(self._att)
        if self.k % self.clock_every == 0:
            self._clock_msg.clock = imu.header.stamp
            self.pub_clock.publish(self._clock_msg)
        if s.t_end >= self._next_diag - 1e-9:
            self._next_diag += self.diag_period
            self._publish_diagnostics()
        if s.t_end >= self._next_progress_h * units.HOUR - 1e-9:
            self._next_progress_h += 1
            wall = time.monotonic() - self._wall0
            self.get_logger().info(f"sim t = {s.t_end / units.HOUR:.3g} h: {self.k}/{self.n} samples, "
                                   f"{self.k / wall:.0f} samples/s")

    def _blocked(self, reason):
        now = time.monotonic()
        if self._blocked_since is None:
            self._blocked_since = now
        self._spin.wait(0.01)
        if now - self._blocked_since > BLOCKED_WARN_S:
            laggers = self._laggers(self.k - self.window) if reason == _WINDOW else []
            if now - self._last_block_warn > BLOCKED_WARN_S:
                self._last_block_warn = now
                self.get_logger().warning(
                    f"blocked {now - self._blocked_since:.0f} s at sample {self.k}: "
                    + self._describe(reason, laggers))
            self._check_lost(laggers, now)

    def _laggers(self, lim):
        return [name for name, v in self._acked.items() if v < lim]

    def _describe(self, reason, laggers):
        if reason == _WINDOW:
            return ("waiting for the ack of sample %d on %s from: %s" % (
                self.k - self.window, self.sub_ack.topic_name,
                ", ".join(f"{n} (last ack {self._acked[n]})" for n in laggers)))
        if reason == _COMMAND:
            return (f"waiting for the gimbal command of sample {self.k - self.delay} on "
                    f"{self.sub_cmd.topic_name} (is gimbal_controller running? closed_loop:=false "
                    "runs without it)")
        return f"waiting for replay drift sample {self.k} on {self.sub_replay.topic_name}"

    def _ack_publishers(self):
        return {info.node_name for info in self.get_publishers_info_by_topic(self.sub_ack.topic_name)}

    def _check_lost(self, laggers, now):
        if not laggers:
            return
        present = self._ack_publishers()
        for name in laggers:
            if name in present:
                self._lost_since.pop(name, None)
            elif now - self._lost_since.setdefault(name, now) > CONSUMER_LOST_S:
                raise c.NodeRuntimeError(
                    f"consumer '{name}' left the graph (no publisher on {self.sub_ack.topic_name} for "
                    f"{CONSUMER_LOST_S:.0f} s) at sample {self.k}/{self.n}; giving up")

    def _wait_for_consumers(self):
        t0 = time.monotonic()
        seen = {}
        ready_at = settled_at = None
        while True:
            self._drain()
            now = time.monotonic()
            present = self._ack_publishers()
            for name in self.consumers:
                if name in present:
                    seen.setdefault(name, now)
            missing = [n for n in self.consumers
                       if self._acked[n] < -1 and not (n in seen and now - seen[n] >= SILENT_READY_S)]
            unmatched = [p.topic_name for p in self._data_pubs
                         if p.get_subscription_count() < self.count_subscribers(p.topic_name)]
            if missing or unmatched:
                settled_at = None
            if not missing:
                ready_at = ready_at or now
                if not unmatched:
                    # the two directions of DDS endpoint discovery are independent: give the
                    # writer side a moment to see every reader the consumers' hellos imply
                    settled_at = settled_at or now
                    if now - settled_at >= START_SETTLE_S:
                        break
                elif now - ready_at > MATCH_SETTLE_S:
                    self.get_logger().warning(f"starting with unmatched subscriptions on {unmatched} "
                                              "(incompatible QoS?)")
                    break
            if now - t0 > self.start_timeout:
                detail = "; ".join(
                    f"{n}: " + ("discovered, no hello ack yet" if n in seen
                                else f"no publisher on {self.sub_ack.topic_name}") for n in missing)
                raise c.NodeRuntimeError(
                    f"consumers not ready after start_timeout_s = {self.start_timeout:g} s: {detail} "
                    f"(parameter 'consumers' = {self.consumers})")
            self._spin.wait(0.05)
        silent = [n for n in self.consumers if self._acked[n] < -1]
        if silent:
            self.get_logger().warning(f"consumers {silent} never said hello (an ack with stamp 0): "
                                      f"counted as ready {SILENT_READY_S:g} s after their discovery")
        for name in self.consumers:
            self._acked[name] = max(self._acked[name], -1)
        self.get_logger().info(f"all consumers ready after {time.monotonic() - t0:.2f} s: starting")

    def _finish(self):
        t0 = time.monotonic()
        last = self.n - 1
        while True:
            laggers = self._laggers(last)
            if not laggers:
                break
            now = time.monotonic()
            if now - t0 > self.finish_timeout:
                raise c.NodeRuntimeError(
                    f"consumers {laggers} did not ack the last sample {last} within "
                    f"finish_timeout_s = {self.finish_timeout:g} s")
            if now - t0 > BLOCKED_WARN_S and now - self._last_block_warn > BLOCKED_WARN_S:
                self._last_block_warn = now
                self.get_logger().warning(f"waiting for the ack of the last sample {last} from {laggers}")
            self._spin.wait(0.01)
        wall = time.monotonic() - self._wall0
        self._publish_diagnostics()
        # reliable data still in flight is lost if we exit first: let the recorder have it
        for pub in self._data_pubs + [self.pub_diag]:
            pub.wait_for_all_acked(Duration(seconds=2.0))
        self.get_logger().info(f"finished: {self.n} samples ({self.n * self.dt:g} s sim) in {wall:.2f} s "
                               f"wall, {self.n / max(wall, 1e-9):.0f} samples/s")

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self):
        wall = time.monotonic() - self._wall0 if self._wall0 else 0.0
        vals = {"samples_published": self.k, "n_samples": self.n, "sim_time_s": self.k * self.dt,
                "wall_time_s": wall, "samples_per_wall_s": self.k / wall if wall > 0 else 0.0,
                "window_samples": self.window, "command_delay_samples": self.delay,
                "closed_loop": self.closed_loop, "use_replay": self.use_replay,
                "commands_missing": self.commands_missing, "replay_missing": self.replay_missing,
                "acks_from_unknown_nodes": self._unknown_acks}
        for name, v in self._acked.items():
            vals[f"last_ack {name}"] = v
        vals.update(self.guard.diagnostic_values())
        return vals

    def _publish_diagnostics(self):
        bad = self.guard.total > 0
        self.pub_diag.publish(c.diagnostic_array(
            self, "ssins: sensor simulator", self.diagnostic_values(),
            level=DiagnosticStatus.WARN if bad else DiagnosticStatus.OK,
            message=f"{self.guard.total} input messages dropped" if bad else "OK"))

    def on_shutdown(self):
        if self.context.ok():
            self._publish_diagnostics()


def main(args=None):
    return c.run_node(SensorSimulatorNode, args=args, name=NODE_NAME)


if __name__ == "__main__":
    raise SystemExit(main())
