"""A graph run's result (:class:`GraphResult`): its verdict, the figures read back from its bag, the
summary JSON and the text report of ``ssins graph``."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..bags import runbag
from ..bags.errors import BagError
from ..core import units
from ..graph.supervisor import describe_exit
from ..nodes import contract as t

if TYPE_CHECKING:
    from ..core.scenario import Scenario
    from ..graph.options import GraphOptions


@dataclass
class GraphResult:
    ok: bool
    failure: str | None
    scenario: Scenario
    n_samples: int
    n_nav: int
    domain_id: int
    record: Path
    summary_path: Path
    log_dir: Path
    run_id: str = ""
    warnings: list[str] = field(default_factory=list)  # dropped / refused messages, by node, topic and reason
    incomplete: list[str] = field(default_factory=list)  # samples a node filled or missed: the result is not whole
    others: list[str] = field(default_factory=list)  # other nodes on the domain (users' own: welcome)
    foreign: list[str] = field(default_factory=list)  # foreign nodes / publishers seen
    interrupted: int | None = None                   # the signal that stopped the launcher
    wall_s: float = 0.0
    run_wall_s: float = 0.0            # the producer's own wall time (its final diagnostics), else
                                       # first /clock seen by the launcher to the producer's exit
    sim_s: float = 0.0
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)  # whole life of each process
    cpu_run_s: dict[str, float] = field(default_factory=dict)  # first /clock to producer exit (no start-up)
    killed: list[str] = field(default_factory=list)
    sim_wall_s: float | None = None
    machine_busy: float | None = None  # busy fraction of all CPUs of the machine during the run (/proc/stat)
    max_stall_s: float = 0.0           # longest wall time without /clock progress during the run
    # (sim s, wall s, consumers with the oldest ack) > 1 s
    stalls: list[tuple[float, float, list[str] | None]] = field(default_factory=list)
    recorder_counts: dict[str, int] | None = None  # <bag>.counts.json: messages per topic
    recorder_report: dict[str, Any] | None = None  # <bag>.counts.json whole: counts, refused messages, foreign sources
    bag_counts: dict[str, int] | None = None  # bag metadata (or read, with read_counts)
    errors: dict[str, float] | None = None  # from the bag: error_summary
    monitor_summary: dict[str, Any] | None = None  # error monitor's summary JSON
    diagnostics: dict[str, dict[str, str]] | None = None  # last /diagnostics of each node (from the bag)
    plot: Path | None = None
    bag_error: str | None = None
    done: dict[str, int | None] = field(default_factory=dict)  # what was done: samples published, recorded, processed
    shm_removed: list[str] = field(default_factory=list)  # Fast DDS files of the run's killed processes, removed

    @classmethod
    def new(cls, scn: Scenario, record: Path, summary_path: Path, log_dir: Path, domain: int,
            **kw: Any) -> GraphResult:
        """A run's result before anything is known of it (``ok`` False until the run says otherwise)."""
        return cls(ok=False, failure=None, scenario=scn, n_samples=scn.n_samples, n_nav=scn.n_nav, domain_id=domain,
                   record=record, summary_path=summary_path, log_dir=log_dir, **kw)

    @property
    def imu_rate_msgs(self) -> float:
        return self.n_samples / self.run_wall_s if self.run_wall_s > 0 else 0.0

    @property
    def status(self) -> str:
        """The verdict line: FAILED, INCOMPLETE (samples filled or missing: never OK), OK with warnings, OK."""
        if not self.ok:
            return f"FAILED: {self.failure}"
        if self.incomplete:
            return "INCOMPLETE: " + "; ".join(self.incomplete + self.warnings)
        if self.warnings:
            return "OK with warnings: " + "; ".join(self.warnings)
        return "OK"

    @property
    def exit_status(self) -> int:
        """0 OK, 1 failed, 3 incomplete, 128 + the signal that interrupted it."""
        if self.interrupted:
            return 128 + self.interrupted
        if not self.ok:
            return 1
        return 3 if self.incomplete else 0


