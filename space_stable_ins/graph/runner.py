"""The node graph as separate processes, supervised: the code path of ``ssins graph``.

:func:`run_graph` starts bag_recorder, error_monitor, mechanization,
gimbal_controller and sensor_simulator (in that order; the simulator holds
the data back until every consumer said hello), each a console script next
to ``sys.executable`` with ``--ros-args -p ...``, all with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, one ``ROS_DOMAIN_ID`` and (by
default) the Fast DDS profile :data:`FAST_DDS_PROFILE` (20 ms heartbeats, see
there why).

Supervision:

* progress from ``/clock`` (a best-effort depth-1 subscription in the
  launcher, so it never holds the graph back): a line every few seconds;
  the acks are watched the same way, so a stall > 1 s is recorded with the
  consumer(s) holding it (``GraphResult.stalls``);
* a node that exits non-zero (or is killed) at any time, or exits 0 while the
  simulator is still running, ends the run: its name and exit code are
  reported with the tail of its log, the others get SIGINT (the simulator
  first, the recorder last), SIGKILL after ``stop_timeout``; the recorder
  closes its bag on SIGINT.  SIGINT/SIGTERM to the launcher does the same
  (exit status 130); if the launcher itself is killed the nodes get SIGTERM
  from the kernel (PR_SET_PDEATHSIG) and the recorder still closes the bag;
* no ``/clock`` progress for ``stall_timeout`` s also ends the run;
* when the simulator exits 0 (every consumer acked the last sample - the
  recorder only once it holds every stamped output up to that sample) the
  launcher waits for the error monitor's final summary file
  (``finished: true``), SIGINTs the consumers, then the recorder, and reads
  the bag back with rosbags (counts, errors for the plot, the simulator's
  final diagnostics for its own wall time).
* throughput: the simulator's own wall time (consumers ready -> last ack);
  CPU per process from /proc/<pid>/stat over that window, and the machine's
  busy fraction from /proc/stat (other users of the CPUs show up there).
"""

import json
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..core import scenario as scenario_mod
from ..core import units
from ..nodes.bag_recorder import counts_path
from . import bagread
from .supervisor import NodeSpec, Supervisor, console_script, describe_exit, machine_cpu_seconds

SIMULATOR = "sensor_simulator"
RECORDER = "bag_recorder"
REPLAY = "bag_replay"
CONSUMER_NODES = ("gimbal_controller", "mechanization", "error_monitor")
NODES = (SIMULATOR,) + CONSUMER_NODES + (RECORDER,)
START_ORDER = (RECORDER, "error_monitor", "mechanization", "gimbal_controller", REPLAY, SIMULATOR)


class GraphError(Exception):
    """Bad options (before anything was started)."""


@dataclass
class GraphOptions:
    scenario_file: str
    record: str
    hours: float = None
    storage: str = "mcap"
    domain_id: int = None
    imu_rate: float = None
    nav_rate: float = None
    plot: str = None
    summary: str = None
    log_dir: str = None
    force: bool = False
    executables: dict = None        # node name -> argv prefix (stand-ins); default: console scripts
    node_params: dict = None        # node name -> {parameter: value}, added to the defaults
    progress_every: float = 3.0
    finish_timeout: float = 60.0
    stop_timeout: float = 10.0
    stall_timeout: float = 60.0
    startup_timeout: float = 120.0
    dds_profile: str = "auto"       # "auto" (the environment's FASTRTPS_DEFAULT_PROFILES_FILE if set, else
                                    # "tuned"), "tuned" (FAST_DDS_PROFILE, written to the log dir), "none",
                                    # or the path of a Fast DDS XML file
    replay: str = "auto"            # bag_replay: "auto" (when the scenario has a replay: mapping), "on", "off"
    nodes: tuple = None             # the nodes to start (default: all five; the simulator and the
                                    # recorder are required); pass the simulator's 'consumers' to match
    read_counts: bool = False       # count the bag by reading every message (slow for long runs)
    hook: object = None             # hook(runner_state) once per supervision loop (tests)
    quiet: bool = False


