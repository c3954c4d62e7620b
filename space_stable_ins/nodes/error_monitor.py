"""``error_monitor`` node: navigation error against the truth and against Eq. (12)/(14).

Matches ``/ssins/nav/fix`` with ``/ssins/truth/fix`` by stamp, publishes the position error (the
batch engine's math, ``core.batch.position_errors_m``) and the Eq. (12) prediction, and keeps a
running summary (keys as ``BatchResult.summary()``) on ``/diagnostics`` and in ``summary_file``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from typing import TYPE_CHECKING, Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import NavSatFix

from ..core import batch, units
from . import adapters as ad
from . import contract as t
from .consumer import CONSUMER_SCENARIO_PARAMS, StreamEnd, consumer_io, stream_scenario
from .diagnostics import diagnostic_array
from .params import FRAME_PARAMS, RUN_PARAMS, NodeParameterError, Param, declare_all, declare_frames
from .process import EXIT_INCOMPLETE, EXIT_OK, Finished, run_node

if TYPE_CHECKING:
    from collections.abc import Sequence

NODE_NAME = "error_monitor"
MAX_BUFFER = 100000         # fixes buffered per side while the partner is missing
OWN_PARAMS = (
    Param("summary_period_s", 60.0, "sim seconds between summaries (/diagnostics, summary_file)",
          lambda v: v > 0, "must be > 0"),
    Param("summary_file", "", "JSON file the running summary is written to (empty: none)"),
)
PARAMS = CONSUMER_SCENARIO_PARAMS + OWN_PARAMS + FRAME_PARAMS + RUN_PARAMS


class ErrorMonitorNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        p = declare_all(self, OWN_PARAMS)           # checked before waiting for a stream's scenario
        self.frames = declare_frames(self)
        self.period = p["summary_period_s"]
        self.summary_file = p["summary_file"]
        if self.summary_file:
            folder = os.path.dirname(os.path.abspath(self.summary_file))
            if not os.path.isdir(folder):
                raise NodeParameterError(f"parameter 'summary_file': directory {folder} does not exist")
        self.scn = scn = stream_scenario(self)
        self.dt = 1.0 / scn.imu_rate
        self.t_end = scn.n_nav / scn.nav_rate
        q = t.DATA_QOS
        self.pub_err = self.create_publisher(Vector3Stamped, t.TOPIC_ERROR_POSITION, q)
        self.pub_ana = self.create_publisher(Vector3Stamped, t.TOPIC_ERROR_ANALYTIC, q)
        self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, q)
        self.sub_nav = self.create_subscription(NavSatFix, t.TOPIC_NAV_FIX, self._on_nav, q)
        self.sub_truth = self.create_subscription(NavSatFix, t.TOPIC_TRUTH_FIX, self._on_truth, q)
        io = consumer_io(
            self, scn, {self.sub_nav: t.TOPIC_NAV_FIX, self.sub_truth: t.TOPIC_TRUTH_FIX},
            [self.sub_nav, self.sub_truth], frames=self.frames.by_topic,
            waits_for=f"{self.sub_nav.topic_name} (from mechanization) and "
            f"{self.sub_truth.topic_name} (from sensor_simulator or bag play)")
        self.guard, self.acker, self.roster, self.waiting = io.guard, io.acker, io.roster, io.waiting
        self.end = StreamEnd(self, self._on_end)
        self._err = Vector3Stamped()
        self._err.header.frame_id = self.frames.error
        self._ana = Vector3Stamped()
        self._ana.header.frame_id = self.frames.error
        self._nav = {}          # sample index -> (stamp, llh rad)
        self._truth = {}
        self._last = -1         # last processed index
        self.n_fixes = 0
        self.unmatched = 0
        self.max_lat = self.max_east = self.max_radial = self.final_radial = 0.0     # nmile
        self.max_ana_diff = 0.0
        self.max_alt = 0.0
        self.final = (0.0, 0.0, 0.0)
        self.t = 0.0
        self.finished = False
        self._next_summary = self.period
        self._next_log_h = 1
        self.get_logger().info(
            f"comparing {self.sub_nav.topic_name} with {self.sub_truth.topic_name}; summary every "
            f"{self.period:g} sim s{(' to ' + self.summary_file) if self.summary_file else ''}")

    # ------------------------------------------------------------------ input
    def _read(self, sub, msg, buf, info):
        llh = (msg.latitude, msg.longitude, msg.altitude)
        self.waiting.arrived = True
        if not self.guard.check(sub.topic_name, msg.header, llh, seq=info.get("publication_sequence_number")):
            return
        k = ad.sample_index(msg.header.stamp, self.dt)
        if k <= self._last:
            return self.guard.drop(sub.topic_name, "fix older than the last matched one",
                                   f" (sample {k} <= {self._last})")
        buf[k] = (msg.header.stamp, (math.radians(llh[0]), math.radians(llh[1]), float(llh[2])))
        if len(buf) > MAX_BUFFER:
            del buf[min(buf)]
        self._match()

    def _on_nav(self, msg, info):
        self._read(self.sub_nav, msg, self._nav, info)

    def _on_truth(self, msg, info):
        self._read(self.sub_truth, msg, self._truth, info)

    def _match(self):
        for k in sorted(k for k in self._nav if k in self._truth):
            stamp, nav = self._nav.pop(k)
            _, truth = self._truth.pop(k)
            for old in [i for i in self._nav if i < k]:
                del self._nav[old]
                self.unmatched += 1
            for old in [i for i in self._truth if i < k]:
                del self._truth[old]
            self._last = k
            self._process(stamp, nav, truth)

    def _process(self, stamp, nav, truth):
        t = ad.stamp_to_sec(stamp)
        north, east, up = (float(x) for x in batch.position_errors_m(nav, truth))
        a_lat, a_east = batch.analytic_prediction(self.scn, t)
        a_n, a_e = float(a_lat) * units.NMILE, float(a_east) * units.NMILE
        self._err.header.stamp = stamp
        ad.set_vec(self._err.vector, (north, east, up))
        self._ana.header.stamp = stamp
        ad.set_vec(self._ana.vector, (a_n, a_e, 0.0))
        self.pub_err.publish(self._err)
        self.pub_ana.publish(self._ana)
        nm = units.NMILE
        self.n_fixes += 1
        self.t = t
        self.max_lat = max(self.max_lat, abs(north) / nm)
        self.max_east = max(self.max_east, abs(east) / nm)
        self.final_radial = math.hypot(north, east) / nm
        self.max_radial = max(self.max_radial, self.final_radial)
        self.max_ana_diff = max(self.max_ana_diff, math.hypot(north - a_n, east - a_e) / nm)
        self.max_alt = max(self.max_alt, abs(up))
        self.final = (north, east, up)
        self.acker.done(stamp)
        self.end.progress(ad.stamp_ns(stamp))
        end = t >= self.t_end - 0.5 * self.dt
        if end:
            self.finished = True
        if t >= self._next_summary - 1e-9 or end:
            self._next_summary = (math.floor(t / self.period + 1e-9) + 1) * self.period
            self.publish_summary()
        if t >= self._next_log_h * units.HOUR - 1e-9 or end:
            self._next_log_h = math.floor(t / units.HOUR + 1e-9) + 1
            self.get_logger().info(self.summary_text())

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict[str, Any]:
        hours = self.t / units.HOUR
        return {
            "duration_h": hours,
            "max_lat_nmi": self.max_lat,
            "max_lon_nmi": self.max_east,
            "max_radial_nmi": self.max_radial,
            "final_radial_nmi": self.final_radial,
            "hours_per_nmile": hours / self.max_radial if self.max_radial > 0 else math.inf,
            "max_analytic_diff_nmi": self.max_ana_diff,
            "max_alt_err_m": self.max_alt,
            "final_lat_err_m": self.final[0],
            "final_east_err_m": self.final[1],
            "n_fixes": self.n_fixes,
            "unmatched_nav_fixes": self.unmatched,
            "dropped_messages": self.guard.total,
            "finished": self.finished,
            "scenario": self.scn.name,
        }

    def summary_text(self) -> str:
        s = self.summary()
        return (f"t = {s['duration_h']:.4g} h: max |lat err| {s['max_lat_nmi']:.4g} nmile, max |east err| "
                f"{s['max_lon_nmi']:.4g} nmile, max radial {s['max_radial_nmi']:.4g} nmile "
                f"(1 nmile per {s['hours_per_nmile']:.4g} h), max |sim - Eq. 12| "
                f"{s['max_analytic_diff_nmi']:.3g} nmile, {s['dropped_messages']} dropped")

    def publish_summary(self) -> None:
        s = self.summary()
        level, text = DiagnosticStatus.OK, self.summary_text()
        vals = dict(s)
        vals.update(self.guard.diagnostic_values())
        vals.update(self.roster.diagnostic_values())
        self.pub_diag.publish(diagnostic_array(self, "ssins: navigation error", vals, level=level,
                                               message=text, stamp_ns=round(self.t * 1e9)))
        self.write_summary(s)

    def write_summary(self, s: dict[str, Any] | None = None) -> None:
        if not self.summary_file:
            return
        s = s or self.summary()
        path = os.path.abspath(self.summary_file)
        fd, tmp = tempfile.mkstemp(prefix=".summary-", suffix=".json", dir=os.path.dirname(path))
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(s, fh, indent=1)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def _on_end(self, end_ns):
        """The producer's stream ended: every navigation step up to it should have been matched."""
        expected = (ad.index_of_ns(end_ns, self.dt) + 1) // self.scn.samples_per_nav
        missing = max(0, expected - self.n_fixes)
        self.get_logger().info(f"end of stream: {self.n_fixes} of {expected} navigation steps compared"
                               + (f"; INCOMPLETE: {missing} never matched, exit status {EXIT_INCOMPLETE}"
                                  if missing else "; complete"))
        raise Finished(EXIT_INCOMPLETE if missing else EXIT_OK)

    def on_shutdown(self) -> None:
        if self.context.ok():
            self.publish_summary()
        else:
            self.write_summary()


def main(args: Sequence[str] | None = None) -> int:
    return run_node(ErrorMonitorNode, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
