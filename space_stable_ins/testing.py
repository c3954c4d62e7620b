"""Test helpers for users' ROS nodes against the simulated INS (the pytest plugin's building blocks).

:class:`NodeProcess` (a node started as a process), :func:`spin_until`, :func:`run_graph` (the
``ssins_graph`` fixture: the graph with any node replaced by a user's command, its bag read back
as numpy arrays), :class:`BagData` (the ``ssins_bag`` fixture) and assertion helpers whose
messages say what to look at.  No rclpy import at module level.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

ROS_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
           "PYTHONUNBUFFERED": "1", "RCUTILS_LOGGING_BUFFERED_STREAM": "0", "RCUTILS_COLORIZED_OUTPUT": "0"}


class GraphTestError(AssertionError):
    """A graph run for a test failed; the message is one line naming the node (then its log tail)."""


def executable(name):
    """Path of a console script of the running interpreter's environment (falls back to PATH)."""
    candidate = Path(sys.executable).parent / name
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"node executable {name!r} not found next to {sys.executable} or on PATH")
    return found


def format_param(value):
    """A Python value as the text of ``-p name:=value``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_param(v) for v in value) + "]"
    return str(value)


class NodeProcess:
    """A node started as a subprocess (console script name or argv list); output goes to ``log_path``."""

    def __init__(self, command, args, env, log_path):
        argv = [executable(command)] if isinstance(command, str) else list(command)
        self.executable = command if isinstance(command, str) else " ".join(command)
        self.args = list(args)
        self.log_path = Path(log_path)
        self._log_fh = open(self.log_path, "wb")
        self.proc = subprocess.Popen(argv + self.args, env=env, stdout=self._log_fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def __repr__(self):
        return f"<NodeProcess {self.executable} pid {self.proc.pid} rc {self.proc.returncode}>"

    @property
    def returncode(self):
        return self.proc.poll()

    def alive(self):
        return self.proc.poll() is None

    def log(self):
        if not self._log_fh.closed:
            self._log_fh.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def describe(self):
        return f"--- {self.executable} (rc {self.proc.poll()}) log:\n{self.log()}"

    def wait(self, timeout):
        """Wait for the exit; returns the exit status (raises subprocess.TimeoutExpired)."""
        return self.proc.wait(timeout=timeout)

    def stop(self, timeout=10.0):
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit status (130 after a clean SIGINT)."""
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        self._log_fh.close()
        return self.proc.poll()


def node_args(params=None, remaps=None, params_file=None, name=None, extra_args=()):
    args = ["--ros-args"]
    if name:
        args += ["-r", f"__node:={name}"]
    if params_file:
        args += ["--params-file", str(params_file)]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={format_param(value)}"]
    for src, dst in (remaps or {}).items():
        args += ["-r", f"{src}:={dst}"]
    return args + list(extra_args)


def spin_until(spinner, predicate, timeout, procs=(), step=0.05):
    """Spin (a runtime.Spinner or an rclpy executor) until ``predicate()``; True if it came true.

    Raises :class:`GraphTestError` right away if one of ``procs`` exits meanwhile (unless the
    predicate became true).
    """
    deadline = time.monotonic() + timeout
    wait = getattr(spinner, "wait", None) or (lambda t: spinner.spin_once(timeout_sec=t))
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        for proc in procs:
            if not proc.alive():
                if predicate():
                    return True
                raise GraphTestError(f"{proc.executable} exited early\n{proc.describe()}")
        wait(step)


# --------------------------------------------------------------------------- bags as arrays

@dataclass
class TopicData:
    """One topic of a bag: ``t`` header stamps (s), ``fields`` {dotted name: float64 array}."""
    topic: str
    msgtype: str
    t: np.ndarray
    fields: dict

    def __getitem__(self, name):
        return self.fields[name]

    def __len__(self):
        return len(self.t)