@dataclass
class GraphResult:
    ok: bool
    failure: str
    scenario: object
    n_samples: int
    n_nav: int
    domain_id: int
    record: Path
    summary_path: Path
    log_dir: Path
    wall_s: float = 0.0
    run_wall_s: float = 0.0            # the simulator's own wall time (its final diagnostics), else
                                       # first /clock seen by the launcher to the simulator's exit
    sim_s: float = 0.0
    exit_codes: dict = field(default_factory=dict)
    cpu_s: dict = field(default_factory=dict)         # whole life of each process
    cpu_run_s: dict = field(default_factory=dict)     # first /clock to simulator exit (no start-up)
    killed: list = field(default_factory=list)
    sim_wall_s: float = None           # wall_time_s of the simulator's final diagnostics
    machine_busy: float = None         # busy fraction of all CPUs of the machine during the run (/proc/stat)
    max_stall_s: float = 0.0           # longest wall time without /clock progress during the run
    stalls: list = field(default_factory=list)    # (sim s, wall s, consumers with the oldest ack) > 1 s
    recorder_counts: dict = None       # <bag>.counts.json
    bag_counts: dict = None            # bag metadata (or read, with read_counts)
    errors: dict = None                # from the bag: error_summary
    monitor_summary: dict = None       # error monitor's summary JSON
    plot: Path = None
    bag_error: str = None

    @property
    def imu_rate_msgs(self):
        return self.n_samples / self.run_wall_s if self.run_wall_s > 0 else 0.0


def default_domain_id():
    """A free-ish ROS_DOMAIN_ID from the pid (20..79; tests and experiments use 80..99)."""
    return 20 + os.getpid() % 60


