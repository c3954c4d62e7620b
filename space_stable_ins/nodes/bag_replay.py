"""``bag_replay`` node: the semi-physical simulation's raw-data replay (Sect. 5.2) for the node graph.

It loads the scenario's ``replay:`` mapping (``bags.replay``: read the bag, check the stamps,
extract, resample, scale, recycle: exactly the series the batch engine adds) and publishes the
additive drift of each IMU sample on ``/ssins/replay/gyro`` for the sensor simulator
(``use_replay:=true``), never more than ``window_samples`` ahead of the simulator's ``/ssins/imu``.
"""

from __future__ import annotations

import struct
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from ..bags import replay as replay_bag
from ..bags.errors import BagError
from ..core import scenario as scenario_mod
from ..core import units
from ..core.replay import ReplayError
from . import adapters as ad
from . import contract as t
from .diagnostics import diagnostic_array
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

NODE_NAME = "bag_replay"
BLOCK = 1024                # drift samples computed at once
BURST = 64                  # samples published between two drains of the callbacks
START_SETTLE_S = 0.25       # matched for this long before the first sample
BLOCKED_WARN_S = 5.0        # wall seconds without progress before a (throttled) warning
SIMULATOR_LOST_S = 10.0     # the simulator absent from the graph this long: give up
IDLE_S = 0.005              # sleep while more than half the window is ahead of the simulator
OWN_PARAMS = (
    Param("bag", "", "raw-data bag (empty: the scenario's replay: file)"),
    Param("topic", "", "raw-data topic (empty: the scenario's)"),
    Param("level_deg_h", 0.0, "scale the replayed drift to this RMS, deg/h (0: the scenario's)"),
    Param("window_samples", 400, "samples published ahead of the simulator", lambda v: v >= 1, "must be >= 1"),
    Param("simulator_node", "sensor_simulator", "the node that takes the replay", bool, "must not be empty"),
    Param("wait_for_subscribers", [""], "other nodes whose subscription must be matched before the first sample"),
    Param("start_timeout_s", 60.0, "wait this long for the simulator", lambda v: v > 0, "must be > 0"),
    Param("finish_timeout_s", 60.0, "wait this long for the simulator's last sample", lambda v: v > 0,
          "must be > 0"),
    Param("diagnostics_period_s", 60.0, "sim seconds between /diagnostics", lambda v: v > 0, "must be > 0"),
)
PARAMS = SCENARIO_PARAMS + OWN_PARAMS + FRAME_PARAMS + RUN_PARAMS


class BagReplayNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.scn = scn = load_scenario(self)
        self.dt = 1.0 / scn.imu_rate
        self.n = scn.n_samples                          # as the sensor simulator
        p = declare_all(self, OWN_PARAMS)
        self.frames = declare_frames(self)
        bag, topic, level = p["bag"], p["topic"], p["level_deg_h"]
        self.window = p["window_samples"]
        self.sim_name = p["simulator_node"]
        self.also_wait_for = p["wait_for_subscribers"]
        self.start_timeout = p["start_timeout_s"]
        self.finish_timeout = p["finish_timeout_s"]
        self.diag_period = p["diagnostics_period_s"]
        self.cfg = self._replay_config(bag, topic, level)
        try:
            self.noise = replay_bag.make_extra_gyro_noise(self.cfg, scn.imu_rate, scn.duration)
        except (BagError, ReplayError) as exc:
            raise NodeParameterError(f"raw-data replay ({self._source}): {exc}") from None
        self.report = self.noise.report

        q = t.DATA_QOS
        self.pub = self.create_publisher(Imu, t.TOPIC_REPLAY_GYRO, q)
        self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, q)
        # only the stamp of /ssins/imu is needed: take it raw (no deserialisation, ~0.1 us instead of 20 us)
        self.sub_imu = self.create_subscription(Imu, t.TOPIC_IMU, self._on_imu_raw, q, raw=True)
        self.sub_scn = self.create_subscription(String, t.TOPIC_SCENARIO, self._on_scenario, t.LATCHED_QOS)
        self.roster = RunRoster(self, declare(self, RUN_ID), watch=[t.TOPIC_REPLAY_GYRO])
        self.roster.announce()
        self._msg = Imu()
        self._msg.header.frame_id = self.frames.sensor
        self._msg.orientation_covariance = [-1.0] + [0.0] * 8
        self._msg.linear_acceleration_covariance = [-1.0] + [0.0] * 8
        self.k = 0                          # next sample to publish
        self.progress = -1                  # last sample the simulator published
        self.imu_seen = 0
        self.max_lead = 0                   # max k - progress over the published samples (<= window)
        self._block_i0, self._block = -1, None
        self._sumsq = np.zeros(3)
        self._fatal = None
        self._scenario_checked = False
        self._next_diag = self.diag_period
        self._wall0 = None
        self.get_logger().info(
            f"raw-data replay for scenario '{scn.name}' ({self._source}): {self.n} samples at "
            f"{scn.imu_rate:g} Hz on {self.pub.topic_name}, window {self.window} samples ahead of "
            f"{self.sim_name} ({self.sub_imu.topic_name})\n{self.report.format()}")

    def _replay_config(self, bag, topic, level):
        """The scenario's ``replay:`` mapping with the parameter overrides applied."""
        cfg = dict(self.scn.replay or {})
        over = []
        if bag:
            cfg["file"] = bag
            over.append("file from parameter 'bag'")
        if topic:
            cfg["topic"] = topic
            over.append("topic from parameter 'topic'")
        if level > 0:
            cfg["level_deg_h"] = float(level)
            over.append("level_deg_h from parameter 'level_deg_h'")
        path = self.get_parameter("scenario_file").value
        self._source = f"scenario {path} replay:" + (f", {', '.join(over)}" if over else "")
        if not cfg.get("file"):
            raise NodeParameterError(
                f"nothing to replay: the scenario {path} has no replay: mapping with a 'file' and "
                "parameter 'bag' is empty")
        return cfg

    # ------------------------------------------------------------------ callbacks
    def _on_imu_raw(self, data):
        """A serialized sensor_msgs/Imu: its header stamp comes first after the 4-byte CDR encapsulation."""
        self.imu_seen += 1
        if len(data) < 12:
            return
        sec, nsec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)   # CDR LE / BE
        j = round((sec + nsec * 1e-9) / self.dt) - 1                         # common.sample_index
        if j > self.progress:
            self.progress = j

    def _on_scenario(self, msg):
        """The simulator's scenario must give the same sample grid as ours."""
        try:
            other = scenario_mod.loads(msg.data)
        except scenario_mod.ScenarioError as exc:
            self.get_logger().warning(f"{self.sub_scn.topic_name}: cannot check the simulator's scenario: {exc}")
            return
        n_other = other.n_samples
        if other.imu_rate != self.scn.imu_rate or n_other != self.n:
            self._fatal = NodeParameterError(
                f"the simulator's scenario ({self.sub_scn.topic_name}) has {n_other} samples at "
                f"{other.imu_rate:g} Hz, this node's {self.n} at {self.scn.imu_rate:g} Hz: give both "
                "the same scenario_file, duration_h, imu_rate_hz and nav_rate_hz")
        self._scenario_checked = True

    # ------------------------------------------------------------------ samples
    def drift(self, k: int) -> np.ndarray:
        """Additive drift delta_omega_d^p (rad/s, (3,)) of sample k: ``ReplayNoise.samples(k, 1)[0]``."""
        j = k - self._block_i0
        if self._block is None or not 0 <= j < BLOCK:
            self._block_i0 = k
            self._block = self.noise.samples(k, min(BLOCK, self.n - k))
            j = 0
        return self._block[j]

    def _publish(self, k):
        d = self.drift(k)
        m = self._msg
        ad.sec_to_stamp((k + 1) * self.dt, m.header.stamp)
        ad.set_vec(m.angular_velocity, d)
        self.pub.publish(m)
        self._sumsq += d * d
        if k - self.progress > self.max_lead:
            self.max_lead = k - self.progress
        self.k = k + 1
        if self.k * self.dt >= self._next_diag - 1e-9:
            self._next_diag += self.diag_period
            self.publish_diagnostics()

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        self._spin = Spinner(self)
        self._wait_for_simulator()
        self._wall0 = time.monotonic()
        self.publish_diagnostics()
        stalled_since = None
        last_warn = -1e9
        lost_since = None
        while self.k < self.n:
            self._spin.check_stop()
            self._spin.drain()
            self._check_fatal()
            limit = min(self.n, self.progress + 1 + self.window)
            sent = 0
            while self.k < limit and sent < BURST:
                self._publish(self.k)
                sent += 1
            if sent:
                stalled_since = lost_since = None
                continue
            now = time.monotonic()
            stalled_since = stalled_since or now
            self._idle()
            if now - stalled_since > BLOCKED_WARN_S and now - last_warn > BLOCKED_WARN_S:
                last_warn = now
                self.get_logger().warning(
                    f"waiting {now - stalled_since:.0f} s for {self.sim_name}: it published sample "
                    f"{self.progress} on {self.sub_imu.topic_name}, replay samples up to {self.k - 1} are out")
            lost_since = self._check_lost(lost_since, now) if now - stalled_since > 1.0 else None
        self._finish()
        return EXIT_OK

    def _idle(self):
        """Wait for the simulator's progress.

        With more than half the window still ahead, sleep ``IDLE_S`` and then
        take the queued messages (cheap); only when the lead is short, block
        in the executor (wakes at the next message, but costs ~0.3 ms per
        wake-up: at one wake-up per IMU sample that was most of this node's CPU).
        """
        self._spin.check_stop()
        if self.k - 1 - self.progress > self.window // 2:
            time.sleep(IDLE_S)
        else:
            self._spin.wait(0.05)

    def _check_fatal(self):
        if self._fatal is not None:
            raise self._fatal

    def _simulator_present(self):
        subs = {i.node_name for i in self.get_subscriptions_info_by_topic(self.pub.topic_name)}
        return self.sim_name in subs or self.count_publishers(self.sub_imu.topic_name) > 0

    def _check_lost(self, lost_since, now):
        if self._simulator_present():
            return None
        lost_since = lost_since or now
        if now - lost_since > SIMULATOR_LOST_S:
            raise NodeRuntimeError(
                f"{self.sim_name} left the graph (no subscription of {self.pub.topic_name}, no publisher of "
                f"{self.sub_imu.topic_name} for {SIMULATOR_LOST_S:.0f} s) at replay sample {self.k}/{self.n}; "
                "giving up")
        return lost_since

    def _wait_for_simulator(self):
        """Until the simulator's replay subscription (and every other one seen) is matched."""
        t0 = time.monotonic()
        settled_at = None
        while True:
            self._spin.drain()
            self._check_fatal()
            now = time.monotonic()
            infos = self.get_subscriptions_info_by_topic(self.pub.topic_name)
            names = {i.node_name for i in infos}
            ready = {self.sim_name, *filter(None, self.also_wait_for)} <= names and \
                self.pub.get_subscription_count() >= len(infos)
            if ready:
                settled_at = settled_at or now
                if now - settled_at >= START_SETTLE_S:
                    break
            else:
                settled_at = None
            if now - t0 > self.start_timeout:
                raise NodeRuntimeError(
                    f"{self.sim_name} (and {self.also_wait_for}) did not subscribe to {self.pub.topic_name} "
                    "within start_timeout_s = "
                    f"{self.start_timeout:g} s (is it running with use_replay:=true? parameter "
                    f"'simulator_node' = {self.sim_name!r})")
            self._spin.wait(0.05)
        self.get_logger().info(f"{self.sim_name} subscribed after {time.monotonic() - t0:.2f} s: starting")

    def _finish(self):
        """Wait until the simulator has published the last sample (it has used every replay sample)."""
        t0 = time.monotonic()
        lost_since = None
        while self.progress < self.n - 1:
            now = time.monotonic()
            if now - t0 > self.finish_timeout:
                raise NodeRuntimeError(
                    f"{self.sim_name} did not publish the last sample {self.n - 1} within finish_timeout_s = "
                    f"{self.finish_timeout:g} s after the last replay sample (it is at {self.progress})")
            self._idle()
            self._spin.drain()
            self._check_fatal()
            lost_since = self._check_lost(lost_since, now)
        wall = time.monotonic() - self._wall0
        self.publish_diagnostics()
        rms = self.rms_published() / units.DEG_PER_HOUR
        self.get_logger().info(
            f"finished: {self.n} replay samples ({self.n * self.dt:g} s sim) in {wall:.2f} s wall; RMS of the "
            f"published drift x {rms[0]:.4g}, y {rms[1]:.4g}, z {rms[2]:.4g} deg/h")

    # ------------------------------------------------------------------ diagnostics
    def rms_published(self) -> np.ndarray:
        return np.sqrt(self._sumsq / max(self.k, 1))

    def diagnostic_values(self) -> dict[str, Any]:
        r = self.report
        rms = self.rms_published() / units.DEG_PER_HOUR
        wall = time.monotonic() - self._wall0 if self._wall0 else 0.0
        vals = {"file": r.file, "topic": r.topic, "msgtype": r.msgtype, "time_source": r.time_source,
                "samples_read": r.n_read, "record_samples": r.n_samples, "record_h": r.duration_s / units.HOUR,
                "bag_rate_hz": r.bag_rate_hz, "out_of_order": r.n_out_of_order, "duplicates": r.n_duplicates,
                "gaps": r.n_gaps, "samples_interpolated": r.n_filled, "max_jitter_s": r.max_jitter_s,
                "detrend": r.detrend, "thermal_regression": r.thermal_regression,
                "removed": yaml.safe_dump(r.removed, default_flow_style=True).strip(),
                "measured_rms_deg_h": yaml.safe_dump(r.measured_rms_deg_h, default_flow_style=True).strip(),
                "level_deg_h": "none" if r.level_deg_h is None else float(r.level_deg_h),
                "scale": yaml.safe_dump(r.scale, default_flow_style=True).strip(),
                "resample": str(r.resample), "recycle": r.recycle, "copies": float(r.copies),
                "axes": ", ".join(f"{a} <- {f} (+{off:g} s)" for a, (f, off) in r.axes.items()),
                "samples_published": self.k, "n_samples": self.n, "sim_time_s": self.k * self.dt,
                "simulator_sample": self.progress, "window_samples": self.window, "max_lead_samples": self.max_lead,
                "imu_messages_seen": self.imu_seen, "scenario_checked": self._scenario_checked, "wall_time_s": wall,
                "rms_published_x_deg_h": float(rms[0]), "rms_published_y_deg_h": float(rms[1]),
                "rms_published_z_deg_h": float(rms[2]), "report": r.format()}
        return vals

    def publish_diagnostics(self) -> None:
        self.pub_diag.publish(diagnostic_array(
            self, "ssins: bag replay", self.diagnostic_values(), level=DiagnosticStatus.OK,
            message=f"replaying {self.report.topic} of {self.report.file}"))

    def on_shutdown(self) -> None:
        if self.context.ok() and hasattr(self, "report"):
            self.publish_diagnostics()


def main(args: Sequence[str] | None = None) -> int:
    return run_node(BagReplayNode, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
