"""Graph runs for tests: :func:`run_graph` (the ``ssins_graph`` fixture: a whole run, the project's nodes
in-process where the scenario allows, users' nodes as processes) and :func:`stepped_graph` (the
``ssins_stepped`` fixture: sim time in the test's hands), both giving a :class:`GraphRun`; a failed run
raises :class:`GraphTestError`, one line naming the node, its exit code, then its log tail."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from ..graph.supervisor import describe_exit
from .arrays import BagData, TopicData

#: the topics a run gives as attributes (``run.nav`` ...)
RUN_TOPICS = {"nav": "/ssins/nav/fix", "truth": "/ssins/truth/fix", "errors": "/ssins/error/position"}


class GraphTestError(AssertionError):
    """A graph run for a test failed; the message is one line naming the node (then its log tail)."""


class GraphRun:
    """A run's outcome: ``result`` (graph.runner GraphResult: everything the launcher knows), ``bag``,
    ``counts`` {topic: messages}, ``summary`` (the error monitor's), ``scenario``, ``logs`` {file name: path}
    of the processes' logs, ``nav`` / ``truth`` (NavSatFix: latitude, longitude (deg), altitude (m),
    position_covariance (n, 9) ENU m^2) and ``errors`` (/ssins/error/position: vector.x north, vector.y east,
    vector.z up, m) as :class:`TopicData`, :meth:`topic` for any recorded topic (a user's node's too)."""

    def __init__(self, result: Any, bag: Path, counts: dict, summary: dict, scenario: Any,
                 logs: dict | None = None, data: BagData | None = None) -> None:
        self.result, self.bag, self.counts, self.summary, self.scenario = result, Path(bag), counts, summary, scenario
        self.logs = logs or {}
        self.data = data or BagData(bag)

    @classmethod
    def from_bag(cls, bag: str | Path) -> GraphRun:
        """A run known by its bag only (e.g. pooled from other test processes)."""
        data = BagData(bag)
        counts = {x: n for x, (_, n) in data.topics.items()}
        return cls(None, Path(bag), counts, {}, data.scenario, data=data)

    def topic(self, name: str) -> TopicData:
        """Every numeric field of a recorded topic as arrays, ``.stamps`` its header stamps (s)."""
        return self.data.topic(name)

    def _run_topic(self, attr: str) -> TopicData | None:
        present = [x for x in RUN_TOPICS.values() if x in self.data.topics]
        if RUN_TOPICS[attr] not in present:
            return None
        return self.data.read(present)[RUN_TOPICS[attr]]

    nav = property(lambda self: self._run_topic("nav"), doc="/ssins/nav/fix as arrays")
    truth = property(lambda self: self._run_topic("truth"), doc="/ssins/truth/fix as arrays")
    errors = property(lambda self: self._run_topic("errors"), doc="/ssins/error/position as arrays")

    def __repr__(self) -> str:
        return f"<GraphRun {self.bag}: {sum(self.counts.values())} messages>"


def scenario_file(scenario: Any, directory: str | Path) -> str:
    """A scenario given as a path, a shipped scenario's name ("default"), a dict of overrides on the default
    scenario or a core.scenario.Scenario -> the path of a YAML file."""
    from ..core import scenario as scenario_mod
    from ..resources import config_path
    if isinstance(scenario, (scenario_mod.Scenario, dict)):
        raw = scenario.raw if isinstance(scenario, scenario_mod.Scenario) else \
            _merge(scenario_mod.load(config_path("default.yaml")).raw, scenario)
        path = Path(directory) / "scenario.yaml"
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
        return str(path)
    if isinstance(scenario, (str, os.PathLike)) and Path(scenario).exists():
        return str(scenario)
    shipped = config_path(f"{scenario}.yaml")
    if shipped.exists():
        return str(shipped)
    raise FileNotFoundError(f"scenario {scenario!r}: not a file and not a shipped scenario (config/*.yaml)")


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def graph_options(directory: str | Path, scenario: Any = "default", hours: float | None = None,
                  pacing: str = "lockstep", replace: Mapping[str, Sequence[str]] | None = None,
                  extra_nodes: Mapping[str, Sequence[str]] | None = None, params: Mapping[str, dict] | None = None,
                  storage: str = "mcap", quiet: bool = True, lockstep_on: Sequence[str] | None = None,
                  timeout: float | None = None, window: int | None = None, inprocess: bool | None = None,
                  **options: Any) -> Any:
    """The GraphOptions of a test's run (see :func:`run_graph`)."""
    from ..bags import runbag
    from ..graph.options import GraphOptions
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    params = {k: dict(v) for k, v in (params or {}).items()}
    sim = params.setdefault("sensor_simulator", {})
    if timeout is not None:
        sim.setdefault("start_timeout_s", float(timeout))
        sim.setdefault("finish_timeout_s", float(timeout))     # the last ack too (the stall limit waits for it)
        options.setdefault("stall_timeout", float(timeout))
        options.setdefault("startup_timeout", float(timeout))
    if window is not None:
        sim["window_samples"] = int(window)
    if not sim:
        del params["sensor_simulator"]
    record = directory / "run"        # one run is one folder: the bag, its sidecars, logs/ (bags/runbag.py)
    return GraphOptions(scenario_file=scenario_file(scenario, directory), record=str(record), hours=hours,
                        pacing=pacing, storage=storage, executables=dict(replace or {}),
                        extra_nodes=dict(extra_nodes or {}), node_params=params or None, quiet=quiet,
                        log_dir=str(runbag.logs_dir(record)), lockstep_on=list(lockstep_on or []),
                        inprocess=inprocess is not False and options.get("hook") is None, **options)