def summary_ready(path: Path, since: float) -> dict[str, Any] | None:
    """The error monitor's summary file, once written (after ``since``) and final; else None."""
    try:
        if path.stat().st_mtime < since:
            return None
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or not data.get("finished", True):
        return None
    return data



def timing(res: GraphResult, t_sim_done: float | None, cpu_done: Mapping[str, float] | None,
           machine_done: tuple[float, float] | None,
           cpu_hist: Sequence[tuple[float, Mapping[str, float], tuple[float, float] | None]]) -> None:
    """CPU per node over the producer's own timing window (consumers ready -> last ack)."""
    if not (t_sim_done is not None and cpu_hist and cpu_done):
        return
    wall = res.sim_wall_s or res.run_wall_s
    t_start = t_sim_done - wall
    before = [h for h in cpu_hist if h[0] <= t_start]
    _t, first, machine_first = before[-1] if before else cpu_hist[0]
    res.run_wall_s = wall
    res.cpu_run_s = {n: cpu_done[n] - first.get(n, 0.0) for n in cpu_done}
    if machine_first and machine_done and machine_done[1] > machine_first[1]:
        res.machine_busy = (machine_done[0] - machine_first[0]) / (machine_done[1] - machine_first[1])


#: counters in the nodes' final diagnostics that mean the result lacks samples (the run is INCOMPLETE)
_INCOMPLETE_COUNTERS = {"samples_filled": "samples filled (gap in the stamps)", "attitude_missing": "attitudes missing",
                        "samples_missing": "samples missed", "commands_missing": "gimbal commands missing",
                        "replay_missing": "replay samples missing", "unmatched_nav_fixes": "unmatched fixes"}
#: counters that mean a message was not used as published, the result being whole
_WARN_COUNTERS = {"acks_refused": "acks refused", "acks_from_unknown_nodes": "acks from unknown nodes",
                  "deadline_misses": "realtime deadline misses", **_INCOMPLETE_COUNTERS}


def run_incomplete(diagnostics: Mapping[str, Mapping[str, str]] | None) -> list[str]:
    """The samples each node filled or missed (one string each; empty: the result is whole)."""
    return [w for w in run_warnings(diagnostics, None) if any(w.endswith(v) for v in _INCOMPLETE_COUNTERS.values())]


def run_warnings(diagnostics: Mapping[str, Mapping[str, str]] | None,
                 refused: Mapping[str, Mapping[str, int]] | None) -> list[str]:
    """Every dropped, refused or missing message of a run, by node, topic and reason (one string each)."""
    out = []
    for name, values in sorted((diagnostics or {}).items()):
        node = name.replace("ssins: ", "")
        for key, value in values.items():
            if not (key.startswith("dropped ") or key in _WARN_COUNTERS):
                continue
            try:
                n = int(float(value))
            except (ValueError, OverflowError):
                continue
            if n <= 0:
                continue
            if key.startswith("dropped "):
                out.append(f"{node}: {n} dropped on {key[len('dropped '):]}")
            elif key in _WARN_COUNTERS:
                out.append(f"{node}: {n} {_WARN_COUNTERS[key]}")
    for topic, reasons in sorted((refused or {}).items()):
        for reason, n in sorted(reasons.items()):
            out.append(f"bag_recorder: {n} refused on {topic}: {reason} (not recorded)")
    return out


def read_back(opts: GraphOptions, res: GraphResult) -> None:
    """Counts, errors and the nodes' final diagnostics from the bag (the proof that it is readable)."""
    read_recorder_report(res)
    try:
        res.bag_counts = (runbag.topic_counts if opts.read_counts else runbag.metadata_counts)(res.record)
        take_diagnostics(res, runbag.last_diagnostics(res.record))
        take_errors(opts, res, runbag.error_series(res.record))
    except BagError as exc:
        res.bag_error = str(exc)
        res.failure = res.failure or f"bag not readable: {exc}"
    judge(res)


