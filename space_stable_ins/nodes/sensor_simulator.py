"""``sensor_simulator`` node: vehicle truth, stable element and instruments (README: topics, pacing).

A thin adapter over :class:`core.simulator.SensorSimulatorCore`, one IMU sample per step; with a
``platform:`` scenario over :class:`core.simulator.PlatformSensorSimulatorCore` (the four-gimbal
platform, Sect. 3.1): the comagnetometer signal (Eq. 2) goes out per sample for the
gimbal_controller, whose torque command of sample k is applied at sample k + delay, the loop
refused at start without margin (platform.check_loop), stopped when it diverges.
Pacing (parameter ``pacing``): ``realtime`` (the node's default, so that a node started by hand
just runs: sample k goes out at wall time t0 + k dt / ``real_time_factor``, nothing waits for
consumers) or ``lockstep`` (the credit window of nodes/flow.py: deterministic, nothing dropped;
``ssins graph`` and the launch file use it).  It runs on wall time and publishes ``/clock``.
"""

from __future__ import annotations

import gc
import os
import struct
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, NavSatFix
from std_msgs.msg import Header, String

from ..core import platform as pf
from ..core import units
from ..core.simulator import ServoPlant, make_sensor_simulator
from . import contract as t
from . import flow
from .adapters import CdrWriter, fill_fix, index_of_ns, ns_to_stamp, sample_index, set_vec, vector3_from_cdr
from .diagnostics import diagnostic_array
from .guard import InputGuard
from .lockstep import CreditGate
from .params import (
    FRAME_PARAMS,
    RUN_ID,
    RUN_PARAMS,
    SCENARIO_PARAMS,
    NodeParameterError,
    Param,
    declare,
    declare_all,
    declare_frames,
    load_scenario,
)
from .process import EXIT_OK, NodeRuntimeError, run_node
from .roster import RunRoster
from .spinner import Spinner

if TYPE_CHECKING:
    from collections.abc import Sequence

    from ..core.scenario import Scenario

NODE_NAME = t.SIMULATOR
DEFAULT_CONSUMERS = [t.CONTROLLER, t.MECHANIZATION, t.MONITOR, t.RECORDER]
SERVO_MODES = ("auto", "closed_loop", "ideal", "open_loop")
LEGACY_COMMAND_DELAY = 10   # samples: command_delay_samples 0 without platform: (50 ms at 200 Hz)
BURST = 64                  # lockstep: samples published between two drains of the callbacks
OWN_PARAMS = (
    Param("pacing", "realtime", "realtime: sample k at wall time k dt / real_time_factor; lockstep: the credit "
          "window (deterministic, nothing dropped)", choices=flow.PACINGS),
    Param("real_time_factor", 1.0, "realtime: sim seconds per wall second", lambda v: 0 < v < 1e6,
          "must be in (0, 1e6)"),
    Param("start_handshake", False, "realtime: wait for the consumers' hello before the first sample"),
    Param("realtime_priority", 10, "realtime: SCHED_FIFO priority (0: leave the scheduling alone)",
          lambda v: 0 <= v <= 99, "must be in 0..99 (0: leave the scheduling alone)"),
    Param("consumers", list(DEFAULT_CONSUMERS), "lockstep: the nodes whose acks gate the samples",
          lambda v: len(v) > 0 and all(v) and len(set(v)) == len(v),
          "expected a non-empty list of distinct node names"),
    Param("window_samples", 200, "lockstep: samples out before the slowest consumer's ack (>= samples per "
          "navigation step)"),
    Param("command_delay_samples", 0, "gimbal command delay, samples (0: the scenario's, 10 without platform:)",
          lambda v: v >= 0, "must be >= 0 (0: the scenario's, or 10 without platform:)"),
    Param("servo", "auto", "auto: closed loop while a gimbal_controller publishes, else ideal", choices=SERVO_MODES),
    Param("use_replay", False, "add the raw-data drift from bag_replay (/ssins/replay/gyro)"),
    Param("start_timeout_s", 30.0, "lockstep: wait this long for the consumers", lambda v: v > 0, "must be > 0"),
    Param("start_settle_s", CreditGate.START_SETTLE_S, "consumers ready and subscriptions matched for this long "
          "before the first sample (each direction of DDS discovery comes on its own; 0: all in one process)",
          lambda v: 0 <= v <= 60, "must be in [0, 60] s"),
    Param("finish_timeout_s", t.FINISH_TIMEOUT_S, "wait this long for the last sample's acks", lambda v: v > 0,
          "must be > 0"),
    Param("clock_rate_hz", 0.0, "/clock messages per sim second (0: the navigation rate, 10 Hz by default: "
          "fine enough for a consumer's timers at the navigation rate; at most the IMU rate)",
          lambda v: v >= 0, "must be >= 0 (0: the navigation rate)"),
    Param("gimbal_angles_every_samples", 0, "gimbal angles every this many samples (0: every navigation step)",
          lambda v: v >= 0, "must be >= 0"),
    Param("diagnostics_period_s", 60.0, "sim seconds between /diagnostics", lambda v: v > 0, "must be > 0"),
    Param("plant_inertia", ServoPlant.inertia, "single-inertia plant: stable-element inertia, kg m^2",
          lambda v: v > 0, "must be > 0"),
    Param("plant_friction", ServoPlant.friction, "single-inertia plant: viscous friction, N m s/rad",
          lambda v: v >= 0, "must be >= 0"),
)
PARAMS = SCENARIO_PARAMS + OWN_PARAMS + FRAME_PARAMS + RUN_PARAMS


class SensorSimulatorNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.scn = scn = load_scenario(self)
        spn = scn.samples_per_nav
        self.dt = 1.0 / scn.imu_rate
        self.spn = spn
        self.n = scn.n_samples
        p = declare_all(self, OWN_PARAMS)
        self.frames = frames = declare_frames(self)
        self.pacing = p["pacing"]
        self.rtf = p["real_time_factor"]
        self.start_handshake = p["start_handshake"]
        self.rt_priority = p["realtime_priority"]
        self.consumers = p["consumers"]
        window = p["window_samples"]
        if window < spn:
            raise NodeParameterError(f"parameter 'window_samples': must be >= the IMU samples per navigation step "
                                     f"({spn}): the navigation-rate consumers ack once per step, got {window}")
        self.platform = scn.platform
        self.delay = command_delay(scn, p["command_delay_samples"])
        self.servo_mode = p["servo"]
        self.margins = None
        if self.platform is not None:
            if self.servo_mode == "ideal":
                raise NodeParameterError("parameter 'servo': ideal: the platform: scenario's plant has no "
                                         "ideal servo (a scenario without platform: has)")
            try:
                self.margins = pf.check_loop(self.platform, self.delay * self.dt)
            except pf.PlatformError as exc:
                raise NodeParameterError(f"parameter 'command_delay_samples' ({self.delay}): {exc}") from None
        self.use_replay = p["use_replay"]
        self.start_timeout = p["start_timeout_s"]
        self.start_settle = p["start_settle_s"]
        self.finish_timeout = p["finish_timeout_s"]
        self.clock_every = max(1, round(scn.imu_rate / p["clock_rate_hz"])) if p["clock_rate_hz"] else spn
        self.angles_every = p["gimbal_angles_every_samples"] or spn
        self.diag_period = p["diagnostics_period_s"]
        plant = ServoPlant(inertia=p["plant_inertia"], friction=p["plant_friction"])
        run_id = declare(self, RUN_ID)
        self.core = make_sensor_simulator(scn, plant=plant)
        self.guard = InputGuard(self, dt=self.dt, n_samples=self.n)
        self.window = flow.CreditWindow(self.consumers, window)
        self.commands = flow.SampleQueue(lag=self.delay, keep=self.pacing == "lockstep")
        self.replay = flow.SampleQueue(lag=0)
        self.pacer = flow.RealtimePacer(self.dt, self.rtf) if self.pacing == "realtime" else None

        q = t.DATA_QOS
        self.pub_imu = self.create_publisher(Imu, t.TOPIC_IMU, q)
        self.pub_angles = self.create_publisher(Vector3Stamped, t.TOPIC_GIMBAL_ANGLES, q)
        self.pub_fix = self.create_publisher(NavSatFix, t.TOPIC_TRUTH_FIX, q)
        self.pub_vel = self.create_publisher(Vector3Stamped, t.TOPIC_TRUTH_VELOCITY, q)
        self.pub_att = self.create_publisher(Vector3Stamped, t.TOPIC_TRUTH_ATTITUDE, q)
        self.pub_clock = self.create_publisher(Clock, t.TOPIC_CLOCK, q)
        self.pub_scn = self.create_publisher(String, t.TOPIC_SCENARIO, t.LATCHED_QOS)
        self.pub_end = self.create_publisher(Header, t.TOPIC_END, t.LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, q)
        self._data_pubs = [self.pub_imu, self.pub_angles, self.pub_fix, self.pub_vel, self.pub_att,
                           self.pub_clock]
        if self.platform is not None:
            self.pub_signal, self.pub_pickoffs, self.pub_rates = (
                self.create_publisher(Vector3Stamped, topic, q) for topic in t.PLATFORM_TOPICS)
            self._data_pubs += [self.pub_signal, self.pub_pickoffs, self.pub_rates]
        self.sub_ack = self.create_subscription(Header, t.TOPIC_ACK, self._on_ack, q)
        self.sub_cmd = self.create_subscription(Vector3Stamped, t.TOPIC_GIMBAL_COMMAND, self._on_command, q,
                                                raw=True)
        self.sub_replay = (self.create_subscription(Imu, t.TOPIC_REPLAY_GYRO, self._on_replay, q)
                           if self.use_replay else None)
        for sub in (self.sub_cmd, self.sub_replay):
            if sub is not None:
                self.guard.expect_frame(sub.topic_name, frames.sensor)
        self._foreign = []
        watch = [t.TOPIC_IMU, t.TOPIC_ACK, t.TOPIC_GIMBAL_COMMAND] + ([t.TOPIC_REPLAY_GYRO] if self.use_replay
                                                                      else [])
        watch += list(t.PLATFORM_TOPICS) if self.platform is not None else []
        self.roster = RunRoster(self, run_id, watch=watch, on_foreign=self._foreign.append)

        gyro_var, accel_var = scn.errors.sample_variances(self.dt)
        self._imu = Imu()
        self._imu.header.frame_id = frames.sensor
        self._imu.orientation_covariance = [-1.0] + [0.0] * 8
        self._imu.angular_velocity_covariance = np.diag(gyro_var).reshape(9).tolist()
        self._imu.linear_acceleration_covariance = np.diag(accel_var).reshape(9).tolist()
        self._imu_writer = CdrWriter(self._imu, ["angular_velocity", "linear_acceleration"])
        self._ang = Vector3Stamped()
        self._ang.header.frame_id = frames.sensor
        self._ang_writer = CdrWriter(self._ang, ["vector"])
        self._fix = NavSatFix()
        self._fix.header.frame_id = frames.sensor
        self._vel = Vector3Stamped()
        self._vel.header.frame_id = frames.ned
        self._att = Vector3Stamped()
        self._att.header.frame_id = frames.ned
        self._clock_msg = Clock()

        self.k = 0
        self.ideal = self.servo_mode == "ideal"
        self._torque = np.zeros(3)
        self._sent_wall = {}             # sample -> wall time published (command latency)
        self.latency = flow.LatenessStats(tolerance_s=self.delay * self.dt)
        self._next_progress_h = 1
        self._next_diag = self.diag_period
        self._wall0 = None
        self.roster.announce()
        self.get_logger().info(
            f"scenario '{scn.name}': {self.n} samples ({self.n * self.dt / 3600.0:.4g} h at "
            f"{scn.imu_rate:g} Hz, {spn} per navigation step); pacing {self.pacing}"
            + (f" (real-time factor {self.rtf:g}, nothing waits for consumers)" if self.pacer else
               f" (consumers {self.consumers}, window {window}, command delay {self.delay})")
            + f"; servo {self.servo_mode}{', raw-data replay' if self.use_replay else ''}"
            + (f"; four-gimbal platform, {pf.describe(self.platform)}, loop {self.margins.describe()}"
               if self.platform is not None else ""))

    # ------------------------------------------------------------------ callbacks
    def _on_ack(self, msg):
        index = sample_index(msg.stamp, self.dt)
        problem = self.window.ack(msg.frame_id, index, self.k)
        if problem and msg.frame_id in self.window.acked:
            self.guard.drop(self.sub_ack.topic_name, problem, f" (sample {index}, published {self.k})")

    def _on_command(self, data):
        """A serialized Vector3Stamped (raw subscription, read in place)."""
        try:
            ns, frame, tau = vector3_from_cdr(data)
        except (struct.error, ValueError):
            self.guard.drop(self.sub_cmd.topic_name, "unreadable message")
            return
        if not self.guard.check_parts(self.sub_cmd.topic_name, ns, frame, tau, max_index=self.k - 1):
            return
        j = index_of_ns(ns, self.dt)
        sent = self._sent_wall.pop(j, None)
        if sent is not None:
            self.latency.add(time.monotonic() - sent)
        self.commands.put(j, np.array(tau), self.k)

    def _on_replay(self, msg):
        v = msg.angular_velocity
        d = (v.x, v.y, v.z)
        if not self.guard.check(self.sub_replay.topic_name, msg.header, d):
            return
        self.replay.put(sample_index(msg.header.stamp, self.dt), np.array(d), self.k)

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        self.start()
        self.advance(self.n)
        self.finish()
        return EXIT_OK

    def start(self, spinner: Spinner | None = None) -> None:
        """Up to the first sample: the scenario out, the consumers ready (lockstep) or matched (realtime).
        ``spinner``: the executor of an in-process graph (graph/inprocess.py), else this node's own."""
        self._spin = spinner or Spinner(self)
        self.gate = CreditGate(self, self._spin, self.window, self._data_pubs, self.start_timeout,
                                  self.finish_timeout, self._check, settle_s=self.start_settle)
        self.pub_scn.publish(String(data=yaml.safe_dump(self.scn.raw, sort_keys=False)))
        if self.pacer is None or self.start_handshake:        # ssins graph: nobody misses the start
            self.gate.wait_for_consumers()
        else:
            self.gate.settle_matches()
        self._resolve_servo()
        self._wall0 = time.monotonic()

    def advance(self, until: int) -> None:
        """Publish samples up to (not including) sample ``until`` (at most the scenario's end)."""
        until = min(int(until), self.n)
        if self.pacer is None:
            self._run_lockstep(until)
        else:
            self._run_realtime(until)

    def _check(self):
        self._spin.check_stop()
        if self._foreign and self.roster.run_id:
            raise NodeRuntimeError(f"{t.FOREIGN_FAILURE}{self._foreign[0]}; stopping "
                                      f"at sample {self.k}/{self.n}")

    def _run_lockstep(self, until):
        while self.k < until:
            self._check()
            self._spin.drain()
            sent = 0
            reason = None
            while sent < BURST and self.k < until:
                reason = self._blocking_reason(self.k)
                if reason:
                    break
                self._step_and_publish()
                sent += 1
            if sent:
                self.gate.running()
            else:
                self.gate.blocked(self.k, lambda reason=reason: self._describe(reason))

    def _run_realtime(self, until):
        if self.pacer.t0 is None:
            self._raise_priority()
            gc.freeze()             # what exists now is never scanned again: shorter collector pauses
        wait = self._spin.wait
        while self.k < until:
            self._check()
            s = self._step()
            if self.pacer.t0 is None:           # after the first step's set-up (noise chunk, truth block)
                self.pacer.start()
            self.pacer.sleep_until_due(self.k, wait)
            self.pacer.published(s.index, self._publish(s))
            if self.servo_mode == "auto" and self.k % round(1.0 / self.dt) == 0:
                self._resolve_servo()

    def _raise_priority(self):
        """Realtime pacing on a busy machine: SCHED_FIFO at ``realtime_priority`` (as real-time ROS
        deployments run their drivers), so that other processes do not delay a publish; else nice -10."""
        if not self.rt_priority:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            self.get_logger().info(f"realtime: scheduling SCHED_FIFO, priority {self.rt_priority}")
        except (OSError, AttributeError) as exc:
            try:
                os.nice(-10)
                self.get_logger().info(f"realtime: nice -10 (SCHED_FIFO not permitted: {exc})")
            except OSError:
                self.get_logger().warning(f"realtime: cannot raise the scheduling priority ({exc}); on a busy "
                                          "machine some samples will be late")

    def _resolve_servo(self):
        """``servo: auto``: closed loop while a gimbal controller publishes commands, else an ideal servo
        (a ``platform:`` scenario: zero torque, the plant has no ideal servo; its monitor stops the run)."""
        if self.servo_mode != "auto":
            return
        ideal = self.count_publishers(t.TOPIC_GIMBAL_COMMAND) == 0 and (
            self.pacer is not None or t.CONTROLLER not in self.consumers)
        if ideal != self.ideal or self.k == 0:
            without = ("zero torque on the four-gimbal platform (it has no ideal servo; the platform monitor "
                       "stops the run when it drifts off)" if self.platform is not None else
                       "holding the platform with an ideal servo (omega_res = 0, as the batch engine)")
            log = self.get_logger().warning if ideal and self.platform is not None else self.get_logger().info
            log("no gimbal_controller publishes on " + t.TOPIC_GIMBAL_COMMAND + ": " + without
                if ideal else f"closed loop on the gimbal commands from {t.TOPIC_GIMBAL_COMMAND}")
        self.ideal = ideal

    def _blocking_reason(self, k):
        """Lockstep: why sample k cannot be published yet, or None."""
        if not self.window.allows(k):
            return flow.WINDOW
        if self._closed_loop and self.commands.blocks(k):
            return flow.COMMAND
        if self.use_replay and self.replay.blocks(k):
            return flow.REPLAY
        return None

    @property
    def _closed_loop(self):
        return self.servo_mode in ("closed_loop", "auto") and not self.ideal

    def _step(self):
        k = self.k
        torque = None
        if self._closed_loop:
            if self.pacer is None:
                cmd = self.commands.take(k)
                if cmd is None and k >= self.delay:
                    self.guard.drop(self.sub_cmd.topic_name, "command missing, previous torque held",
                                    f" (sample {k - self.delay})")
                if cmd is not None:
                    self._torque = cmd
            else:
                self._torque = self.commands.latest if self.commands.latest is not None else np.zeros(3)
            torque = self._torque
        drift = None
        if self.use_replay:
            drift = self.replay.take(k)
            if drift is None:
                self.guard.drop(self.sub_replay.topic_name, "replay sample missing, zero drift used",
                                f" (sample {k})")
        if self.platform is None:
            return self.core.step(torque_cmd=torque, extra_drift=drift,
                                  ideal_servo=self.ideal or self.servo_mode == "ideal")
        try:
            return self.core.step(torque_cmd=torque, extra_drift=drift, angles=(k + 1) % self.angles_every == 0)
        except pf.PlatformDivergence as exc:        # the run fails here, before the mechanization sees it
            raise NodeRuntimeError(f"{exc} (sample {k}/{self.n})") from None

    def _step_and_publish(self):
        self._publish(self._step())

    def _publish(self, s):
        """Sample ``s`` and what goes with it; returns the wall time its IMU message went out."""
        k = s.index
        ns = round(s.t_end * 1e9)
        self.pub_imu.publish(self._imu_writer.encode(ns, s.omega_ind, s.f_p))     # raw: no message conversion
        t_out = time.monotonic()
        if self.platform is not None:
            self.pub_signal.publish(self._ang_writer.encode(ns, s.comag_signal))
        if self._closed_loop:
            self._sent_wall[k] = t_out
            if len(self._sent_wall) > 10000:
                del self._sent_wall[min(self._sent_wall)]
        self.k = k + 1
        if self.k % self.angles_every == 0:
            self.pub_angles.publish(self._ang_writer.encode(ns, s.gimbal_angles))
            if self.platform is not None:       # inner, middle, outer (the SE angle: C_b^p and outer)
                self.pub_pickoffs.publish(self._ang_writer.encode(ns, s.pickoffs[[0, 1, 3]]))
                self.pub_rates.publish(self._ang_writer.encode(ns, s.gimbal_rates[[0, 1, 3]]))
        if self.k % self.spn == 0:
            llh, v_n, euler = self.core.truth(s.t_end)
            for m in (self._fix, self._vel, self._att):
                ns_to_stamp(ns, m.header.stamp)
            fill_fix(self._fix, llh, (0.0, 0.0, 0.0))
            set_vec(self._vel.vector, v_n)
            set_vec(self._att.vector, euler)
            self.pub_fix.publish(self._fix)
            self.pub_vel.publish(self._vel)
            self.pub_att.publish(self._att)
        if self.k % self.clock_every == 0:
            ns_to_stamp(ns, self._clock_msg.clock)
            self.pub_clock.publish(self._clock_msg)
        if s.t_end >= self._next_diag - 1e-9:
            self._next_diag += self.diag_period
            self._publish_diagnostics()
        if s.t_end >= self._next_progress_h * units.HOUR - 1e-9:
            self._next_progress_h += 1
            wall = time.monotonic() - self._wall0
            self.get_logger().info(f"sim t = {s.t_end / units.HOUR:.3g} h: {self.k}/{self.n} samples, "
                                   f"{self.k / wall:.0f} samples/s")
        return t_out

    def _describe(self, reason):
        if reason == flow.WINDOW:
            return self.gate.describe_window(self.k)
        if reason == flow.COMMAND:
            return (f"waiting for the gimbal command of sample {self.k - self.delay} on "
                    f"{self.sub_cmd.topic_name} (is gimbal_controller running? servo:=ideal runs without it)")
        return f"waiting for replay drift sample {self.k} on {self.sub_replay.topic_name}"

    def finish(self) -> None:
        """After the last sample: until the consumers acked it (realtime: those present in the graph), the
        final diagnostics, the end of stream."""
        self.gate.finish(self.n - 1, strict=self.pacer is None)
        wall = time.monotonic() - self._wall0
        # a short run can end before discovery has matched a /diagnostics reader (a loaded
        # machine): give it 2 s, so the final figures reach whoever listens
        t_end = time.monotonic() + 2.0
        while self.pub_diag.get_subscription_count() == 0 and time.monotonic() < t_end:
            self._spin.wait(0.05)
        self._publish_diagnostics()
        # reliable data still in flight is lost if we exit first: let the recorder have it
        for pub in [*self._data_pubs, self.pub_diag]:
            pub.wait_for_all_acked(Duration(seconds=2.0))
        extra = ""
        if self.pacer is not None:
            st = self.pacer.stats
            extra = (f"; realtime: {100 * st.share_within:.2f} % of samples within 1 ms of schedule, "
                     f"worst lateness {1e3 * st.worst_s:.2f} ms, {st.misses} deadline misses")
        self.get_logger().info(f"finished: {self.n} samples ({self.n * self.dt:g} s sim) in {wall:.2f} s "
                               f"wall, {self.n / max(wall, 1e-9):.0f} samples/s{extra}")
        self._publish_end()

    def _publish_end(self):
        """End of stream (latched): the consumers finish once they have every sample up to it."""
        end = Header(frame_id=self.get_name())
        ns_to_stamp(round(self.n * self.dt * 1e9), end.stamp)
        self.pub_end.publish(end)
        self.pub_end.wait_for_all_acked(Duration(seconds=1.0))

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> dict[str, Any]:
        wall = time.monotonic() - self._wall0 if self._wall0 else 0.0
        vals = {"samples_published": self.k, "n_samples": self.n, "sim_time_s": self.k * self.dt,
                "wall_time_s": wall, "samples_per_wall_s": self.k / wall if wall > 0 else 0.0,
                "pacing": self.pacing, "real_time_factor": self.rtf, "window_samples": self.window.window,
                "command_delay_samples": self.delay, "servo": self.servo_mode,
                "ideal_servo": self.ideal and self.platform is None,
                "use_replay": self.use_replay, "commands_missing": self.commands.missing,
                "replay_missing": self.replay.missing, "acks_from_unknown_nodes": self.window.unknown_acks,
                "acks_refused": self.window.refused_acks}
        if self.margins is not None:
            vals.update({"platform_phase_margin_deg": self.margins.phase_margin_deg,
                         "platform_gain_margin_db": self.margins.gain_margin_db,
                         "platform_crossover_hz": self.margins.crossover_hz})
        if self.latency.n:
            vals.update({"command_latency_mean_ms": 1e3 * self.latency.sum_s / self.latency.n,
                         "command_latency_max_ms": 1e3 * self.latency.worst_s,
                         "command_latency_samples": self.latency.n})
        if self.pacer is not None:
            vals.update(self.pacer.stats.values())
        for name, v in self.window.acked.items():
            vals[f"last_ack {name}"] = v
            if self.pacer is not None and v >= 0:
                vals[f"lag_samples {name}"] = self.k - 1 - v
        vals.update(self.guard.diagnostic_values())
        vals.update(self.roster.diagnostic_values())
        return vals

    def _publish_diagnostics(self):
        bad = self.guard.total + len(self.roster.foreign)
        self.pub_diag.publish(diagnostic_array(
            self, "ssins: sensor simulator", self.diagnostic_values(),
            level=DiagnosticStatus.WARN if bad else DiagnosticStatus.OK,
            message=(f"{self.guard.total} input messages dropped, {len(self.roster.foreign)} foreign sources"
                     if bad else "OK"), stamp_ns=round(self.k * self.dt * 1e9)))

    def on_shutdown(self) -> None:
        if self.context.ok():
            self._publish_diagnostics()


def command_delay(scn: Scenario, value: int) -> int:
    """The command delay in samples for parameter value ``value`` (0: the scenario's
    ``platform.servo.command_delay_samples``, without ``platform:`` LEGACY_COMMAND_DELAY)."""
    if value:
        return int(value)
    return scn.platform.command_delay_samples if scn.platform is not None else LEGACY_COMMAND_DELAY


def main(args: Sequence[str] | None = None) -> int:
    return run_node(SensorSimulatorNode, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