def run_graph(directory: str | Path, scenario: Any = "default", hours: float | None = None, *,
              allow_incomplete: bool = False, **kw: Any) -> GraphRun:
    """Run the graph for a test; raises :class:`GraphTestError` (one line naming the node, then its log tail)
    when it fails.  ``replace``: {node: argv of the user's command}; ``extra_nodes``: {name: argv}, started
    with the run, recorded, members of the run; ``lockstep_on``: topics the lockstep gate follows (a user's
    node's output: the simulator never runs more than ``window`` samples ahead of it); ``params``:
    {node: {parameter: value}}; ``timeout`` (s): a start or a stall longer than this fails the run;
    ``inprocess`` (default: where the scenario allows, i.e. not bag play or raw-data replay): the project's
    nodes in this process (not with a ``hook``: that is the multi-process launcher's)."""
    from ..graph import inprocess as inproc
    from ..graph import runner
    from ..graph.options import GraphError
    opts = graph_options(directory, scenario, hours, **kw)
    try:
        if opts.inprocess and inproc.unsupported(opts, _scenario_of(opts)) is None:
            graph = inproc.InProcessGraph(opts)
            res = inproc.run_graph_of(graph)
            data = BagData(res.record, graph.topic_types())
        else:
            opts.inprocess = False
            res = runner.run_graph(opts)
            data = None
    except GraphError as exc:
        raise GraphTestError(f"graph run not started: {exc}") from None
    return _outcome(res, opts, allow_incomplete, data)


def _scenario_of(opts: Any) -> Any:
    from ..core import scenario as scenario_mod
    return scenario_mod.load(opts.scenario_file) if opts.scenario_file else None


def _outcome(res: Any, opts: Any, allow_incomplete: bool, data: BagData | None) -> GraphRun:
    logs = {p.name: p for p in sorted(Path(opts.log_dir).glob("*.log"))}
    users = {**(opts.executables or {}), **(opts.extra_nodes or {})}
    if not res.ok:
        raise GraphTestError(failure_line(res, users, logs))
    if res.incomplete and not allow_incomplete:
        raise GraphTestError(f"graph run incomplete: {'; '.join(res.incomplete)} (allow_incomplete=True to take it)")
    counts = res.recorder_counts or res.bag_counts or {}
    return GraphRun(res, res.record, dict(counts), dict(res.monitor_summary or {}), res.scenario, logs,
                    data or BagData(res.record))


