"""One graph run under supervision (:class:`RunSupervision`): start the nodes, follow the run (progress on
``/clock``, the run's roster, nodes that die or end early, stalls, stop signals), end it in order
(producer, consumers, then the recorder) and collect the result (report/graph_run.py)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path

from ..bags import runbag
from ..bags.writer import holds_bag
from ..core import units
from ..core.scenario import Scenario
from ..nodes import contract as t
from ..nodes.process import EXIT_INCOMPLETE
from ..report.graph_run import GraphResult, read_back, summary_ready, timing, write_summary
from .launch import graph_env, node_specs, run_members
from .options import PLAY, RECORDER, REPLAY, SIMULATOR, GraphOptions, stall_limit, with_replay
from .shm import clean_dead_segments
from .supervisor import Supervisor, describe_exit, machine_cpu_seconds
from .watch import Watch

EARLY_EXIT_S = 3.0          # a node that ends (exit 0) this long before the producer's end fails the run


class HookState:
    """What an ``opts.hook`` sees once per supervision loop: the supervisor, sim time, phase, run id, domain."""

    def __init__(self, sup: Supervisor, run_id: str, domain: int) -> None:
        self.sup, self.sim_s, self.phase, self.run_id, self.domain = sup, 0.0, "run", run_id, domain


class RunSupervision:
    """The supervision of one run: :meth:`run` returns its :class:`GraphResult` (summary written)."""

    def __init__(self, opts: GraphOptions, scn: Scenario, scenario_file: str, record: Path, summary_path: Path,
                 log_dir: Path, domain: int, run_id: str, say: Callable[[str], object], interrupted: list[int]) -> None:
        self.opts, self.scn, self.say, self.interrupted = opts, scn, say, interrupted
        self.res = GraphResult.new(scn, record, summary_path, log_dir, domain, run_id=run_id)
        self.replay = with_replay(opts, scn)
        self.producer = PLAY if opts.play else SIMULATOR
        self.specs = node_specs(opts, scenario_file, record, summary_path, run_id, self.replay)
        self.sup = Supervisor(self.specs, {}, log_dir)
        self.state = HookState(self.sup, run_id, domain)
        self.watch: Watch = None  # type: ignore[assignment]  # None until run() starts it, before any _step
        self.failure: str | None = None
        self.early: dict[str, float] = {}            # node -> when it ended (exit 0) before the producer's end
        self.t0 = time.monotonic()
        self.t0_wall = time.time()
        self.t_first_clock: float | None = None
        self.t_sim_done: float | None = None
        self.last_sim, self.t_last_change = 0.0, self.t0
        self.t_last_line, self.sim_last_line = self.t0, 0.0
        self.stall_laggers: list[str] | None = None
        self.cpu_done: dict[str, float] | None = None
        self.machine_done: tuple[float, float] | None = None
        self.cpu_hist: list[tuple[float, dict[str, float], tuple[float, float] | None]] = []

    def run(self) -> GraphResult:
        res, opts, scn = self.res, self.opts, self.scn
        self.say(f"ssins graph: scenario {scn.name!r}, {scn.duration / units.HOUR:g} h, IMU {scn.imu_rate:g} Hz "
                 f"({res.n_samples} samples), nav {scn.nav_rate:g} Hz; "
                 + (f"playing {opts.play}" if opts.play else f"pacing {opts.pacing}")
                 + f"{'; raw-data replay (bag_replay)' if self.replay else ''}; ROS_DOMAIN_ID={res.domain_id} "
                 f"(free), run {res.run_id}; recording {res.record} ({opts.storage}); logs {res.log_dir}")
        try:
            try:
                self.sup.env = graph_env(res.domain_id, opts.dds_profile, res.log_dir)
                self.sup.start()
            except OSError as exc:          # a full disk or a read-only folder for the logs
                self.failure = f"cannot write the node logs in {res.log_dir}: {exc.strerror or exc} (errno {exc.errno})"
            if self.failure is None:
                self.watch = Watch(res.domain_id, res.run_id, members=run_members(opts))
                while not self._step():
                    pass
            self._end_nodes()
        finally:
            if self.sup.procs:
                res.killed += self.sup.stop(timeout=opts.stop_timeout)      # whatever is left (exceptions)
            if self.watch is not None:
                res.others = self.watch.other_nodes()
                self.watch.close()
        return self._collect()

    # -- one loop ----------------------------------------------------------------
    def _step(self) -> bool:
        """One supervision loop; True when the run is over (ended, or ``self.failure``)."""
        watch, state, opts, now = self.watch, self.state, self.opts, None
        watch.spin(0.1)
        now = time.monotonic()
        for p in self.sup.poll():
            self._ended(p, now)
        if watch.foreign:
            self.res.foreign = list(dict.fromkeys(self.res.foreign + watch.foreign))
            self.failure = self.failure or f"{t.FOREIGN_FAILURE}{watch.foreign[0]}"
        if state.phase == "run":
            self.cpu_hist.append((now, {n: q.cpu_s for n, q in self.sup.procs.items()}, machine_cpu_seconds()))
        self._progress(now)
        if opts.hook is not None:
            opts.hook(state)
        if self.interrupted:
            self.res.interrupted = self.interrupted[0]
            self.failure = self.failure or f"interrupted ({signal.Signals(self.interrupted[0]).name})"
        if self.failure:
            return True
        return self._check_run(now) if state.phase == "run" else self._check_finish(now)

    def _ended(self, p, now):
        if p.name == self.producer and p.returncode == 0:
            self.state.phase, self.t_sim_done = "finish", now
            self.cpu_done = {n: q.cpu_s for n, q in self.sup.procs.items()}
            self.machine_done = machine_cpu_seconds()
        elif p.returncode == EXIT_INCOMPLETE:           # ran to the end, samples missing: in its diagnostics
            pass
        elif p.returncode != 0:
            why = p.last_error()
            self.failure = self.failure or f"node '{p.name}' died ({describe_exit(p.returncode)})" + \
                (f": {why}" if why else "")
            if why and why.startswith(t.FOREIGN_FAILURE):     # seen by the node before our roster
                self.res.foreign.append(why[len(t.FOREIGN_FAILURE):].split("; stopping")[0])
        elif self.state.phase == "run" and p.name != REPLAY and self.watch.end_s is None:
            self.early[p.name] = now                         # bag_replay ends after the last sample

    def _progress(self, now):
        sim = self.watch.sim_s
        if sim is not None and sim != self.last_sim:
            if self.t_first_clock is not None:
                self.res.max_stall_s = max(self.res.max_stall_s, now - self.t_last_change)
                if now - self.t_last_change > 1.0:
                    self.res.stalls.append((self.last_sim, round(now - self.t_last_change, 2), self.stall_laggers))
            self.stall_laggers = None
            if self.t_first_clock is None:
                self.t_first_clock = now
            self.last_sim, self.t_last_change = sim, now
        self.state.sim_s = self.last_sim
        if self.t_first_clock is not None and self.stall_laggers is None and now - self.t_last_change > 0.5:
            self.stall_laggers = self.watch.laggers()

    def _check_run(self, now) -> bool:
        opts = self.opts
        for name, te in self.early.items():
            if now - te > EARLY_EXIT_S and self.watch.end_s is None:
                self.failure = f"node '{name}' exited (exit code 0) before the end of the run"
                return True
        if self.t_first_clock is None and now - self.t0 > opts.startup_timeout:
            self.failure = f"no /clock from {self.producer} within {opts.startup_timeout:g} s of starting"
        elif self.t_first_clock is not None and now - self.t_last_change > (limit := self._stall_limit()):
            self.failure = (f"stalled: sim time stuck at {self.last_sim:.1f} s for {limit:g} s "
                            f"(consumers with the oldest ack: {self.stall_laggers or '?'})")
        if self.failure:
            return True
        if now - self.t_last_line >= opts.progress_every:
            d_sim, d_wall = self.last_sim - self.sim_last_line, now - self.t_last_line
            self.say(f"  sim {self.last_sim / units.HOUR:.3f} h / {self.scn.duration / units.HOUR:g} h, "
                     f"{d_sim * self.scn.imu_rate / d_wall / 1000:.1f}k IMU msg/s, real-time factor "
                     f"{d_sim / d_wall:.1f}x")
            self.t_last_line, self.sim_last_line = now, self.last_sim
        return False

    def _stall_limit(self) -> float:
        """:func:`options.stall_limit`, at the end once /clock has reached the stream's last tick."""
        params = (self.opts.node_params or {}).get(self.producer, {})
        clock_period = 1.0 / (params.get("clock_rate_hz") or self.scn.nav_rate)    # /clock's last tick
        return stall_limit(self.opts, self.producer, self.last_sim >= self.scn.duration - clock_period - 1e-9)

    def _check_finish(self, now) -> bool:
        em = self.sup.procs.get(t.MONITOR)
        self.res.monitor_summary = summary_ready(self.res.summary_path, self.t0_wall)
        if self.res.monitor_summary is not None or em is None or em.returncode is not None:
            return True
        if now - self.t_sim_done > self.opts.finish_timeout:
            self.failure = f"error_monitor wrote no final summary within {self.opts.finish_timeout:g} s"
            return True
        return False

    # -- the end -----------------------------------------------------------------
    def _end_nodes(self):
        """Producer first (on a failure), then the consumers, then the recorder (it takes their last words)."""
        res, sup, opts = self.res, self.sup, self.opts
        res.failure = self.failure
        res.sim_s = self.last_sim if self.state.phase == "run" else self.scn.duration
        if self.t_sim_done is not None:
            res.run_wall_s = self.t_sim_done - (self.t_first_clock if self.t_first_clock is not None else self.t0)
        if self.failure:
            for p in sup.procs.values():
                if p.returncode not in (None, 0, EXIT_INCOMPLETE) and not p.stopped_cleanly():
                    tail = p.tail()
                    if tail:
                        self.say(f"  --- last lines of {p.log_path} ---\n"
                                 + "\n".join("  " + x for x in tail.splitlines()))
            res.killed += sup.stop([n for n in (REPLAY, self.producer) if n in sup.procs], timeout=opts.stop_timeout)
        if not self.failure and REPLAY in sup.procs:         # bag_replay ends by itself after the last sample
            deadline = time.monotonic() + opts.stop_timeout
            while sup.procs[REPLAY].returncode is None and time.monotonic() < deadline:
                sup.poll()
                time.sleep(0.05)
        others = [n for n in sup.procs if n not in (self.producer, RECORDER)]
        res.killed += sup.stop(others, timeout=opts.stop_timeout)
        res.killed += sup.stop([RECORDER], timeout=opts.stop_timeout)

    def _collect(self) -> GraphResult:
        res, sup = self.res, self.sup
        res.wall_s = time.monotonic() - self.t0
        res.exit_codes = {n: p.returncode for n, p in sup.procs.items()}
        res.cpu_s = {n: p.cpu_s for n, p in sup.procs.items()}
        if res.monitor_summary is None:
            res.monitor_summary = summary_ready(res.summary_path, self.t0_wall)
        rec = sup.procs.get(RECORDER)
        if rec is None:
            res.bag_error = "none recorded: bag_recorder did not start"
        elif not rec.stopped_cleanly():
            why = rec.last_error()
            res.bag_error = f"bag_recorder ended with {describe_exit(rec.returncode)}" + (f": {why}" if why else "")
            res.failure = res.failure or res.bag_error
        if res.interrupted and not (res.record.is_dir() and holds_bag(res.record)):
            res.bag_error = "none recorded: the run was interrupted before bag_recorder opened the bag"
        elif rec is not None:
            read_back(self.opts, res)
        taint = runbag.tainted(self.opts.play) if self.opts.play else None
        if taint:           # its foreign messages were refused when it was recorded: say so
            res.warnings.append(f"the played bag {self.opts.play} is tainted: foreign messages were seen on "
                                f"{', '.join(taint['topics'])} while it was recorded")
        for name, code in res.exit_codes.items():
            if code == EXIT_INCOMPLETE and not any(x.startswith(f"{name}") for x in res.incomplete):
                res.incomplete.append(f"{name}: ended with exit status {EXIT_INCOMPLETE} (input samples missing)")
        timing(res, self.t_sim_done, self.cpu_done, self.machine_done, self.cpu_hist)
        if any(c is not None and c < 0 for c in res.exit_codes.values()):      # killed: their DDS files stay
            res.shm_removed = clean_dead_segments(self.t0_wall - 1.0)
        res.ok = res.failure is None
        write_summary(res)
        return res
