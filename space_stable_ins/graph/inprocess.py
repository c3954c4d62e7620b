"""The node graph with the project's nodes in this process (``GraphOptions.inprocess``): one rclpy context
(one DDS participant), one events executor, every node with its own guarded :class:`~nodes.spinner.Spinner`
on it; the simulator's lockstep loop drains it, so each sample's callbacks run before the next burst.
Users' nodes (``executables`` replacements, ``extra_nodes``) stay processes of their own, as in
``ssins graph`` (graph/supervision.py, which remains the path of the CLI).

:class:`InProcessGraph` is the graph under the caller's hand: :meth:`~InProcessGraph.start`, then
:meth:`~InProcessGraph.step` / :meth:`~InProcessGraph.run_until` (sim time moves only then),
:meth:`~InProcessGraph.capture` of any topic, :meth:`~InProcessGraph.finish` (the rest of the run and
its :class:`~report.graph_run.GraphResult`, as the multi-process launcher gives it).  Not in-process
(:func:`unsupported`): bag play and raw-data replay (their producers pace themselves).
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import resource
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from threadpoolctl import threadpool_limits

from ..nodes import contract as t
from ..nodes.process import EXIT_INCOMPLETE, Finished, NodeParameterError, NodeRuntimeError, Stopped
from ..report.graph_run import (
    GraphResult,
    judge,
    read_recorder_report,
    summary_ready,
    take_diagnostics,
    take_errors,
    write_summary,
)
from .domain import DomainError, lease_domain, new_run_id
from .launch import FAST_DDS_PROFILE, graph_env, node_specs, run_members
from .options import RECORDER, SIMULATOR, START_ORDER, GraphError, GraphOptions, prepare, stall_limit, with_replay
from .supervisor import NodeProcess, describe_exit

if TYPE_CHECKING:
    from rclpy.context import Context

WATCH_EVERY_S = 0.1         # how often the run's users' processes and stall are looked at
CONSUMERS_END_S = 10.0      # after the end of stream: the in-process consumers finish within this


class GraphFailure(Exception):
    """The run failed: one line naming the node (and why)."""


def unsupported(opts: GraphOptions, scn: Any) -> str | None:
    """Why ``opts`` cannot run in-process (then the multi-process launcher runs it), or None."""
    if opts.play:
        return "bag play"
    if with_replay(opts, scn):
        return "raw-data replay"
    return None


def _node_classes() -> dict[str, Any]:
    from ..nodes.bag_recorder import BagRecorder
    from ..nodes.error_monitor import ErrorMonitorNode
    from ..nodes.gimbal_controller import GimbalControllerNode
    from ..nodes.mechanization import MechanizationNode
    from ..nodes.sensor_simulator import SensorSimulatorNode
    return {SIMULATOR: SensorSimulatorNode, t.CONTROLLER: GimbalControllerNode, t.MECHANIZATION: MechanizationNode,
            t.MONITOR: ErrorMonitorNode, RECORDER: BagRecorder}


def _ros_args(argv: list[str]) -> list[str]:
    return argv[argv.index("--ros-args"):] if "--ros-args" in argv else []


class Capture:
    """The messages of one topic so far (deserialized): ``messages``, ``stamps`` (header stamps, s, when
    the type has a header) and :meth:`array` of a dotted field."""

    def __init__(self, topic: str, msgtype: str) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.messages: list[Any] = []

    def _take(self, msg: Any) -> None:
        self.messages.append(msg)

    def __len__(self) -> int:
        return len(self.messages)

    def last_ns(self) -> int:
        """The stamp (ns) of the newest message (-1: none yet)."""
        if not self.messages or not hasattr(self.messages[-1], "header"):
            return -1
        s = self.messages[-1].header.stamp
        return s.sec * 1_000_000_000 + s.nanosec

    def __getitem__(self, i: int) -> Any:
        return self.messages[i]

    @property
    def stamps(self) -> Any:
        import numpy as np
        return np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in self.messages])

    def array(self, field: str) -> Any:
        """``field`` (dotted, e.g. "latitude", "vector.x", "position_covariance") of every message."""
        import numpy as np

        def get(m):
            for part in field.split("."):
                m = getattr(m, part)
            return m
        return np.array([np.asarray(get(m), dtype=float) for m in self.messages])


class InProcessGraph:
    """One run of the graph with the project's nodes in this process (see the module docstring)."""

    def __init__(self, opts: GraphOptions) -> None:
        self.opts = opts
        self.scn, self.scenario_file, record, summary_path, log_dir = prepare(opts)
        why = unsupported(opts, self.scn)
        if why:
            raise GraphError(f"{why} does not run in-process; run it with inprocess=False")
        try:
            self.lease = lease_domain(opts.domain_id, probe_s=opts.probe_s)
        except DomainError as exc:
            raise GraphError(str(exc)) from None
        self.res = GraphResult.new(self.scn, record, summary_path, log_dir, self.lease.domain,
                                   run_id=new_run_id(self.scn.raw))
        try:
            specs = {s.name: s for s in node_specs(opts, self.scenario_file, record, summary_path, self.res.run_id)}
        except BaseException:
            self.lease.release()
            raise
        users = set(run_members(opts))
        self.user_specs = [s for name, s in specs.items() if name in users]
        self.own_specs = [specs[n] for n in START_ORDER if n in specs and n not in users]
        self.procs: dict[str, NodeProcess] = {}
        self.nodes: dict[str, Any] = {}
        self.spinners: dict[str, Any] = {}
        self.status: dict[str, int | None] = {}
        self.captures: list[Capture] = []
        self.failure: str | None = None
        self.ctx: Context | None = None
        # set by start(): the simulator node, its spinner (the executor all share), the recorder node
        self.sim: Any = None
        self.spin: Any = None
        self.recorder: Any = None
        self._capture_node: Any = None
        self._blas: Any = None
        self._started = self._finished = self._closed = False
        self._t0 = time.monotonic()
        self._t0_wall = time.time()
        self._cpu0 = _own_cpu()
        self._t_first: float | None = None
        self._t_done: float | None = None
        self._next_watch = 0.0
        self._progress = (0, time.monotonic())

    # -- start -------------------------------------------------------------------
    def start(self) -> InProcessGraph:
        """Users' processes, then the project's nodes (recorder first), then the simulator's start (lockstep:
        every consumer ready).  Raises :class:`GraphFailure` if the run cannot start."""
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        from ..nodes.params import check_unknown_parameters
        from ..nodes.spinner import Spinner
        opts, res = self.opts, self.res
        env = graph_env(res.domain_id, opts.dds_profile, res.log_dir)
        for spec in self.user_specs:       # slowest to come up (an interpreter each): first
            self.procs[spec.name] = NodeProcess(spec.name, spec.argv, env, Path(res.log_dir) / f"{spec.name}.log")
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        if "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ and opts.dds_profile in ("auto", "tuned"):
            # read by Fast DDS when this process makes its first participant (the plugin sets it before)
            os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = env.get("FASTRTPS_DEFAULT_PROFILES_FILE") or \
                _profile_file(res.log_dir)
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=res.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        classes = _node_classes()
        first = None
        for spec in self.own_specs:
            args = _ros_args(spec.argv)
            if spec.name == SIMULATOR and opts.pacing == "realtime":
                args += ["-p", "realtime_priority:=0"]      # never SCHED_FIFO on the caller's process
            if spec.name == RECORDER and not self.user_specs:
                args += ["-p", "drain_s:=0.05"]            # nothing in flight from other processes
            if spec.name == SIMULATOR and not self.user_specs:
                args += ["-p", "start_settle_s:=0.0"]      # one participant: its endpoints match at once
            try:
                node = classes[spec.name](context=self.ctx, cli_args=args)
                check_unknown_parameters(node, args)
            except Exception as exc:       # noqa: BLE001 - a node's parameter or scenario error: the run fails
                self.status[spec.name] = 2
                self._fail(f"node '{spec.name}' did not start (exit code 2): {_first_line(exc)}")
            self.nodes[spec.name] = node
            self.status[spec.name] = None
            spinner = Spinner(node, share=first)
            first = first or spinner
            self.spinners[spec.name] = spinner
        self.spin = self.spinners[SIMULATOR]
        self.spin.watchdog = self._watch
        self.sim = self.nodes[SIMULATOR]
        self.recorder = self.nodes.get(RECORDER)
        if self.recorder is not None:
            self.recorder.attach(self.spinners[RECORDER])
        self._capture_node = rclpy.create_node("ssins_capture", context=self.ctx, enable_rosout=False,
                                               start_parameter_services=False)
        self.spin.executor.add_node(self._capture_node)
        # what the multi-process launcher reads back from the bag, taken as it is published
        self._own = {x: self.capture(x) for x in (t.TOPIC_DIAGNOSTICS, t.TOPIC_ERROR_POSITION, t.TOPIC_ERROR_ANALYTIC)}
        self.captures.clear()
        # a node's linear algebra is 3x3: OpenBLAS's worker threads only spin beside it (graph_env gives node
        # processes OPENBLAS_NUM_THREADS=1); after the nodes' imports, so every BLAS loaded is held; undone at close()
        self._blas = threadpool_limits(limits=1, user_api="blas")
        gc.freeze()     # what exists now (the caller's objects, the nodes) is not scanned again until close()
        self._started = True
        self._call(self.sim.start, self.spin)
        self._refuse_foreign()
        self._t_first = time.monotonic()
        self._progress = (self.sim.k, self._t_first)
        return self

    def _refuse_foreign(self) -> None:
        """What looks foreign at the start (a publisher on the run's topics that is not the run's, another run's
        node) is given the roster's persistence time before the first sample: a short run in-process would
        end before it (the multi-process launcher has its own start-up and its watch node for this)."""
        roster = self.sim.roster
        deadline = time.monotonic() + roster.persist_s + 1.0
        while roster.problems() and not roster.foreign and time.monotonic() < deadline:
            self._call(self.spin.wait, 0.05)
        if roster.foreign:
            self.status[SIMULATOR] = 1
            self._fail(f"node '{SIMULATOR}' failed (exit code 1): {t.FOREIGN_FAILURE}{next(iter(roster.foreign))}")

    # -- sim time ----------------------------------------------------------------
    @property
    def k(self) -> int:
        """IMU samples published so far."""
        return self.sim.k

    @property
    def sim_time(self) -> float:
        """Sim time (s) reached: the stamp of the last sample published."""
        return self.sim.k * self.sim.dt

    def step(self, n: int = 1) -> int:
        """Publish ``n`` more IMU samples (lockstep: within the credit window), then let every in-process node
        process them (and a followed topic of a user's node catch up); returns the samples published."""
        target = min(self.sim.n, self.sim.k + int(n))
        self._call(self.sim.advance, target)
        self.settle()
        return self.sim.k

    def run_until(self, t_s: float) -> int:
        """:meth:`step` until the last sample's stamp is ``t_s`` (s) or the scenario's end."""
        return self.step(max(0, math.floor(t_s * self.scn.imu_rate + 1e-6) - self.sim.k))

    def settle(self, timeout: float | None = None) -> None:
        """Until the graph is quiet: every in-process callback of what was published has run, and every
        ``lockstep_on`` topic has its messages up to the last sample (at its own period)."""
        timeout = self.opts.stall_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        last = self.sim.k - 1
        while True:
            self._call(self.spin.check_stop)
            quiet = self._drain_all() == 0
            behind = self._followed_behind(last)
            if quiet and not behind:
                return
            if time.monotonic() > deadline:
                self._fail(f"after sample {last}: no message on {', '.join(behind)} up to it within {timeout:g} s "
                           f"(lockstep_on); {self._users_line()}")
            if behind:
                self._call(self.spin.wait, 0.01)

    def _drain_all(self) -> int:
        n0 = sum(s.callbacks for s in self.spinners.values()) + sum(len(c) for c in self.captures)
        self._call(self.spin.drain)
        n0 -= sum(len(c) for c in self.captures)
        return sum(s.callbacks for s in self.spinners.values()) - n0

    def _followed_behind(self, last: int) -> list[str]:
        acks = getattr(self.recorder, "topic_acks", {}) if self.recorder is not None else {}
        out: list[str] = []
        for topic in getattr(self.recorder, "lockstep_topics", []):
            a = acks.get(topic)
            if a is None or a.last_ns is None:
                if last >= 0:
                    out.append(topic)
                continue
            period = a.period_ns or 0
            if a.last_ns + period <= (last + 1) * round(1e9 / self.scn.imu_rate):
                out.append(topic)
            elif any(c.topic == topic and c.last_ns() < a.last_ns for c in self.captures):
                out.append(topic)           # a capture's copy of the message is still on its way
        return out

    def capture(self, topic: str, msgtype: str | None = None) -> Capture:
        """Every message on ``topic`` from now on (lockstep or realtime), deserialized; ``msgtype`` (e.g.
        "sensor_msgs/msg/NavSatFix") for a topic nobody publishes yet, else the graph's or the contract's."""
        from ..nodes.bag_recorder import message_class
        if msgtype is None:
            msgtype = t.TOPIC_TYPES.get(topic) or dict(self._capture_node.get_topic_names_and_types()).get(
                topic, [None])[0]
        if msgtype is None:
            raise GraphError(f"capture({topic!r}): nobody publishes it yet; give its type (msgtype=...)")
        cap = Capture(topic, msgtype)
        self._capture_node.create_subscription(message_class(msgtype), topic, cap._take, t.qos_for(topic))
        self.captures.append(cap)
        return cap

    # -- supervision -------------------------------------------------------------
    def _call(self, fn: Any, *args: Any) -> Any:
        """``fn`` of a node's loop: its own failure, another in-process node's or a user's process's end one
        :class:`GraphFailure` naming the node."""
        try:
            return fn(*args)
        except GraphFailure:
            raise
        except (NodeRuntimeError, NodeParameterError, Stopped) as exc:
            code = 2 if isinstance(exc, NodeParameterError) else 1
            self.status[SIMULATOR] = code
            self._fail(f"node '{SIMULATOR}' failed (exit code {code}): {_first_line(exc)}")
        except Exception as exc:       # noqa: BLE001 - ScenarioError, an internal error: the run fails, named
            self.status[SIMULATOR] = 1
            self._fail(f"node '{SIMULATOR}' failed (exit code 1): {type(exc).__name__}: {_first_line(exc)}")

    def _fail(self, why: str) -> None:
        self.failure = self.failure or why
        raise GraphFailure(self.failure)

    def _watch(self) -> None:
        """The simulator's loop calls this (Spinner.watchdog): other nodes' ends, users' processes, stalls."""
        for name, spinner in self.spinners.items():
            if name == SIMULATOR:
                continue
            exc = spinner.take_raised()
            if exc is None:
                continue
            if isinstance(exc, Finished):
                self.status[name] = exc.status
                if not self._finished and self.sim.k < self.sim.n:
                    self._fail(f"node '{name}' exited ({describe_exit(exc.status)}) before the end of the run")
                continue
            code: int | None = 2 if isinstance(exc, NodeParameterError) else 1
            self.status[name] = code
            what = getattr(self.nodes[name], "write_error", None) if isinstance(exc, Stopped) else None
            self._fail(f"node '{name}' failed (exit code {code}): {what or _first_line(exc)}")
        now = time.monotonic()
        if now < self._next_watch:
            return
        self._next_watch = now + WATCH_EVERY_S
        for p in self.procs.values():
            p.poll()
            code = p.returncode
            if code is not None:
                if code == 0 and not self._finished:
                    self._fail(f"node '{p.name}' exited (exit code 0) before the end of the run")
                if code not in (0, EXIT_INCOMPLETE):
                    why = p.last_error()
                    self._fail(f"node '{p.name}' died ({describe_exit(code)})" + (f": {why}" if why else ""))
        k = self.sim.k
        if k != self._progress[0]:
            self._progress = (k, now)
        elif self._started and self._t_first is not None and \
                now - self._progress[1] > (limit := stall_limit(self.opts, SIMULATOR, k >= self.sim.n)):
            gate = getattr(self.sim, "gate", None)
            self._fail(f"stalled: sim time stuck at {k * self.sim.dt:.3f} s (sample {k}) for "
                       f"{limit:g} s: {gate.describe_window(k) if gate else '?'}; "
                       f"{self._users_line()}")

    def _users_line(self) -> str:
        if not self.procs:
            return "no users' nodes"
        return "users' nodes: " + ", ".join(f"'{p.name}' ({'running' if p.alive() else describe_exit(p.returncode)})"
                                           for p in self.procs.values())

    # -- the end -----------------------------------------------------------------
    def finish(self) -> GraphResult:
        """The rest of the run (to the scenario's end), the consumers' end, the bag closed: the result."""
        try:
            self._call(self.sim.advance, self.sim.n)
            self._t_done = time.monotonic()
            self._call(self.sim.finish)
            self._finished = True
            self._await_consumers()
        except GraphFailure:
            pass
        self.close()
        return self.result()

    def _await_consumers(self) -> None:
        """After the end of stream: the in-process consumers finish (their StreamEnd), users' nodes that end
        by themselves (project subclasses) too."""
        deadline = time.monotonic() + CONSUMERS_END_S
        waiting = [n for n in self.nodes if n not in (SIMULATOR, RECORDER)]
        while time.monotonic() < deadline:
            self._call(self.spin.wait, 0.02)
            self._call(self._watch)
            if all(self.status.get(n) is not None for n in waiting):
                break
        late = [n for n in waiting if self.status.get(n) is None]
        if late:
            self._fail(f"nodes {late} did not finish within {CONSUMERS_END_S:g} s of the end of stream")

    def close(self) -> None:
        """Stop everything: users' processes (SIGINT, then harder), the in-process nodes' shutdown, the
        recorder last (it takes their last words and closes the bag), the context."""
        if self._closed:
            return
        self._closed = True
        import rclpy
        try:
            for p in self.procs.values():
                if p.alive():
                    p.stop(timeout=self.opts.stop_timeout)
            for name, node in self.nodes.items():
                if name == RECORDER:
                    continue
                self._shutdown(name, node)
            if self.recorder is not None:
                self._shutdown(RECORDER, self.recorder)
            for name in self.nodes:
                if self.status.get(name) is None:
                    self.status[name] = 0 if self._finished else 130
        finally:
            first = next(iter(self.spinners.values()), None)
            if first is not None:
                first.shutdown()            # the executor all the nodes share
            for node in [*self.nodes.values(), self._capture_node]:
                if node is not None:
                    with contextlib.suppress(Exception):        # best effort at teardown
                        node.destroy_node()
            if self.ctx is not None:
                rclpy.try_shutdown(context=self.ctx)
                self.ctx.destroy()          # the participant leaves the domain now, not at garbage collection
            self.lease.release()
            if self._blas is not None:
                self._blas.restore_original_limits()
                gc.unfreeze()          # frozen with the limits at start()

    def _shutdown(self, name: str, node: Any) -> None:
        try:
            problem = node.on_shutdown() if hasattr(node, "on_shutdown") else None
        except Exception as exc:       # noqa: BLE001 - best effort at shutdown
            problem = f"at shutdown: {type(exc).__name__}: {exc}"
        if isinstance(problem, str) and problem:
            self.status[name] = 1
            self.failure = self.failure or f"node '{name}' failed (exit code 1): {problem}"
            if name == RECORDER:
                self.res.bag_error = problem

    def result(self) -> GraphResult:
        """The run's :class:`GraphResult`, as ``ssins graph`` gives it (summary written)."""
        res = self.res
        res.failure = self.failure
        res.wall_s = time.monotonic() - self._t0
        res.sim_s = self.sim.k * self.sim.dt if self.sim is not None else 0.0
        if self._t_done is not None and self._t_first is not None:
            res.run_wall_s = self._t_done - self._t_first
        res.exit_codes = dict(self.status)
        res.exit_codes.update({n: p.returncode for n, p in self.procs.items()})
        res.cpu_s = {"in-process nodes": _own_cpu() - self._cpu0}
        res.cpu_s.update({n: p.cpu_s for n, p in self.procs.items()})
        res.monitor_summary = summary_ready(res.summary_path, self._t0_wall)
        if self.recorder is None:
            res.bag_error = "none recorded: bag_recorder did not start"
        elif self._started:
            read_recorder_report(res)
            res.bag_counts = dict(res.recorder_counts) if res.recorder_counts is not None else None
            take_diagnostics(res, self._last_diagnostics())
            if len(self._own[t.TOPIC_ERROR_POSITION]):
                take_errors(self.opts, res, self._error_series())
            judge(res)
        for name, code in res.exit_codes.items():
            if code == EXIT_INCOMPLETE and not any(x.startswith(f"{name}") for x in res.incomplete):
                res.incomplete.append(f"{name}: ended with exit status {EXIT_INCOMPLETE} (input samples missing)")
        res.ok = res.failure is None
        write_summary(res)
        return res


    def _last_diagnostics(self) -> dict[str, dict[str, str]]:
        """{status name: {key: value}} of the last DiagnosticStatus of each name (runbag.last_diagnostics)."""
        last: dict[str, dict[str, str]] = {}
        for arr in self._own[t.TOPIC_DIAGNOSTICS].messages:
            for st in arr.status:
                last[st.name] = {kv.key: kv.value for kv in st.values}
        return last

    def _error_series(self) -> dict[str, Any]:
        """runbag.error_series, from the messages as published."""
        import numpy as np

        from ..core import units
        out = {}
        for topic, (kt, kn, ke) in ((t.TOPIC_ERROR_POSITION, ("t", "lat", "lon")),
                                   (t.TOPIC_ERROR_ANALYTIC, ("t_analytic", "analytic_lat", "analytic_lon"))):
            cap = self._own[topic]
            order = np.argsort(cap.stamps, kind="stable") if len(cap) else np.zeros(0, int)
            out[kt] = cap.stamps[order] if len(cap) else np.zeros(0)
            out[kn] = units.to_nmile(cap.array("vector.x")[order]) if len(cap) else np.zeros(0)
            out[ke] = units.to_nmile(cap.array("vector.y")[order]) if len(cap) else np.zeros(0)
        return out

    def topic_types(self) -> dict[str, tuple[str, int]]:
        """{topic: (message type, messages recorded)} of the run's bag (once closed)."""
        rec = self.recorder
        counts = (self.res.recorder_counts or {}) if rec is not None else {}
        return {x: (c.msgtype, int(counts.get(x, 0))) for x, c in rec.bag.connections.items()} if rec else {}


def run_graph(opts: GraphOptions) -> GraphResult:
    """A whole run in-process (``opts.inprocess``): start, every sample, finish; a failure is in the result."""
    return run_graph_of(InProcessGraph(opts))


def run_graph_of(graph: InProcessGraph, started: bool = False) -> GraphResult:
    """:func:`run_graph` of a graph made already (and maybe ``started``, then stepped by its caller)."""
    try:
        if not started:
            graph.start()
    except GraphFailure:
        graph.close()
        return graph.result()
    except BaseException:
        graph.close()
        raise
    return graph.finish()


def _own_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _profile_file(log_dir: Any) -> str:
    path = Path(log_dir) / "fastdds_graph.xml"
    path.write_text(FAST_DDS_PROFILE)
    return str(path.resolve())


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