class BagData:
    """A bag (graph or batch) as numpy arrays: ``bag.topics`` {topic: (type, count)},
    ``bag.topic(name)`` -> :class:`TopicData` (every numeric field), ``bag.scenario``."""

    def __init__(self, path):
        from .bags import reader
        self.path = Path(path)
        self._reader = reader
        info, self.custom_data = reader.bag_info(self.path)
        self.topics = {t: (i.msgtype, i.count) for t, i in info.items()}

    def topic(self, name, fields=None):
        from .bags import cdr
        from .bags.errors import TopicNotFoundError
        from .bags.typestore import get_typestore
        if name not in self.topics:
            raise TopicNotFoundError(f"{self.path}: no topic {name}; it has {sorted(self.topics)}")
        msgtype = self.topics[name][0]
        numeric = cdr.numeric_fields(get_typestore(), msgtype)
        wanted = [f for f in (fields or numeric) if not f.startswith("header.stamp")]
        s = self._reader.read_series(self.path, name, wanted)
        return TopicData(name, msgtype, s.t_ns * 1e-9, s.values)

    @property
    def scenario(self):
        from .bags import runbag
        from .core import scenario as scenario_mod
        return scenario_mod.loads(runbag.scenario_text(self.path))


# --------------------------------------------------------------------------- graph runs

@dataclass
class GraphRun:
    """What ``ssins_graph`` returns: the run (``result``: graph.runner.GraphResult), its bag and
    counts, the summary, the stored scenario and the nav / truth / error time series."""
    result: object
    bag: Path
    counts: dict
    summary: dict
    scenario: object
    nav: TopicData = None          # /ssins/nav/fix: latitude, longitude (deg), altitude (m)
    truth: TopicData = None        # /ssins/truth/fix
    errors: TopicData = None       # /ssins/error/position: vector.x north, vector.y east, vector.z up (m)
    logs: dict = field(default_factory=dict)


def scenario_file(scenario, directory):
    """A scenario given as a path, a shipped scenario's name ("default") or a dict of overrides on the
    default scenario -> the path of a YAML file."""
    from .resources import config_path
    if isinstance(scenario, dict):
        from .core import scenario as scenario_mod
        raw = scenario_mod.load(config_path("default.yaml")).raw
        raw = _merge(raw, scenario)
        path = Path(directory) / "scenario.yaml"
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
        return str(path)
    if isinstance(scenario, (str, os.PathLike)) and Path(scenario).exists():
        return str(scenario)
    shipped = config_path(f"{scenario}.yaml")
    if shipped.exists():
        return str(shipped)
    raise FileNotFoundError(f"scenario {scenario!r}: not a file and not a shipped scenario (config/*.yaml)")


def _merge(base, over):
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def run_graph(directory, scenario="default", hours=None, pacing="lockstep", replace=None, extra_nodes=None,
              params=None, storage="mcap", quiet=True, **options):
    """Run the graph for a test; raises :class:`GraphTestError` (one line naming the node, then its log
    tail) when it fails.  ``replace``: {node: argv of the user's command}; ``extra_nodes``:
    {name: argv}, started and stopped with the consumers; ``params``: {node: {parameter: value}}."""
    from .bags import runbag
    from .graph.runner import GraphError, GraphOptions, run_graph as _run
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    record = directory / "run"
    opts = GraphOptions(scenario_file=scenario_file(scenario, directory), record=str(record), hours=hours,
                        pacing=pacing, storage=storage, executables=dict(replace or {}),
                        extra_nodes=dict(extra_nodes or {}), node_params=params, quiet=quiet,
                        log_dir=str(runbag.logs_dir(record)), **options)
    try:
        res = _run(opts)
    except GraphError as exc:
        raise GraphTestError(f"graph run not started: {exc}") from None
    logs = {p.name: p for p in sorted(runbag.logs_dir(record).glob("*.log"))}
    if not res.ok:
        raise GraphTestError(_failure_line(res, replace or {}, extra_nodes or {}, logs))
    run = GraphRun(result=res, bag=res.record, counts=res.bag_counts or {},
                   summary=dict(res.monitor_summary or {}), scenario=res.scenario, logs=logs)
    bag = BagData(res.record)
    for attr, topic in (("nav", "/ssins/nav/fix"), ("truth", "/ssins/truth/fix"), ("errors", "/ssins/error/position")):
        if topic in bag.topics:
            setattr(run, attr, bag.topic(topic, ["latitude", "longitude", "altitude"] if "fix" in topic
                                         else ["vector.x", "vector.y", "vector.z"]))
    return run


