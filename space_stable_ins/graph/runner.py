"""The node graph as separate supervised processes: the code path of ``ssins graph``.

:func:`run_graph` leases a free ROS domain (graph/domain.py), gives the run an id, starts the
recorder, the consumers and the producer (the sensor simulator, or bag play of a recorded run),
each a console script with ``--ros-args -p ...`` on localhost discovery, and supervises them:
progress from ``/clock``; the run's roster on ``/ssins/run`` (a foreign node or publisher fails
the run, naming it); a node that dies ends the run with its name, exit code and log tail; no
progress for ``stall_timeout`` ends it; SIGINT/SIGTERM stop it (exit 130 / 143).  At the end the
bag is read back: counts, errors, plot, and every node's dropped or refused messages, so that
the final line is ``OK``, ``OK with warnings: ...`` or ``FAILED: ...``.
"""

import contextlib
import json
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..bags import runbag
from ..bags.errors import BagError
from ..bags.writer import check_new_bag_path, holds_bag, is_bag_dir
from ..core import platform
from ..core import scenario as scenario_mod
from ..core import units
from ..nodes import contract as t
from .domain import DomainError, lease_domain, new_run_id
from .supervisor import NodeSpec, Supervisor, console_script, describe_exit, machine_cpu_seconds

SIMULATOR, RECORDER, REPLAY, PLAY = t.SIMULATOR, t.RECORDER, t.REPLAY, t.PLAY
CONSUMER_NODES = (t.CONTROLLER, t.MECHANIZATION, t.MONITOR)
NODES = (SIMULATOR,) + CONSUMER_NODES + (RECORDER,)
START_ORDER = (RECORDER, t.MONITOR, t.MECHANIZATION, t.CONTROLLER, REPLAY, PLAY, SIMULATOR)
PACINGS = ("lockstep", "realtime")


class GraphError(Exception):
    """Bad options (before anything was started)."""


@dataclass
class GraphOptions:
    scenario_file: str = None          # default: the played bag's scenario (play), else required
    record: str = None
    hours: float = None
    storage: str = "mcap"
    domain_id: int = None              # default: an exported ROS_DOMAIN_ID, else a free domain
    imu_rate: float = None
    nav_rate: float = None
    pacing: str = "lockstep"
    real_time_factor: float = 1.0
    play: str = None                   # a recorded run's bag: bag_play replaces the simulator
    play_topics: list = None           # default: nodes.bag_play.DEFAULT_TOPICS
    plot: str = None
    summary: str = None
    log_dir: str = None
    force: bool = False
    executables: dict = None           # node name -> argv prefix (stand-ins, users' nodes); default: console scripts
    extra_nodes: dict = None           # more nodes to supervise: name -> argv (get the run's common parameters)
    node_params: dict = None           # node name -> {parameter: value}, added to the defaults
    progress_every: float = 3.0
    finish_timeout: float = 60.0
    stop_timeout: float = 10.0
    stall_timeout: float = 60.0
    startup_timeout: float = 120.0
    dds_profile: str = "auto"          # "auto" (the environment's FASTRTPS_DEFAULT_PROFILES_FILE if set, else
                                       # "tuned"), "tuned" (FAST_DDS_PROFILE, written to the log dir), "none",
                                       # or the path of a Fast DDS XML file
    replay: str = "auto"               # bag_replay: "auto" (when the scenario has a replay: mapping), "on", "off"
    nodes: tuple = None                # the nodes to start (default: all); pass the producer's 'consumers' to match
    read_counts: bool = False          # count the bag by reading every message (slow for long runs)
    probe_s: float = 1.5               # how long a domain is probed for other nodes
    hook: object = None                # hook(runner_state) once per supervision loop (tests)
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
    run_id: str = ""
    warnings: list = field(default_factory=list)     # dropped / refused messages, by node, topic and reason
    foreign: list = field(default_factory=list)      # foreign nodes / publishers seen
    interrupted: int = None                          # the signal that stopped the launcher
    wall_s: float = 0.0
    run_wall_s: float = 0.0            # the producer's own wall time (its final diagnostics), else
                                       # first /clock seen by the launcher to the producer's exit
    sim_s: float = 0.0
    exit_codes: dict = field(default_factory=dict)
    cpu_s: dict = field(default_factory=dict)         # whole life of each process
    cpu_run_s: dict = field(default_factory=dict)     # first /clock to producer exit (no start-up)
    killed: list = field(default_factory=list)
    sim_wall_s: float = None
    machine_busy: float = None         # busy fraction of all CPUs of the machine during the run (/proc/stat)
    max_stall_s: float = 0.0           # longest wall time without /clock progress during the run
    stalls: list = field(default_factory=list)    # (sim s, wall s, consumers with the oldest ack) > 1 s
    recorder_counts: dict = None       # <bag>.counts.json: messages per topic
    recorder_report: dict = None       # <bag>.counts.json whole: counts, refused messages, foreign sources
    bag_counts: dict = None            # bag metadata (or read, with read_counts)
    errors: dict = None                # from the bag: error_summary
    monitor_summary: dict = None       # error monitor's summary JSON
    diagnostics: dict = None           # last /diagnostics of each node (from the bag)
    plot: Path = None
    bag_error: str = None

    @property
    def imu_rate_msgs(self):
        return self.n_samples / self.run_wall_s if self.run_wall_s > 0 else 0.0

    @property
    def status(self):
        if not self.ok:
            return f"FAILED: {self.failure}"
        if self.warnings:
            return "OK with warnings: " + "; ".join(self.warnings)
        return "OK"

    @property
    def exit_status(self):
        if self.interrupted:
            return 128 + self.interrupted
        return 0 if self.ok else 1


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