def ros_value(v):
    """A --ros-args ``-p name:=value`` value (YAML)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return json.dumps([str(x) for x in v]) if all(isinstance(x, str) for x in v) else json.dumps(list(v))
    return json.dumps(str(v))


def node_argv(prefix, params):
    argv = list(prefix) + ["--ros-args"]
    for k, v in params.items():
        argv += ["-p", f"{k}:={ros_value(v)}"]
    return argv


def _is_bag_dir(p):
    return p.is_dir() and ((p / "metadata.yaml").exists() or any(p.glob("*.mcap")) or any(p.glob("*.db3"))
                           or not any(p.iterdir()))


def prepare(opts):
    """Validate options, load the scenario; returns (scenario, record, summary, log_dir, domain)."""
    if opts.nodes is not None and not {SIMULATOR, RECORDER} <= set(opts.nodes) <= set(NODES + (REPLAY,)):
        raise GraphError(f"nodes must include {SIMULATOR} and {RECORDER} and be among {list(NODES)}")
    if opts.replay not in ("auto", "on", "off"):
        raise GraphError(f"replay must be auto, on or off, got {opts.replay!r}")
    if opts.dds_profile not in (None, "auto", "tuned", "none") and not Path(opts.dds_profile).is_file():
        raise GraphError(f"--dds-profile {opts.dds_profile!r}: not auto, tuned, none or an existing file")
    if opts.storage not in ("mcap", "sqlite3"):
        raise GraphError(f"--storage must be mcap or sqlite3, got {opts.storage!r}")
    scn = scenario_mod.load(opts.scenario_file)
    changes = {k: float(v) for k, v in (("duration_h", opts.hours), ("imu_rate_hz", opts.imu_rate),
                                         ("nav_rate_hz", opts.nav_rate)) if v is not None}
    for k, v in changes.items():
        if not v > 0:
            raise GraphError(f"{k} must be > 0, got {v}")
    if changes:
        scn = scn.with_changes(**changes)
    if opts.replay == "on" and not scn.replay:
        raise GraphError(f"--replay on: scenario {opts.scenario_file} has no replay: mapping")
    record = Path(opts.record).expanduser()
    if not opts.record or record.name in ("", ".", ".."):
        raise GraphError(f"--record {opts.record!r}: names no bag")
    if record.exists():
        if not opts.force:
            raise GraphError(f"--record {str(record)!r} exists already (use --force to replace it)")
        if not _is_bag_dir(record):
            raise GraphError(f"--record {str(record)!r} exists and is not a bag; not removing it")
        shutil.rmtree(record)
    record.parent.mkdir(parents=True, exist_ok=True)
    counts_path(record).unlink(missing_ok=True)
    summary = Path(opts.summary) if opts.summary else record.with_name(record.name + ".summary.json")
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.unlink(missing_ok=True)
    log_dir = Path(opts.log_dir) if opts.log_dir else record.with_name(record.name + ".logs")
    domain = default_domain_id() if opts.domain_id is None else int(opts.domain_id)
    if not 0 <= domain <= 232:
        raise GraphError(f"--domain-id must be in 0..232, got {domain}")
    return scn, record, summary, log_dir, domain


def with_replay(opts, scn):
    """Whether the graph runs bag_replay (the raw-data replay of Sect. 5.2) for scenario ``scn``."""
    return opts.replay == "on" or (opts.replay == "auto" and bool(scn.replay))


def node_specs(opts, record, summary, replay=False):
    common = {"scenario_file": str(Path(opts.scenario_file).resolve())}
    if opts.hours is not None:
        common["duration_h"] = float(opts.hours)
    if opts.imu_rate is not None:
        common["imu_rate_hz"] = float(opts.imu_rate)
    if opts.nav_rate is not None:
        common["nav_rate_hz"] = float(opts.nav_rate)
    params = {
        SIMULATOR: dict(common, use_sim_time=False),
        "gimbal_controller": dict(common, use_sim_time=True),
        "mechanization": dict(common, use_sim_time=True),
        "error_monitor": dict(common, use_sim_time=True, summary_file=str(summary.resolve())),
        RECORDER: {"output": str(record.resolve()), "storage": opts.storage, "use_sim_time": True},
        REPLAY: dict(common),
    }
    if replay:
        params[SIMULATOR]["use_replay"] = True
    for name, extra in (opts.node_params or {}).items():
        params[name].update(extra)
    exes = opts.executables or {}
    wanted = set(opts.nodes or NODES) | ({REPLAY} if replay else set())
    return [NodeSpec(name, node_argv(exes.get(name) or console_script(name), params[name]))
            for name in START_ORDER if name in wanted]


#: Fast DDS XML: reliable writers heartbeat every 20 ms and answer NACKs at once (Fast DDS
#: defaults: 3 s and 5 ms).  Why: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps sets
#: up its own shared-memory transport (default port queue of 512 messages per process); a
#: consumer that gets several messages per sample (the recorder: ~4) and is briefly starved of
#: CPU overflows it, the sample is dropped and only repaired at the writer's next heartbeat -
#: the reader (reliable, in order) and so the whole credit window stall for up to 3 s.
#: Measured on 2 CPUs, window 400: 1-3 stalls of 1.8-2.7 s per 0.03 h run without, none with.
#: Only DataWriter/DataReader timing: the ROS QoS and rmw's transports are untouched.
FAST_DDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="ssins_graph_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
    </times>
  </publisher>
  <subscriber profile_name="ssins_graph_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </subscriber>
</profiles>
"""


def graph_env(domain, dds_profile="auto", log_dir=None):
    env = dict(os.environ)
    if dds_profile == "auto":
        dds_profile = "none" if env.get("FASTRTPS_DEFAULT_PROFILES_FILE") else "tuned"
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0", MPLBACKEND="Agg")
    if dds_profile == "tuned":
        path = Path(log_dir) / "fastdds_graph.xml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(FAST_DDS_PROFILE)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path.resolve())
    elif dds_profile not in (None, "none"):
        if not Path(dds_profile).is_file():
            raise GraphError(f"DDS profile {dds_profile!r} does not exist")
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(dds_profile).resolve())
    return env