def _failure_line(res, replace, extra, logs, tail=12):
    """'graph run failed: <why>; node <name> (<command>) exit <code>' + the tail of that node's log."""
    suspects = [n for n in list(replace) + list(extra) if n in res.exit_codes]
    bad = [n for n, c in res.exit_codes.items() if c not in (0, 130, 143, None)]
    named = [n for n in suspects if n in bad or n in (res.failure or "")] or suspects or bad
    parts = [f"graph run failed: {res.failure}"]
    for n in named[:1]:
        command = " ".join((replace.get(n) or extra.get(n) or [n]))
        parts.append(f"node '{n}' ({command}) exit code {res.exit_codes.get(n)}")
    text = "; ".join(parts)
    for n in named[:1]:
        path = logs.get(f"{n}.log")
        if path is not None:
            lines = path.read_text(errors="replace").rstrip().splitlines()[-tail:]
            text += f"\n--- last lines of {path} ---\n" + "\n".join(lines)
    return text


def _positions(x):
    """(t s, lat rad, lon rad, h m) from a GraphRun, a TopicData of fixes or a core BatchResult."""
    if isinstance(x, GraphRun):
        x = x.nav
    if isinstance(x, TopicData):
        return x.t, np.radians(x["latitude"]), np.radians(x["longitude"]), x["altitude"]
    if hasattr(x, "nav_llh") and hasattr(x, "t"):           # core.batch.BatchResult
        return x.t, x.nav_llh[:, 0], x.nav_llh[:, 1], x.nav_llh[:, 2]
    raise TypeError(f"cannot compare positions of {type(x).__name__}")


def assert_nav_matches(result, reference, tol_nmi):
    """The navigation fixes of ``result`` equal ``reference``'s (a GraphRun, fixes or a BatchResult)
    within ``tol_nmi`` at every common time; the message names the first time beyond the tolerance and
    the size and time of the largest difference."""
    from .core import units
    from .core.batch import position_errors_m
    ta, La, la, ha = _positions(result)
    tb, Lb, lb, hb = _positions(reference)
    common, i, j = np.intersect1d(np.round(ta, 6), np.round(tb, 6), return_indices=True)
    if not len(common):
        raise AssertionError(f"no common time stamps: result {ta[:1]}..{ta[-1:]} s, reference "
                             f"{tb[:1]}..{tb[-1:]} s")
    north, east, _ = position_errors_m((La[i], la[i], ha[i]), (Lb[j], lb[j], hb[j]))
    d = units.to_nmile(np.hypot(north, east))
    worst = int(np.argmax(d))
    if d[worst] > tol_nmi:
        first = int(np.flatnonzero(d > tol_nmi)[0])
        raise AssertionError(
            f"navigation differs from the reference by more than {tol_nmi:g} nmile: first at t = "
            f"{common[first]:.3f} s ({d[first]:.3g} nmile), largest {d[worst]:.3g} nmile at t = "
            f"{common[worst]:.3f} s (north {north[worst]:.4g} m, east {east[worst]:.4g} m) over {len(common)} fixes")
    return float(d[worst])


# --------------------------------------------------------------------------- fuzzing

FUZZ_KINDS = ("random", "nan", "stamp", "frame", "oversized")