def _positive(name, value):
    if value is not None and not (isinstance(value, (int, float)) and value > 0):
        raise GraphError(f"{name} must be > 0, got {value!r}")


#: what the launcher reads back from the bag for the report (errors) and the verdict (drops, warnings)
REPORT_TOPICS = (t.TOPIC_ERROR_POSITION, t.TOPIC_DIAGNOSTICS)


def prepare(opts):
    """Validate options, load the scenario; returns (scenario, scenario file, record, summary, log_dir).

    Nothing is started or written before this returns (but the old bag with ``force``).
    """
    if opts.pacing not in PACINGS:
        raise GraphError(f"--pacing must be one of {list(PACINGS)}, got {opts.pacing!r}")
    allowed = set(NODES + (REPLAY, PLAY))
    producer = PLAY if opts.play else SIMULATOR
    if opts.nodes is not None and not ({producer, RECORDER} <= set(opts.nodes) <= allowed):
        raise GraphError(f"nodes must include {producer} and {RECORDER} and be among {sorted(allowed)}")
    if opts.replay not in ("auto", "on", "off"):
        raise GraphError(f"replay must be auto, on or off, got {opts.replay!r}")
    if opts.dds_profile not in (None, "auto", "tuned", "none") and not Path(opts.dds_profile).is_file():
        raise GraphError(f"--dds-profile {opts.dds_profile!r}: not auto, tuned, none or an existing file")
    if opts.storage not in ("mcap", "sqlite3"):
        raise GraphError(f"--storage must be mcap or sqlite3, got {opts.storage!r}")
    for name in ("stall_timeout", "finish_timeout", "stop_timeout", "startup_timeout", "progress_every",
                 "real_time_factor", "hours", "imu_rate", "nav_rate"):
        _positive("--" + name.replace("_", "-"), getattr(opts, name))
    topics = (opts.node_params or {}).get(RECORDER, {}).get("topics")
    if topics is not None:
        missing = [x for x in REPORT_TOPICS if not isinstance(topics, list) or x not in topics]
        if missing:
            raise GraphError(f"--param bag_recorder.topics must include {missing}: the run's report and its "
                             "checks are read from the bag")
    if not opts.record:
        raise GraphError("--record: the bag to write is required")
    try:
        record = check_new_bag_path(opts.record)
    except BagError as exc:
        raise GraphError(f"--record: {exc}") from None
    text = None
    if opts.play:
        if opts.pacing == "realtime":
            raise GraphError("--play runs bag_play in lockstep; pace a played bag with `ssins bag play --rate`")
        try:
            text = runbag.scenario_text(opts.play)
        except BagError as exc:
            raise GraphError(f"--play: {exc}") from None
    if opts.scenario_file is None and text is None:
        raise GraphError("--scenario is required (or --play BAG, whose scenario is used)")
    scn = scenario_mod.load(opts.scenario_file) if opts.scenario_file else scenario_mod.loads(text)
    changes = {k: float(v) for k, v in (("duration_h", opts.hours), ("imu_rate_hz", opts.imu_rate),
                                         ("nav_rate_hz", opts.nav_rate)) if v is not None}
    if changes:
        scn = scn.with_changes(**changes)
    check_platform_loop(opts, scn)
    if opts.replay == "on" and not scn.replay:
        raise GraphError(f"--replay on: scenario {opts.scenario_file} has no replay: mapping")
    if with_replay(opts, scn):
        from ..bags import replay as replay_bag
        try:
            replay_bag.check(scn.replay)
        except (BagError, scenario_mod.ScenarioError) as exc:
            raise GraphError(f"the scenario's raw-data replay: {exc}") from None
    if record.exists():
        if not opts.force:
            raise GraphError(f"--record {str(record)!r} exists already (use --force to replace it)")
        if not is_bag_dir(record):
            raise GraphError(f"--record {str(record)!r} exists and is not a bag; not removing it")
        shutil.rmtree(record)
    record.parent.mkdir(parents=True, exist_ok=True)
    runbag.counts_path(record).unlink(missing_ok=True)
    summary = Path(opts.summary) if opts.summary else runbag.summary_path(record)
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.unlink(missing_ok=True)
    log_dir = Path(opts.log_dir) if opts.log_dir else runbag.logs_dir(record)
    log_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = opts.scenario_file
    if scenario_file is None:                    # the played bag's scenario, for the nodes
        scenario_file = log_dir / "scenario.yaml"
        scenario_file.write_text(text)
    return scn, str(Path(scenario_file).resolve()), record, summary, log_dir