def read_recorder_report(res: GraphResult) -> None:
    """``<bag>.counts.json``: what the recorder wrote, refused and saw."""
    try:
        res.recorder_report = json.loads(runbag.counts_path(res.record).read_text())
        res.recorder_counts = res.recorder_report["counts"]
    except (OSError, ValueError, KeyError, TypeError):
        res.recorder_report = res.recorder_counts = None


def take_diagnostics(res: GraphResult, diagnostics: dict[str, dict[str, str]]) -> None:
    """The nodes' last diagnostics ({status name: {key: value}}) and the producer's own wall time."""
    res.diagnostics = diagnostics
    producer = diagnostics.get("ssins: sensor simulator") or diagnostics.get("ssins: bag play") or {}
    try:
        if int(producer.get("samples_published", producer.get("imu_samples_played", -1))) == res.n_samples:
            res.sim_wall_s = float(producer["wall_time_s"])
    except (KeyError, ValueError):
        pass


def take_errors(opts: GraphOptions, res: GraphResult, series: dict[str, Any]) -> None:
    """The error figures (and the plot) of an error series (runbag.error_series)."""
    res.errors = runbag.error_summary(series)
    if opts.plot:
        from ..plots import plot_error_series
        res.plot = Path(plot_error_series(opts.plot, series, title=f"{res.scenario.name}: node graph, "
                                          f"{res.scenario.duration / units.HOUR:g} h"))


def judge(res: GraphResult) -> None:
    """Incomplete, warnings and foreign sources from the diagnostics and the recorder's report."""
    report = res.recorder_report or {}
    res.incomplete = run_incomplete(res.diagnostics)
    res.warnings = [w for w in run_warnings(res.diagnostics, report.get("rejected")) if w not in res.incomplete]
    foreign = list(report.get("foreign") or [])
    if foreign:
        res.foreign = res.foreign or foreign
        res.failure = res.failure or f"the recorder saw a foreign data source: {foreign[0]}"


def what_was_done(res: GraphResult) -> dict[str, int | None]:
    """Samples published (the producer's last diagnostics), recorded (the recorder's counts) and processed
    (each consumer's): the summary of a failed run states these, not the plan."""
    diag = res.diagnostics or {}
    producer = diag.get("ssins: sensor simulator") or diag.get("ssins: bag play") or {}
    counts = res.recorder_counts or res.bag_counts or {}

    def number(v):
        try:
            return int(float(v))
        except (TypeError, ValueError):
            return None
    done = {"samples_planned": res.n_samples,
            "samples_published": number(producer.get("samples_published", producer.get("imu_samples_played"))),
            "samples_recorded": counts.get(t.TOPIC_IMU),
            "nav_steps_recorded": counts.get(t.TOPIC_NAV_FIX)}
    mech = diag.get("ssins: mechanization") or {}
    if "samples_processed" in mech:
        done["samples_processed_mechanization"] = number(mech["samples_processed"])
    return done


