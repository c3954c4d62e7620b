"""The node graph as separate supervised processes: the code path of ``ssins graph``.

:func:`run_graph` checks the options (graph/options.py), leases a free ROS domain (graph/domain.py),
gives the run an id and hands it to :class:`graph.supervision.RunSupervision`: the recorder, the
consumers and the producer (the sensor simulator, or bag play of a recorded run) as console
scripts with ``--ros-args -p ...`` on localhost discovery (graph/launch.py), supervised until the
end; SIGINT/SIGTERM stop it (exit 130 / 143).  The result and its report: report/graph_run.py;
the final line is ``OK``, ``OK with warnings: ...``, ``INCOMPLETE: ...`` or ``FAILED: ...``.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import sys
import threading
from pathlib import Path
from typing import TextIO

from ..report.graph_run import GraphResult, format_report, write_summary
from .domain import DomainError, lease_domain, new_run_id
from .launch import FAST_DDS_PROFILE, graph_env, node_argv, node_specs
from .options import GraphError, GraphOptions, prepare
from .supervision import RunSupervision

__all__ = ["FAST_DDS_PROFILE", "GraphError", "GraphOptions", "GraphResult", "format_report", "graph_env",
           "node_argv", "node_specs", "run_graph"]


def run_graph(opts: GraphOptions, out: TextIO | None = None) -> GraphResult:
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
            _remove_if_empty(record)            # refused before any work: leave nothing behind
            raise GraphError(str(exc)) from None
        try:
            if interrupted:
                res = GraphResult.new(scn, record, summary_path, log_dir, lease.domain, interrupted=interrupted[0],
                                      bag_error="none recorded", failure=f"interrupted "
                                      f"({signal.Signals(interrupted[0]).name}) before the nodes started")
                write_summary(res)
                return res
            return RunSupervision(opts, scn, scenario_file, record, summary_path, log_dir, lease.domain,
                                  new_run_id(scn.raw), say, interrupted).run()
        finally:
            lease.release()


def _remove_if_empty(folder: Path) -> None:
    """Remove the run folder ``prepare`` made if nothing but empty directories is in it."""
    if folder.is_dir() and not any(p.is_file() or p.is_symlink() for p in folder.rglob("*")):
        shutil.rmtree(folder, ignore_errors=True)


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