def check_platform_loop(opts, scn):
    """A ``platform:`` scenario with ``--param sensor_simulator.command_delay_samples=N``: the loop with that
    command delay must have its margins (platform.check_loop), as the simulator checks at its start."""
    delay = (opts.node_params or {}).get(SIMULATOR, {}).get("command_delay_samples")
    if scn.platform is None or not delay:
        return
    try:
        platform.check_loop(scn.platform, int(delay) / scn.imu_rate)
    except (platform.PlatformError, TypeError, ValueError) as exc:
        raise GraphError(f"--param {SIMULATOR}.command_delay_samples={delay}: {exc}") from None


def with_replay(opts, scn):
    """Whether the graph runs bag_replay (the raw-data replay of Sect. 5.2) for scenario ``scn``."""
    return not opts.play and (opts.replay == "on" or (opts.replay == "auto" and bool(scn.replay)))


def node_specs(opts, scenario_file, record, summary, run_id, replay=False):
    common = {"scenario_file": scenario_file, "run_id": run_id}
    for key, value in (("duration_h", opts.hours), ("imu_rate_hz", opts.imu_rate), ("nav_rate_hz", opts.nav_rate)):
        if value is not None:
            common[key] = float(value)
    wanted = list(opts.nodes or ((PLAY, t.MECHANIZATION, t.MONITOR, RECORDER) if opts.play else NODES))
    if replay:
        wanted.append(REPLAY)
    producer = PLAY if opts.play else SIMULATOR
    consumers = [n for n in wanted if n in CONSUMER_NODES + (RECORDER,)]
    params = {
        SIMULATOR: dict(common, use_sim_time=False, pacing=opts.pacing, real_time_factor=float(opts.real_time_factor),
                        consumers=consumers, use_replay=bool(replay), start_handshake=True),
        t.CONTROLLER: dict(common, use_sim_time=True),
        t.MECHANIZATION: dict(common, use_sim_time=True),
        t.MONITOR: dict(common, use_sim_time=True, summary_file=str(summary.resolve())),
        RECORDER: {"output": str(record.resolve()), "storage": opts.storage, "use_sim_time": True,
                   "run_id": run_id},
        REPLAY: dict(common, wait_for_subscribers=[RECORDER] if RECORDER in wanted else [""]),
        PLAY: {"bag": str(Path(opts.play).resolve()) if opts.play else "", "pacing": "lockstep",
               "consumers": consumers, "run_id": run_id, "use_sim_time": False},
    }
    if opts.play_topics:
        params[PLAY]["topics"] = list(opts.play_topics)
    if producer == PLAY and t.CONTROLLER in wanted:
        raise GraphError("--play: the recorded run's gimbal commands are in the bag; gimbal_controller "
                         "has no simulator to drive")
    for name, extra in (opts.node_params or {}).items():
        if name not in params:
            raise GraphError(f"node parameters for unknown node {name!r}; nodes: {sorted(params)}")
        params[name].update(extra)
    exes = opts.executables or {}
    for name, argv in list(exes.items()) + list((opts.extra_nodes or {}).items()):
        if not argv or shutil.which(str(argv[0])) is None:
            raise GraphError(f"node '{name}': command {' '.join(map(str, argv or ['(empty)']))!r} not found")
    specs = [NodeSpec(name, node_argv(exes.get(name) or console_script(name), params[name]))
             for name in START_ORDER if name in wanted]
    extra = [NodeSpec(name, node_argv(argv, dict(common, use_sim_time=True)))
             for name, argv in (opts.extra_nodes or {}).items()]
    return extra + specs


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
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(dds_profile).resolve())
    return env