class ClockWatch:
    """/clock in the launcher: own rclpy context, best-effort depth-1 subscription."""

    def __init__(self, domain):
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Header
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"ssins_graph_{os.getpid()}", context=self.ctx)
        self.sim_s = None
        self.node.create_subscription(Clock, "/clock", self._cb,
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.acks = {}          # consumer -> last acked stamp (s), for naming who holds a stall
        self.node.create_subscription(Header, "/ssins/flow/ack", self._ack,
                                      QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def _cb(self, msg):
        self.sim_s = msg.clock.sec + msg.clock.nanosec * 1e-9

    def _ack(self, msg):
        t = msg.stamp.sec + msg.stamp.nanosec * 1e-9
        if t > self.acks.get(msg.frame_id, -1.0):
            self.acks[msg.frame_id] = t

    def laggers(self):
        """The consumers whose last ack is the oldest."""
        if not self.acks:
            return []
        low = min(self.acks.values())
        return sorted(n for n, t in self.acks.items() if t <= low + 1e-9)

    def spin(self, timeout):
        self.executor.spin_once(timeout_sec=timeout)

    def close(self):
        try:
            self.executor.shutdown()
            self.node.destroy_node()
            self.rclpy.shutdown(context=self.ctx)
        except Exception:       # noqa: BLE001
            pass


def summary_ready(path, since):
    """The error monitor's summary file, once written (after ``since``) and final; else None."""
    try:
        if path.stat().st_mtime < since:
            return None
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict):
        return None
    for key in ("finished", "final", "complete", "done"):
        if key in data and not data[key]:
            return None
    return data


class _State:
    """What a hook sees: the supervisor, sim time, phase."""

    def __init__(self, sup):
        self.sup, self.sim_s, self.phase = sup, 0.0, "run"


def run_graph(opts, out=None):
    """Run the graph; returns a :class:`GraphResult` (``ok`` False with ``failure`` on any failure).

    Raises :class:`GraphError` / ScenarioError for bad options before starting anything.
    """
    out = out or sys.stdout

    def say(text):
        if not opts.quiet:
            out.write(text + "\n")
            out.flush()

    scn, record, summary_path, log_dir, domain = prepare(opts)
    n_samples = int(round(scn.duration * scn.imu_rate))
    res = GraphResult(ok=False, failure=None, scenario=scn, n_samples=n_samples, n_nav=scn.n_nav,
                      domain_id=domain, record=record, summary_path=summary_path, log_dir=log_dir)
    dur_h = scn.duration / units.HOUR
    say(f"ssins graph: scenario {scn.name!r}, {dur_h:g} h, IMU {scn.imu_rate:g} Hz ({n_samples} samples), "
        f"nav {scn.nav_rate:g} Hz{'; raw-data replay (bag_replay)' if with_replay(opts, scn) else ''}; "
        f"ROS_DOMAIN_ID={domain}; recording {record} ({opts.storage}); logs {log_dir}")
    replay = with_replay(opts, scn)
    sup = Supervisor(node_specs(opts, record, summary_path, replay), graph_env(domain, opts.dds_profile, log_dir), log_dir)
    interrupted = []
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            old_handlers[s] = signal.signal(s, lambda signum, _f: interrupted.append(signum))
    t0 = time.monotonic()
    t0_wall = time.time()
    watch = None
    state = _State(sup)
    try:
        sup.start()
        try:
            watch = ClockWatch(domain)
        except Exception as exc:        # noqa: BLE001 - progress is optional
            say(f"  (no progress display: {exc})")
        failure = None
        early = {}
        t_first_clock = t_sim_done = None
        cpu_first = cpu_done = machine_done = None
        cpu_hist = []
        stall_laggers = None
        last_sim, t_last_change = 0.0, t0
        t_last_line, sim_last_line = t0, 0.0
        while True:
            if watch is not None:
                watch.spin(0.1)
            else:
                time.sleep(0.1)
            now = time.monotonic()
            for p in sup.poll():
                if p.name == SIMULATOR and p.returncode == 0:
                    state.phase, t_sim_done = "finish", now
                    cpu_done = {n: q.cpu_s for n, q in sup.procs.items()}
                    machine_done = machine_cpu_seconds()
                elif p.returncode != 0:
                    failure = failure or f"node '{p.name}' died ({describe_exit(p.returncode)})"
                elif state.phase == "run" and p.name != REPLAY:      # bag_replay ends after the last sample
                    early[p.name] = now
            if state.phase == "run":
                cpu_hist.append((now, {n: q.cpu_s for n, q in sup.procs.items()}, machine_cpu_seconds()))
            if watch is not None and watch.sim_s is not None and watch.sim_s != last_sim:
                if t_first_clock is not None:
                    res.max_stall_s = max(res.max_stall_s, now - t_last_change)
                    if now - t_last_change > 1.0:
                        res.stalls.append((last_sim, round(now - t_last_change, 2), stall_laggers))
                stall_laggers = None
                if t_first_clock is None:
                    t_first_clock = now
                    cpu_first = {n: q.cpu_s for n, q in sup.procs.items()}
                last_sim, t_last_change = watch.sim_s, now
            state.sim_s = last_sim
            if watch is not None and t_first_clock is not None and stall_laggers is None \
                    and now - t_last_change > 0.5:
                stall_laggers = watch.laggers()
            if opts.hook is not None:
                opts.hook(state)
            if interrupted:
                failure = failure or f"interrupted ({signal.Signals(interrupted[0]).name})"
            if failure:
                break
            if state.phase == "run":
                for name, t in early.items():
                    if now - t > 3.0:
                        failure = f"node '{name}' exited (exit code 0) before the end of the run"
                if failure:
                    break
                if watch is not None:
                    if t_first_clock is None and now - t0 > opts.startup_timeout:
                        failure = f"no /clock from the simulator within {opts.startup_timeout:g} s of starting"
                    elif t_first_clock is not None and now - t_last_change > opts.stall_timeout:
                        failure = (f"stalled: sim time stuck at {last_sim:.1f} s for {opts.stall_timeout:g} s "
                                   "(a consumer not acknowledging?)")
                    if failure:
                        break
                if now - t_last_line >= opts.progress_every:
                    rate = (last_sim - sim_last_line) * scn.imu_rate / (now - t_last_line)
                    say(f"  sim {last_sim / units.HOUR:.3f} h / {dur_h:g} h, {rate / 1000:.1f}k IMU msg/s, "
                        f"real-time factor {(last_sim - sim_last_line) / (now - t_last_line):.0f}x")
                    t_last_line, sim_last_line = now, last_sim
            else:
                em = sup.procs.get("error_monitor")
                res.monitor_summary = summary_ready(summary_path, t0_wall)
                if res.monitor_summary is not None or em is None or em.returncode == 0:
                    break
                if now - t_sim_done > opts.finish_timeout:
                    failure = f"error_monitor wrote no final summary within {opts.finish_timeout:g} s"
                    break
        res.failure = failure
        res.sim_s = last_sim if state.phase == "run" else scn.duration
        if t_sim_done is not None:
            res.run_wall_s = t_sim_done - (t_first_clock if t_first_clock is not None else t0)
            if cpu_first is not None:
                res.cpu_run_s = {n: cpu_done[n] - cpu_first[n] for n in cpu_done}
        if failure:
            say(f"ssins graph: FAILED: {failure}")
            for p in sup.procs.values():
                if p.returncode not in (None, 0) and p.returncode not in [-s for s in p.signalled]:
                    tail = sup.tail(p.name)
                    if tail:
                        say(f"  --- last lines of {p.log_path} ---\n" + "\n".join("  " + x for x in tail.splitlines()))
            res.killed += sup.stop([n for n in (REPLAY, SIMULATOR) if n in sup.procs], timeout=opts.stop_timeout)
        if not failure and REPLAY in sup.procs:         # bag_replay ends by itself after the last sample
            deadline = time.monotonic() + opts.stop_timeout
            while sup.procs[REPLAY].returncode is None and time.monotonic() < deadline:
                sup.poll()
                time.sleep(0.05)
        res.killed += sup.stop([n for n in CONSUMER_NODES + (REPLAY,) if n in sup.procs], timeout=opts.stop_timeout)
        res.killed += sup.stop([RECORDER], timeout=opts.stop_timeout)
    finally:
        if sup.procs:
            res.killed += sup.stop(timeout=opts.stop_timeout)      # whatever is left (exceptions)
        if watch is not None:
            watch.close()
        for s, h in old_handlers.items():
            signal.signal(s, h)
    res.wall_s = time.monotonic() - t0
    res.exit_codes = {n: p.returncode for n, p in sup.procs.items()}
    res.cpu_s = {n: p.cpu_s for n, p in sup.procs.items()}
    if res.monitor_summary is None:
        res.monitor_summary = summary_ready(summary_path, t0_wall)
    rec = sup.procs[RECORDER]
    if rec.returncode != 0:
        res.bag_error = f"bag_recorder ended with {describe_exit(rec.returncode)}"
        res.failure = res.failure or res.bag_error
    _read_back(opts, res, say)
    if res.sim_wall_s and t_sim_done is not None and cpu_hist:
        # the simulator's own timing (consumers ready -> last ack): CPU over exactly that window
        t_start = t_sim_done - res.sim_wall_s
        before = [h for h in cpu_hist if h[0] <= t_start]
        _t, first, machine_first = before[-1] if before else cpu_hist[0]
        res.run_wall_s = res.sim_wall_s
        res.cpu_run_s = {n: cpu_done[n] - first.get(n, 0.0) for n in cpu_done}
        if machine_first and machine_done and machine_done[1] > machine_first[1]:
            res.machine_busy = (machine_done[0] - machine_first[0]) / (machine_done[1] - machine_first[1])
    res.ok = res.failure is None
    _write_summary(opts, res)
    return res


def _read_back(opts, res, say):
    """Counts and errors from the bag (rosbags): the proof that it is readable."""
    try:
        res.recorder_counts = json.loads(counts_path(res.record).read_text())["counts"]
    except (OSError, ValueError, KeyError):
        res.recorder_counts = None
    try:
        res.bag_counts = (bagread.topic_counts if opts.read_counts else bagread.metadata_counts)(res.record)
        sim = bagread.last_diagnostics(res.record).get("ssins: sensor simulator", {})
        try:
            if int(sim.get("samples_published", -1)) == res.n_samples:
                res.sim_wall_s = float(sim["wall_time_s"])
        except (KeyError, ValueError):
            pass
        series = bagread.error_series(res.record)
        res.errors = bagread.error_summary(series)
        if opts.plot:
            res.plot = Path(bagread.plot_errors(opts.plot, series, title=f"{res.scenario.name}: node graph, "
                                                f"{res.scenario.duration / units.HOUR:g} h"))
    except bagread.BagReadError as exc:
        res.bag_error = str(exc)
        res.failure = res.failure or f"bag not readable: {exc}"


def _write_summary(opts, res):
    """The error monitor's summary JSON plus a ``graph`` section (run figures, counts, bag errors)."""
    data = dict(res.monitor_summary or {})
    data["graph"] = graph_section(res)
    tmp = res.summary_path.with_name(res.summary_path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True, default=str) + "\n")
    tmp.replace(res.summary_path)