def write_summary(res: GraphResult) -> None:
    """The error monitor's summary JSON plus a ``graph`` section (run figures, counts, bag errors).

    A write failure (a full disk, a read-only folder) fails the run with one line naming the path and
    the error; nothing half-written is left (the temporary file is removed)."""
    res.done = what_was_done(res)
    tmp = res.summary_path.with_name(res.summary_path.name + ".tmp")
    try:
        data = dict(res.monitor_summary or {})
        data["graph"] = graph_section(res)
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True, default=str) + "\n")
        tmp.replace(res.summary_path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        res.ok = False
        res.failure = res.failure or f"cannot write the summary {res.summary_path}: {exc.strerror or exc} " \
            f"(errno {exc.errno})"


def graph_section(res: GraphResult) -> dict[str, Any]:
    return {"ok": res.ok, "status": res.status, "exit_status": res.exit_status, "failure": res.failure,
            "warnings": res.warnings, "incomplete": res.incomplete, "foreign": res.foreign,
            "other_nodes": res.others, "run_id": res.run_id, "scenario": res.scenario.name,
            "duration_h": res.scenario.duration / units.HOUR, "imu_rate_hz": res.scenario.imu_rate,
            "nav_rate_hz": res.scenario.nav_rate, "n_samples_planned": res.n_samples, "n_nav": res.n_nav,
            "n_samples": res.done.get("samples_published") if not res.ok else res.n_samples, "done": res.done,
            "wall_s": res.wall_s, "run_wall_s": res.run_wall_s,
            "imu_msgs_per_s": res.imu_rate_msgs if res.ok else None,
            "real_time_factor": res.scenario.duration / res.run_wall_s if res.run_wall_s > 0 else None,
            "max_stall_s": res.max_stall_s, "stalls": res.stalls, "machine_busy": res.machine_busy,
            "exit_codes": res.exit_codes, "cpu_s": res.cpu_s, "cpu_run_s": res.cpu_run_s, "bag": str(res.record),
            "bag_counts": res.bag_counts or res.recorder_counts, "recorder": res.recorder_report,
            "errors_from_bag": res.errors, "plot": str(res.plot) if res.plot else None,
            "bag_error": res.bag_error, "domain_id": res.domain_id, "shm_removed": res.shm_removed}


def format_report(res: GraphResult) -> str:
    """The final report: status line first, then error figures, counts, throughput."""
    lines = [f"ssins graph: {res.status}"]
    if res.run_wall_s > 0:
        lines.append(f"  {res.n_samples} IMU samples in {res.run_wall_s:.1f} s "
                     f"({res.imu_rate_msgs / 1000:.2f}k IMU msg/s, real-time factor "
                     f"{res.scenario.duration / res.run_wall_s:.1f}x); total wall {res.wall_s:.1f} s")
    e = res.errors or {}
    if e:
        lines.append(f"  navigation errors over {e['duration_h']:.4g} h (from the bag, /ssins/error/position):")
        lines.append(f"    max latitude error    {e['max_lat_nmi']:.6g} nmile")
        lines.append(f"    max longitude error   {e['max_lon_nmi']:.6g} nmile (east distance)")
        lines.append(f"    max radial error      {e['max_radial_nmi']:.6g} nmile")
        lines.append(f"    accuracy              1 nmile per {e['hours_per_nmile']:.4g} hours")
        if "max_graph_minus_analytic_lat_nmi" in e:
            lines.append(f"    graph vs analytic     max |d lat| {e['max_graph_minus_analytic_lat_nmi']:.3g}, "
                         f"max |d lon| {e['max_graph_minus_analytic_lon_nmi']:.3g} nmile (Eq. 12)")
    if res.bag_counts:
        imu = res.bag_counts.get(t.TOPIC_IMU)
        fix = res.bag_counts.get(t.TOPIC_NAV_FIX)
        lines.append(f"  bag {res.record} (closed, read back with rosbags): {sum(res.bag_counts.values())} "
                     f"messages; /ssins/imu {'not recorded' if imu is None else imu} (n_samples "
                     f"{res.n_samples}), /ssins/nav/fix {'not recorded' if fix is None else fix} (n_nav {res.n_nav})")
    if res.bag_error:
        lines.append(f"  bag problem: {res.bag_error}")
    if res.plot:
        lines.append(f"  plot {res.plot}")
    lines.append(f"  summary {res.summary_path}")
    if res.cpu_run_s and res.n_samples:
        per = ", ".join(f"{n} {1e6 * s / res.n_samples:.0f}" for n, s in res.cpu_run_s.items())
        lines.append(f"  CPU us per IMU sample during the run: {per} "
                     f"(total {1e6 * sum(res.cpu_run_s.values()) / res.n_samples:.0f}, {os.cpu_count()} CPUs"
                     + (f", machine busy {100 * res.machine_busy:.0f} %" if res.machine_busy is not None else "")
                     + ")")
    bad = {n: c for n, c in res.exit_codes.items() if c not in (0, None) and c not in (130, 143)}
    if bad:
        lines.append("  exit codes: " + ", ".join(f"{n} {describe_exit(c)}" for n, c in bad.items()))
    return "\n".join(lines)