class Watch:
    """The launcher's own node (own rclpy context): /clock progress, the acks (who holds a stall) and
    the run's roster (foreign nodes and publishers on the run's topics)."""

    def __init__(self, domain, run_id):
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Header

        from ..nodes.runtime import RunRoster, Spinner
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("ssins_graph", context=self.ctx)
        self.sim_s = None
        # best effort: the launcher never holds the graph back
        self.node.create_subscription(Clock, t.TOPIC_CLOCK, self._clock,
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.acks = {}          # consumer -> last acked stamp (s), for naming who holds a stall
        self.node.create_subscription(Header, t.TOPIC_ACK, self._ack,
                                      QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.foreign = []
        watch = sorted(t.PUBLISHERS) + [t.TOPIC_ACK]
        self.roster = RunRoster(self.node, run_id, watch=watch, on_foreign=self.foreign.append, period_s=0.5)
        self.roster.announce()
        self.spinner = Spinner(self.node)

    def _clock(self, msg):
        s = msg.clock.sec + msg.clock.nanosec * 1e-9
        if self.sim_s is None or s > self.sim_s:
            self.sim_s = s

    def _ack(self, msg):
        s = msg.stamp.sec + msg.stamp.nanosec * 1e-9
        if s > self.acks.get(msg.frame_id, -1.0):
            self.acks[msg.frame_id] = s

    def laggers(self):
        """The consumers whose last ack is the oldest."""
        if not self.acks:
            return []
        low = min(self.acks.values())
        return sorted(n for n, s in self.acks.items() if s <= low + 1e-9)

    def spin(self, timeout):
        """Sleep, then take everything queued (one wake-up per supervision loop, not per message)."""
        time.sleep(timeout)
        self.spinner.drain()
        self.spinner.executor.spin_once(timeout_sec=0)      # the roster's timer

    def close(self):
        try:
            self.spinner.shutdown()
            self.node.destroy_node()
            self.rclpy.shutdown(context=self.ctx)
            self.ctx.destroy()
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
    if not isinstance(data, dict) or not data.get("finished", True):
        return None
    return data


class _State:
    """What a hook sees: the supervisor, sim time, phase, the run id and domain."""

    def __init__(self, sup, run_id, domain):
        self.sup, self.sim_s, self.phase, self.run_id, self.domain = sup, 0.0, "run", run_id, domain


def stopped_cleanly(p):
    """Exit 0, or the status of a signal we sent it (130 / 143 / killed by it)."""
    return p.returncode == 0 or (p.returncode is not None and p.signalled and
                                 p.returncode in {128 + s for s in p.signalled} | {-s for s in p.signalled})


def run_graph(opts, out=None):
    """Run the graph; returns a :class:`GraphResult` (``ok`` False with ``failure`` on any failure).

    Raises :class:`GraphError` / ScenarioError for bad options before starting anything.
    """
    out = out or sys.stdout

    def say(text):
        if not opts.quiet:
            out.write(text + "\n")
            out.flush()

    scn, scenario_file, record, summary_path, log_dir = prepare(opts)
    with _stop_signals() as interrupted:        # from here on, also during the domain probe
        try:
            lease = lease_domain(opts.domain_id, probe_s=opts.probe_s)
        except DomainError as exc:
            raise GraphError(str(exc)) from None
        try:
            if interrupted:
                return _interrupted_before_start(scn, record, summary_path, log_dir, lease.domain, interrupted[0])
            return _run(opts, scn, scenario_file, record, summary_path, log_dir, lease.domain, say, interrupted)
        finally:
            lease.release()


def _new_result(scn, record, summary_path, log_dir, domain, **kw):
    """A run's result before anything is known of it (``ok`` False until the run says otherwise)."""
    return GraphResult(ok=False, failure=None, scenario=scn, n_samples=int(round(scn.n_nav * scn.samples_per_nav)),
                       n_nav=scn.n_nav, domain_id=domain, record=record, summary_path=summary_path,
                       log_dir=log_dir, **kw)


def _interrupted_before_start(scn, record, summary_path, log_dir, domain, signum):
    res = _new_result(scn, record, summary_path, log_dir, domain, interrupted=signum, bag_error="none recorded",
                      failure=f"interrupted ({signal.Signals(signum).name}) before the nodes started")
    _write_summary(res)
    return res


@contextlib.contextmanager
def _stop_signals():
    """SIGINT/SIGTERM append to the yielded list instead of ending the launcher (main thread only)."""
    interrupted = []
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            old_handlers[s] = signal.signal(s, lambda signum, _f: interrupted.append(signum))
    try:
        yield interrupted
    finally:
        for s, h in old_handlers.items():
            signal.signal(s, h)


def _run(opts, scn, scenario_file, record, summary_path, log_dir, domain, say, interrupted):
    run_id = new_run_id(scn.raw)
    res = _new_result(scn, record, summary_path, log_dir, domain, run_id=run_id)
    replay = with_replay(opts, scn)
    producer = PLAY if opts.play else SIMULATOR
    dur_h = scn.duration / units.HOUR
    say(f"ssins graph: scenario {scn.name!r}, {dur_h:g} h, IMU {scn.imu_rate:g} Hz ({res.n_samples} samples), "
        f"nav {scn.nav_rate:g} Hz; " + (f"playing {opts.play}" if opts.play else f"pacing {opts.pacing}")
        + f"{'; raw-data replay (bag_replay)' if replay else ''}; ROS_DOMAIN_ID={domain} (free), run {run_id}; "
        f"recording {record} ({opts.storage}); logs {log_dir}")
    sup = Supervisor(node_specs(opts, scenario_file, record, summary_path, run_id, replay),
                     graph_env(domain, opts.dds_profile, log_dir), log_dir)
    t0 = time.monotonic()
    t0_wall = time.time()
    watch = None
    state = _State(sup, run_id, domain)
    t_sim_done = None
    cpu_done = machine_done = None
    cpu_hist = []
    try:
        sup.start()
        watch = Watch(domain, run_id)
        failure = None
        early = {}
        t_first_clock = None
        stall_laggers = None
        last_sim, t_last_change = 0.0, t0
        t_last_line, sim_last_line = t0, 0.0
        while True:
            watch.spin(0.1)
            now = time.monotonic()
            for p in sup.poll():
                if p.name == producer and p.returncode == 0:
                    state.phase, t_sim_done = "finish", now
                    cpu_done = {n: q.cpu_s for n, q in sup.procs.items()}
                    machine_done = machine_cpu_seconds()
                elif p.returncode != 0:
                    why = sup.last_error(p.name)
                    failure = failure or f"node '{p.name}' died ({describe_exit(p.returncode)})" + \
                        (f": {why}" if why else "")
                    if why and why.startswith(t.FOREIGN_FAILURE):     # seen by the node before our roster
                        res.foreign.append(why[len(t.FOREIGN_FAILURE):].split("; stopping")[0])
                elif state.phase == "run" and p.name != REPLAY:      # bag_replay ends after the last sample
                    early[p.name] = now
            if watch.foreign:
                res.foreign = list(dict.fromkeys(res.foreign + watch.foreign))
                failure = failure or f"{t.FOREIGN_FAILURE}{watch.foreign[0]}"
            if state.phase == "run":
                cpu_hist.append((now, {n: q.cpu_s for n, q in sup.procs.items()}, machine_cpu_seconds()))
            if watch.sim_s is not None and watch.sim_s != last_sim:
                if t_first_clock is not None:
                    res.max_stall_s = max(res.max_stall_s, now - t_last_change)
                    if now - t_last_change > 1.0:
                        res.stalls.append((last_sim, round(now - t_last_change, 2), stall_laggers))
                stall_laggers = None
                if t_first_clock is None:
                    t_first_clock = now
                last_sim, t_last_change = watch.sim_s, now
            state.sim_s = last_sim
            if t_first_clock is not None and stall_laggers is None and now - t_last_change > 0.5:
                stall_laggers = watch.laggers()
            if opts.hook is not None:
                opts.hook(state)
            if interrupted:
                res.interrupted = interrupted[0]
                failure = failure or f"interrupted ({signal.Signals(interrupted[0]).name})"
            if failure:
                break
            if state.phase == "run":
                for name, te in early.items():
                    if now - te > 3.0:
                        failure = f"node '{name}' exited (exit code 0) before the end of the run"
                if failure:
                    break
                if t_first_clock is None and now - t0 > opts.startup_timeout:
                    failure = f"no /clock from {producer} within {opts.startup_timeout:g} s of starting"
                elif t_first_clock is not None and now - t_last_change > opts.stall_timeout:
                    failure = (f"stalled: sim time stuck at {last_sim:.1f} s for {opts.stall_timeout:g} s "
                               f"(consumers with the oldest ack: {stall_laggers or '?'})")
                if failure:
                    break
                if now - t_last_line >= opts.progress_every:
                    rate = (last_sim - sim_last_line) * scn.imu_rate / (now - t_last_line)
                    say(f"  sim {last_sim / units.HOUR:.3f} h / {dur_h:g} h, {rate / 1000:.1f}k IMU msg/s, "
                        f"real-time factor {(last_sim - sim_last_line) / (now - t_last_line):.1f}x")
                    t_last_line, sim_last_line = now, last_sim
            else:
                em = sup.procs.get(t.MONITOR)
                res.monitor_summary = summary_ready(summary_path, t0_wall)
                if res.monitor_summary is not None or em is None or em.returncode is not None:
                    break
                if now - t_sim_done > opts.finish_timeout:
                    failure = f"error_monitor wrote no final summary within {opts.finish_timeout:g} s"
                    break
        res.failure = failure
        res.sim_s = last_sim if state.phase == "run" else scn.duration
        if t_sim_done is not None:
            res.run_wall_s = t_sim_done - (t_first_clock if t_first_clock is not None else t0)
        if failure:
            for p in sup.procs.values():
                if p.returncode not in (None, 0) and not stopped_cleanly(p):
                    tail = sup.tail(p.name)
                    if tail:
                        say(f"  --- last lines of {p.log_path} ---\n" + "\n".join("  " + x for x in tail.splitlines()))
            res.killed += sup.stop([n for n in (REPLAY, producer) if n in sup.procs], timeout=opts.stop_timeout)
        if not failure and REPLAY in sup.procs:         # bag_replay ends by itself after the last sample
            deadline = time.monotonic() + opts.stop_timeout
            while sup.procs[REPLAY].returncode is None and time.monotonic() < deadline:
                sup.poll()
                time.sleep(0.05)
        others = [n for n in sup.procs if n not in (producer, RECORDER)]
        res.killed += sup.stop(others, timeout=opts.stop_timeout)
        res.killed += sup.stop([RECORDER], timeout=opts.stop_timeout)
    finally:
        if sup.procs:
            res.killed += sup.stop(timeout=opts.stop_timeout)      # whatever is left (exceptions)
        if watch is not None:
            watch.close()
    res.wall_s = time.monotonic() - t0
    res.exit_codes = {n: p.returncode for n, p in sup.procs.items()}
    res.cpu_s = {n: p.cpu_s for n, p in sup.procs.items()}
    if res.monitor_summary is None:
        res.monitor_summary = summary_ready(summary_path, t0_wall)
    rec = sup.procs[RECORDER]
    if not stopped_cleanly(rec):
        res.bag_error = f"bag_recorder ended with {describe_exit(rec.returncode)}"
        res.failure = res.failure or res.bag_error
    if res.interrupted and not (record.is_dir() and holds_bag(record)):
        res.bag_error = "none recorded: the run was interrupted before bag_recorder opened the bag"
    else:
        _read_back(opts, res)
    _timing(res, t_sim_done, cpu_done, machine_done, cpu_hist)
    res.ok = res.failure is None
    _write_summary(res)
    return res


def _timing(res, t_sim_done, cpu_done, machine_done, cpu_hist):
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


#: counters in the nodes' final diagnostics that mean a message was not used as published
_WARN_COUNTERS = {"samples_filled": "samples filled (gap in the stamps)", "attitude_missing": "attitudes missing",
                  "samples_missing": "samples missed", "commands_missing": "gimbal commands missing",
                  "replay_missing": "replay samples missing", "acks_refused": "acks refused",
                  "acks_from_unknown_nodes": "acks from unknown nodes", "unmatched_nav_fixes": "unmatched fixes",
                  "deadline_misses": "realtime deadline misses"}


def run_warnings(diagnostics, refused):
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


def _read_back(opts, res):
    """Counts, errors and the nodes' final diagnostics from the bag (the proof that it is readable)."""
    try:
        res.recorder_report = json.loads(runbag.counts_path(res.record).read_text())
        res.recorder_counts = res.recorder_report["counts"]
    except (OSError, ValueError, KeyError, TypeError):
        res.recorder_report = res.recorder_counts = None
    try:
        res.bag_counts = (runbag.topic_counts if opts.read_counts else runbag.metadata_counts)(res.record)
        res.diagnostics = runbag.last_diagnostics(res.record)
        producer = res.diagnostics.get("ssins: sensor simulator") or res.diagnostics.get("ssins: bag play") or {}
        try:
            if int(producer.get("samples_published", producer.get("imu_samples_played", -1))) == res.n_samples:
                res.sim_wall_s = float(producer["wall_time_s"])
        except (KeyError, ValueError):
            pass
        series = runbag.error_series(res.record)
        res.errors = runbag.error_summary(series)
        if opts.plot:
            from ..plots import plot_error_series
            res.plot = Path(plot_error_series(opts.plot, series, title=f"{res.scenario.name}: node graph, "
                                              f"{res.scenario.duration / units.HOUR:g} h"))
    except BagError as exc:
        res.bag_error = str(exc)
        res.failure = res.failure or f"bag not readable: {exc}"
    report = res.recorder_report or {}
    res.warnings = run_warnings(res.diagnostics, report.get("rejected"))
    foreign = list(report.get("foreign") or [])
    if foreign:
        res.foreign = res.foreign or foreign
        res.failure = res.failure or f"the recorder saw a foreign data source: {foreign[0]}"


def _write_summary(res):
    """The error monitor's summary JSON plus a ``graph`` section (run figures, counts, bag errors)."""
    data = dict(res.monitor_summary or {})
    data["graph"] = graph_section(res)
    tmp = res.summary_path.with_name(res.summary_path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True, default=str) + "\n")
    tmp.replace(res.summary_path)


def graph_section(res):
    return {"ok": res.ok, "status": res.status, "failure": res.failure, "warnings": res.warnings,
            "foreign": res.foreign, "run_id": res.run_id, "scenario": res.scenario.name,
            "duration_h": res.scenario.duration / units.HOUR, "imu_rate_hz": res.scenario.imu_rate,
            "nav_rate_hz": res.scenario.nav_rate, "n_samples": res.n_samples, "n_nav": res.n_nav,
            "wall_s": res.wall_s, "run_wall_s": res.run_wall_s, "imu_msgs_per_s": res.imu_rate_msgs,
            "real_time_factor": res.scenario.duration / res.run_wall_s if res.run_wall_s > 0 else None,
            "max_stall_s": res.max_stall_s, "stalls": res.stalls, "machine_busy": res.machine_busy,
            "exit_codes": res.exit_codes, "cpu_s": res.cpu_s, "cpu_run_s": res.cpu_run_s, "bag": str(res.record),
            "bag_counts": res.bag_counts, "recorder": res.recorder_report,
            "errors_from_bag": res.errors, "plot": str(res.plot) if res.plot else None,
            "bag_error": res.bag_error, "domain_id": res.domain_id}


def format_report(res):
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