def failure_line(res: Any, users: Mapping[str, Sequence[str]], logs: Mapping[str, Path], tail: int = 12) -> str:
    """'graph run failed: <why>; node <name> (<command>) <exit>' + the tail of that node's log: the users' node
    the failure names, else one that ended badly, else the first of them."""
    failure = res.failure or ""
    codes = res.exit_codes or {}
    named = [n for n in users if f"'{n}'" in failure] or \
        [n for n in users if codes.get(n) not in (0, 130, 143, None)] or [n for n in users if n in codes]
    text = f"graph run failed: {failure}"
    for n in named[:1]:
        code = codes.get(n)
        exit_text = describe_exit(code) if code is not None else "still running"
        ended = f"node '{n}' died" in failure or f"node '{n}' exited" in failure
        if code in (0, 130, 143, -2, -15) and not ended:
            exit_text += " (stopped by the launcher)"
        command = " ".join(map(str, users[n])).replace("\n", "\\n")
        text += f"; node '{n}' ({command if len(command) <= 200 else command[:197] + '...'}) {exit_text}"
        path = logs.get(f"{n}.log")
        if path is not None:
            lines = path.read_text(errors="replace").rstrip().splitlines()[-tail:]
            text += f"\n--- last lines of {path} ---\n" + ("\n".join(lines) if lines else "(empty)")
    return text


class SteppedGraph:
    """The graph under the test's hand (``ssins_stepped``): nothing moves between calls.

    :meth:`step` ``(n)`` / :meth:`run_until` ``(t)`` publish IMU samples and return once every in-process node
    (and every ``lockstep_on`` topic of a user's node) has processed them; :meth:`capture` ``(topic)`` keeps
    every message of a topic from then on; :meth:`finish` runs to the scenario's end and gives the
    :class:`GraphRun`.  ``k`` samples published so far, ``sim_time`` (s) the last one's stamp."""

    def __init__(self, graph: Any, opts: Any, allow_incomplete: bool) -> None:
        self._graph, self._opts, self._allow = graph, opts, allow_incomplete
        self.run: GraphRun | None = None

    def _guard(self, fn: Any, *args: Any) -> Any:
        from ..graph.inprocess import GraphFailure
        try:
            return fn(*args)
        except GraphFailure:
            self._graph.close()
            res = self._graph.result()
            raise GraphTestError(failure_line(res, {**self._opts.executables, **self._opts.extra_nodes},
                                              {p.name: p for p in Path(self._opts.log_dir).glob("*.log")})) from None

    @property
    def k(self) -> int:
        return self._graph.k

    @property
    def sim_time(self) -> float:
        return self._graph.sim_time

    @property
    def scenario(self) -> Any:
        return self._graph.scn

    def step(self, n: int = 1) -> int:
        """Publish ``n`` more IMU samples and wait until they are processed; returns the samples published."""
        return self._guard(self._graph.step, n)

    def run_until(self, t_s: float) -> int:
        """:meth:`step` until sim time ``t_s`` (s; at most the scenario's end)."""
        return self._guard(self._graph.run_until, t_s)

    def capture(self, topic: str, msgtype: str | None = None) -> Any:
        """Every message on ``topic`` from now on (``.messages``, ``.stamps``, ``.array(field)``)."""
        return self._graph.capture(topic, msgtype)

    def finish(self) -> GraphRun:
        """The rest of the run, then its :class:`GraphRun` (a failure raises :class:`GraphTestError`)."""
        if self.run is None:
            from ..graph.inprocess import run_graph_of
            res = run_graph_of(self._graph, started=True)
            self.run = _outcome(res, self._opts, self._allow, BagData(res.record, self._graph.topic_types()))
        return self.run

    def close(self) -> None:
        """Stop everything (the fixture's teardown; after :meth:`finish` nothing is left)."""
        self._graph.close()


def stepped_graph(directory: str | Path, scenario: Any = "default", hours: float | None = None, *,
                  allow_incomplete: bool = False, **kw: Any) -> SteppedGraph:
    """A started :class:`SteppedGraph` (the options of :func:`run_graph`; always in-process)."""
    from ..graph import inprocess as inproc
    from ..graph.options import GraphError
    opts = graph_options(directory, scenario, hours, **kw)
    try:
        graph = inproc.InProcessGraph(opts)
    except GraphError as exc:
        raise GraphTestError(f"graph run not started: {exc}") from None
    stepped = SteppedGraph(graph, opts, allow_incomplete)
    stepped._guard(graph.start)
    return stepped
