"""Test helpers for users' ROS nodes against the simulated INS (the pytest plugin's building blocks).

:class:`NodeProcess` (a node started as a process), :func:`spin_until`, :func:`run_graph` (the
``ssins_graph`` fixture: the graph with any node replaced by a user's command, its bag read back
as numpy arrays), :class:`BagData` (the ``ssins_bag`` fixture) and assertion helpers whose
messages say what to look at.  No rclpy import at module level.
"""

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .graph.supervisor import NodeProcess, executable, format_param, node_args  # noqa: F401 - the users' API

ROS_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
           "PYTHONUNBUFFERED": "1", "RCUTILS_LOGGING_BUFFERED_STREAM": "0", "RCUTILS_COLORIZED_OUTPUT": "0"}


class GraphTestError(AssertionError):
    """A graph run for a test failed; the message is one line naming the node (then its log tail)."""


def spin_until(spinner, predicate, timeout, procs=(), step=0.05):
    """Spin (a nodes.spinner.Spinner or an rclpy executor) until ``predicate()``; True if it came true.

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
                raise GraphTestError(f"{proc.name} exited early\n{proc.describe()}")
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
              params=None, storage="mcap", quiet=True, allow_incomplete=False, **options):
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
    if res.incomplete and not allow_incomplete:
        raise GraphTestError(f"graph run incomplete: {'; '.join(res.incomplete)} (allow_incomplete=True to take it)")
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