def graph_section(res):
    return {"ok": res.ok, "failure": res.failure, "scenario": res.scenario.name,
            "duration_h": res.scenario.duration / units.HOUR, "imu_rate_hz": res.scenario.imu_rate,
            "nav_rate_hz": res.scenario.nav_rate, "n_samples": res.n_samples, "n_nav": res.n_nav,
            "wall_s": res.wall_s, "run_wall_s": res.run_wall_s, "imu_msgs_per_s": res.imu_rate_msgs,
            "real_time_factor": res.scenario.duration / res.run_wall_s if res.run_wall_s > 0 else None,
            "max_stall_s": res.max_stall_s, "stalls": res.stalls, "machine_busy": res.machine_busy,
            "exit_codes": res.exit_codes, "cpu_s": res.cpu_s, "cpu_run_s": res.cpu_run_s, "bag": str(res.record),
            "bag_counts": res.bag_counts, "recorder_counts": res.recorder_counts,
            "errors_from_bag": res.errors, "plot": str(res.plot) if res.plot else None,
            "bag_error": res.bag_error, "domain_id": res.domain_id}


def _fmt(v, spec=".4g"):
    return format(v, spec) if isinstance(v, (int, float)) else str(v)


def format_report(res):
    """The final report: error figures (bag and error monitor), counts, throughput."""
    lines = []
    status = "OK" if res.ok else f"FAILED: {res.failure}"
    lines.append(f"ssins graph: {status}")
    if res.run_wall_s > 0:
        lines.append(f"  {res.n_samples} IMU samples in {res.run_wall_s:.1f} s "
                     f"({res.imu_rate_msgs / 1000:.2f}k IMU msg/s, real-time factor "
                     f"{res.scenario.duration / res.run_wall_s:.0f}x); total wall {res.wall_s:.1f} s")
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
    m = {k: v for k, v in (res.monitor_summary or {}).items() if k != "graph"}
    if m:
        flat = []
        for k, v in m.items():
            if isinstance(v, dict):
                flat += [f"{k}.{kk}={_fmt(vv)}" for kk, vv in v.items() if not isinstance(vv, (dict, list))]
            elif not isinstance(v, list):
                flat.append(f"{k}={_fmt(v)}")
        lines.append("  error_monitor summary: " + ", ".join(flat))
    if res.bag_counts:
        imu = res.bag_counts.get("/ssins/imu")
        fix = res.bag_counts.get("/ssins/nav/fix")
        lines.append(f"  bag {res.record} (closed, read back with rosbags): {sum(res.bag_counts.values())} "
                     f"messages; /ssins/imu {imu} "
                     f"(n_samples {res.n_samples}), /ssins/nav/fix {fix} (n_nav {res.n_nav})")
    if res.bag_error:
        lines.append(f"  bag problem: {res.bag_error}")
    if res.plot:
        lines.append(f"  plot {res.plot}")
    lines.append(f"  summary {res.summary_path}")
    cpu = ", ".join(f"{n} {s:.1f}" for n, s in res.cpu_s.items())
    lines.append(f"  CPU s per node (whole process): {cpu}")
    if res.cpu_run_s and res.n_samples:
        per = ", ".join(f"{n} {1e6 * s / res.n_samples:.0f}" for n, s in res.cpu_run_s.items())
        lines.append(f"  CPU us per IMU sample during the run: {per} "
                     f"(total {1e6 * sum(res.cpu_run_s.values()) / res.n_samples:.0f}, {os.cpu_count()} CPUs"
                     + (f", machine busy {100 * res.machine_busy:.0f} %" if res.machine_busy is not None else "")
                     + ")")
    bad = {n: c for n, c in res.exit_codes.items() if c not in (0, None)}
    if bad:
        lines.append("  exit codes: " + ", ".join(f"{n} {describe_exit(c)}" for n, c in bad.items()))
    return "\n".join(lines)