def malformed(msg_cls, kind, rng, dt=0.005, k_now=100, frame="stable_element", names=("mechanization",)):
    """One malformed message of ``msg_cls`` (Imu, Vector3Stamped, NavSatFix or std_msgs/Header).

    ``kind``: random fields (frame_id and stamp included), a NaN/inf value on a plausible stamp,
    a bad stamp (0, off the grid, a duplicate, far ahead), a wrong frame_id on a grid stamp, or
    an oversized frame_id (64 kB).
    """
    m = msg_cls()
    header = m if msg_cls.__name__ == "Header" else m.header
    k = int(rng.integers(0, max(k_now, 1)))
    t = (k + 1) * dt
    if kind == "random":
        t = float(rng.uniform(-1e3, 1e6))
        header.frame_id = "".join(chr(c) for c in rng.integers(32, 127, int(rng.integers(0, 40))))
    elif kind == "stamp":           # zero, off the grid, long past, far ahead
        t = float(rng.choice([0.0, (k + 1.5) * dt, max(k_now - 400, 1) * dt, (k_now + 10_000) * dt, 1e9]))
        header.frame_id = frame
    elif kind == "frame":
        header.frame_id = str(rng.choice(["", "base_link", "map", frame.upper(), frame + " "]))
    elif kind == "oversized":
        header.frame_id = "x" * 65536
    else:
        header.frame_id = frame
    if msg_cls.__name__ == "Header":
        header.frame_id = str(rng.choice(list(names) + ["intruder"])) if kind != "oversized" else header.frame_id
    sec = int(np.floor(t))
    header.stamp.sec = int(np.clip(sec, -2**31, 2**31 - 1))
    header.stamp.nanosec = int(np.clip(round((t - sec) * 1e9), 0, 999_999_999))
    values = [float(v) for v in rng.normal(0.0, 10.0 ** rng.uniform(-3, 6), 6)]
    bad = float(rng.choice([np.nan, np.inf, -np.inf]))
    name = msg_cls.__name__
    if name == "Imu":
        (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z, m.linear_acceleration.x,
         m.linear_acceleration.y, m.linear_acceleration.z) = values
        if kind == "nan":
            m.angular_velocity.x = bad
    elif name == "Vector3Stamped":
        m.vector.x, m.vector.y, m.vector.z = values[:3]
        if kind == "nan":
            m.vector.y = bad
    elif name == "NavSatFix":
        m.latitude, m.longitude, m.altitude = values[:3]
        if kind == "nan":
            m.altitude = bad
    return m


def fuzz_graph(directory, env, n_per_topic=500, hours=0.003, seed=0, timeout_s=300.0):
    """Malformed messages into every node of a lockstep graph while it runs (no run id: the nodes
    started by hand, as a user would), then its navigation against the batch engine.

    Returns a dict: the messages sent per topic and kind, the nodes' exit codes (stopped with
    SIGINT: 130 means alive to the end), what each node dropped by reason (its final
    diagnostics), and ``max_nav_diff_nmi`` (graph fixes vs ``core.batch.run``)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, NavSatFix
    from std_msgs.msg import Header

    from .core import batch, units
    from .core import scenario as scenario_mod
    from .nodes import contract as tc
    from .nodes.runtime import Spinner
    from .resources import config_path

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    scn = scenario_mod.load(config_path("default.yaml")).with_changes(duration_h=hours, output_interval_s=0.1)
    scn_file = directory / "scenario.yaml"
    scn_file.write_text(yaml.safe_dump(scn.raw, sort_keys=False))
    n_samples = scn.n_nav * scn.samples_per_nav
    common = {"scenario_file": str(scn_file)}
    consumers = ["gimbal_controller", "mechanization", "error_monitor"]
    rng = np.random.default_rng(seed)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]), signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("fuzzer", context=ctx)
    fixes, diags, clock = [], [], [0.0]
    node.create_subscription(NavSatFix, tc.TOPIC_NAV_FIX, fixes.append, tc.DATA_QOS)
    node.create_subscription(Clock, tc.TOPIC_CLOCK,
                             lambda m: clock.__setitem__(0, m.clock.sec + m.clock.nanosec * 1e-9), tc.DATA_QOS)
    node.create_subscription(DiagnosticArray, tc.TOPIC_DIAGNOSTICS, diags.append, tc.DATA_QOS)
    targets = {tc.TOPIC_IMU: Imu, tc.TOPIC_GIMBAL_ANGLES: Vector3Stamped, tc.TOPIC_GIMBAL_COMMAND: Vector3Stamped,
               tc.TOPIC_NAV_FIX: NavSatFix, tc.TOPIC_TRUTH_FIX: NavSatFix, tc.TOPIC_ACK: Header}
    pubs = {topic: node.create_publisher(cls, topic, tc.DATA_QOS) for topic, cls in targets.items()}
    spinner = Spinner(node)
    procs = {}
    try:
        for name in consumers:
            procs[name] = NodeProcess(name, node_args(common), env, directory / f"{name}.log")
        spin_until(spinner, lambda: all(node.count_publishers(tc.TOPIC_ACK) >= len(consumers) for _ in [0]), 30.0,
                   procs.values())
        procs["sensor_simulator"] = NodeProcess("sensor_simulator", node_args(dict(
            common, pacing="lockstep", consumers=consumers, start_timeout_s=60.0)), env,
            directory / "sensor_simulator.log")
        sent = {topic: dict.fromkeys(FUZZ_KINDS, 0) for topic in targets}
        total = n_per_topic * len(targets)
        t0 = time.monotonic()
        i = 0
        while procs["sensor_simulator"].alive() and time.monotonic() - t0 < timeout_s:
            spinner.wait(0.002)
            if clock[0] < 2.5:                # the run's progress comes from /clock (only the simulator's)
                continue
            for _ in range(20):
                if i >= total:
                    break
                topic = list(targets)[i % len(targets)]
                kind = FUZZ_KINDS[(i // len(targets)) % len(FUZZ_KINDS)]
                k_now = int(round(clock[0] * scn.imu_rate))
                pubs[topic].publish(malformed(targets[topic], kind, rng, 1.0 / scn.imu_rate, k_now,
                                              names=consumers + ["bag_recorder"]))
                sent[topic][kind] += 1
                i += 1
        spin_until(spinner, lambda: len(fixes) >= scn.n_nav, 30.0)
        sim_rc = procs["sensor_simulator"].wait(60.0)
    finally:
        codes = {n: p.stop() for n, p in procs.items()}
        spin_until(spinner, lambda: False, 1.0)          # their final diagnostics (published on SIGINT)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()
    codes["sensor_simulator"] = sim_rc
    dropped = {}
    for arr in diags:
        for st in arr.status:
            vals = {kv.key: kv.value for kv in st.values}
            dropped[st.name] = {k[len("dropped "):]: int(v) for k, v in vals.items() if k.startswith("dropped ")}
    # our subscription also sees the fuzzer's own fixes: keep what is on a navigation step end
    dt, spn = 1.0 / scn.imu_rate, scn.samples_per_nav
    ours = []
    for f in fixes:
        t = f.header.stamp.sec + f.header.stamp.nanosec * 1e-9
        k = int(round(t / dt)) - 1
        near = abs(f.latitude - scn.trajectory.L0 / units.DEG) < 0.1 and \
            abs(f.longitude - scn.trajectory.lam0 / units.DEG) < 0.1       # the fuzzer's fixes are random
        if (f.header.frame_id == "stable_element" and abs(t - (k + 1) * dt) < 1e-6 and (k + 1) % spn == 0
                and 0 <= k < n_samples and near):
            ours.append((t, f.latitude, f.longitude, f.altitude))
    a = np.array(ours).reshape(-1, 4)
    nav = TopicData("/ssins/nav/fix", "sensor_msgs/msg/NavSatFix", a[:, 0],
                    {"latitude": a[:, 1], "longitude": a[:, 2], "altitude": a[:, 3]})
    ref = batch.run(scn)
    diff = assert_nav_matches(nav, ref, tol_nmi=1e9)
    logs = "".join((directory / f"{n}.log").read_text(errors="replace") for n in procs)
    return {"sent": sent, "sent_total": i, "exit_codes": codes, "dropped": dropped, "fixes": len(ours),
            "n_nav": scn.n_nav, "n_samples": n_samples, "max_nav_diff_nmi": diff,
            "tracebacks": logs.count("Traceback"), "callback_errors": logs.count("could not be processed")}
