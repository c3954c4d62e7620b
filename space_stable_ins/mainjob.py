"""The main job (``make run`` = ``ssins run-default``): the users' question - the 7-day error - answered for
config/default.yaml, and the node graph checked against it.

1. the scenario for 168 h through the batch engine, as a bag (``<out>/default_168h.mcap``) and the 7-day
   error plot with Eq. (12)/(14) (``<out>/default_168h_errors.png``);
2. a short lockstep run of the same scenario through the node graph, as a bag (``<out>/default_graph.mcap``);
3. ``ssins compare`` of the two bags (``<out>/compare_errors.png``, ``<out>/compare_differences.png``,
   ``<out>/compare.json``).
The result (``<out>/default_summary.json``) is the 7-day figure and the graph-vs-batch agreement.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import compare as cmp_mod
from . import runs
from .bags import runbag
from .core import scenario, units
from .resources import config_path

if TYPE_CHECKING:
    from collections.abc import Callable

#: graph vs batch on the same scenario (test_graph.py, test_compare.py): 1e-6 nmile; measured about 1e-9
TOLERANCE_NMI = 1e-6


@dataclass
class MainJobResult:
    ok: bool
    failure: str | None
    scenario_file: str
    batch_summary: dict[str, float] | None = None
    batch_bag: dict[str, Any] | None = None
    graph_ok: bool = False
    graph_status: str = ""
    graph_report: str = ""
    graph_bag: str | None = None
    comparison: cmp_mod.Comparison | None = None
    agreement_nmi: float | None = None
    plots: list = field(default_factory=list)
    summary_path: Path | None = None
    wall_s: dict = field(default_factory=dict)


def _say(text):
    print(text, flush=True)


def _clear(paths):
    """Remove a previous run's outputs (bags only if they are bags)."""
    from .bags.writer import is_bag_dir
    for p in paths:
        p = Path(p)
        if p.is_dir() and (is_bag_dir(p) or p.name.endswith("_logs")):
            shutil.rmtree(p)
        elif p.is_file():
            p.unlink()


def main_job(out_dir: str | Path = "out", *, hours: float = 168.0, graph_hours: float = 0.05, storage: str = "mcap",
             domain_id: int | None = None, scenario_file: str | Path | None = None,
             say: Callable[[str], None] = _say) -> MainJobResult:
    """Run the three steps; returns a :class:`MainJobResult` (``ok``: graph OK and within TOLERANCE_NMI)."""
    from .graph.runner import GraphError, GraphOptions, format_report, run_graph
    from .plots import plot_error_series
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenario_file = str(scenario_file or config_path("default.yaml"))
    suffix = "mcap" if storage == "mcap" else "db3"
    batch_bag, graph_bag = out / f"default_168h.{suffix}", out / f"default_graph.{suffix}"
    _clear([batch_bag, graph_bag, runbag.counts_path(batch_bag), runbag.counts_path(graph_bag),
            out / "default_graph_logs", out / "compare.json", out / "default_summary.json"])
    res = MainJobResult(ok=False, failure=None, scenario_file=scenario_file, summary_path=out / "default_summary.json")
    scn = scenario.load(scenario_file).with_changes(duration_h=float(hours))

    say(f"[1/3] batch engine: {scenario_file} for {hours:g} h -> {batch_bag}")
    t0 = time.perf_counter()
    bres, res.batch_bag = runs.run_batch(scn, str(batch_bag), storage=storage, force=True, out=say)
    res.batch_summary = bres.summary()
    res.wall_s["batch"] = time.perf_counter() - t0
    say(runs.format_bag(res.batch_bag))  # type: ignore[arg-type]  # not a gap: a bag is written (record given)
    png = plot_error_series(out / "default_168h_errors.png", runbag.error_series(batch_bag),
                            title=f"{scn.name}: position error over {hours:g} h (batch engine, read from its bag)",
                            label="batch engine (bag /ssins/error/position)")
    res.plots.append(Path(png))

    say(f"\n[2/3] node graph: the same scenario for {graph_hours:g} h (lockstep, 5 processes) -> {graph_bag}")
    t0 = time.perf_counter()
    try:
        opts = GraphOptions(scenario_file=scenario_file, hours=float(graph_hours), record=str(graph_bag),
                            storage=storage, domain_id=domain_id, summary=str(out / "default_graph_summary.json"),
                            log_dir=str(out / "default_graph_logs"), force=True)
        g = run_graph(opts, out=_Writer(say))  # type: ignore[arg-type]  # not a gap: run_graph only writes and flushes
    except GraphError as exc:
        res.failure = f"node graph: {exc}"
        return _finish(res, t_start)
    res.wall_s["graph"] = time.perf_counter() - t0
    res.graph_ok, res.graph_status, res.graph_report = g.ok, g.status, format_report(g)
    res.graph_bag = str(g.record)
    say(f"ssins graph: {g.status} ({g.n_samples} IMU samples, {res.wall_s['graph']:.0f} s)")
    if not g.ok:
        res.failure = f"node graph: {g.status}"
        say(res.graph_report)
        return _finish(res, t_start)

    say("\n[3/3] ssins compare: the graph bag against the batch bag")
    t0 = time.perf_counter()
    cmp = cmp_mod.compare([batch_bag, graph_bag])
    res.plots += cmp_mod.write_plots(cmp, out, "compare")
    (out / "compare.json").write_text(json.dumps(cmp.as_json(), indent=1, allow_nan=False) + "\n")
    res.comparison = cmp
    res.wall_s["compare"] = time.perf_counter() - t0
    say(cmp_mod.format_report(cmp))
    res.agreement_nmi = cmp.largest["max_radial_nmi"] if cmp.largest else None
    if res.agreement_nmi is None:
        res.failure = "the graph and the batch run have no common time span"
    elif not res.agreement_nmi < TOLERANCE_NMI:
        res.failure = (f"graph and batch differ by {res.agreement_nmi:.3g} nmile "
                       f"(tolerance {TOLERANCE_NMI:g} nmile)")
    return _finish(res, t_start)


class _Writer:
    """A file-like ``out`` for run_graph that forwards whole lines to ``say``."""

    def __init__(self, say):
        self.say, self.buf = say, ""

    def write(self, text):
        self.buf += text
        while "\n" in self.buf:
            line, self.buf = self.buf.split("\n", 1)
            self.say(line)

    def flush(self):
        pass


def _finish(res, t_start):
    res.wall_s["total"] = time.perf_counter() - t_start
    res.ok = res.failure is None
    d = res.comparison.diffs[0] if res.comparison is not None and res.comparison.diffs else None
    data = {"kind": "run-default", "ok": res.ok, "failure": res.failure, "scenario_file": res.scenario_file,
            "batch": res.batch_summary, "batch_bag": res.batch_bag, "graph_bag": res.graph_bag,
            "graph_status": res.graph_status, "agreement_nmi": res.agreement_nmi,
            "agreement": cmp_mod.public(d) if d else None,
            "tolerance_nmi": TOLERANCE_NMI, "plots": [str(p) for p in res.plots], "wall_s": res.wall_s,
            "rows": res.comparison.rows() if res.comparison is not None else []}
    res.summary_path.write_text(json.dumps(cmp_mod.jsonable(data), indent=1, allow_nan=False) + "\n")
    return res


def format_result(res: MainJobResult) -> str:
    """The short readable answer."""
    lines = ["", "=" * 78]
    s = res.batch_summary
    if s:
        lines.append(f"7-day error of {Path(res.scenario_file).name} (the paper's error budget at 40 deg N, "
                     f"batch engine, {s['duration_h']:g} h):")
        lines.append(f"  max radial {s['max_radial_nmi']:.3f} nmile (latitude {s['max_lat_nmi']:.3f}, "
                     f"east {s['max_lon_nmi']:.3f}) -> 1 nmile per {s['hours_per_nmile']:.1f} hours")
    if res.agreement_nmi is not None:
        d = res.comparison.diffs[0]  # type: ignore[union-attr]  # not a gap: set with agreement_nmi
        verdict = "agree" if res.agreement_nmi < TOLERANCE_NMI else "DISAGREE"
        lines.append(f"node graph vs batch engine: {verdict} to {res.agreement_nmi:.2g} nmile over their common "
                     f"{d['common_span_h'] * units.HOUR / 60:.3g} min (every {d['interval_s']:g} s; tolerance "
                     f"{TOLERANCE_NMI:g} nmile)")
    if res.plots:
        lines.append("plots:")
        what = {"default_168h_errors.png": "the 7-day latitude / east error with Eq. (12)/(14)",
                "compare_errors.png": "both runs overlaid (right: the graph run's span)",
                "compare_differences.png": "graph minus batch over the common span"}
        for p in res.plots:
            lines.append(f"  {p!s:<32} {what.get(Path(p).name, '')}")
    bags = [b for b in ((res.batch_bag or {}).get("path"), res.graph_bag) if b]
    if bags:
        lines.append("bags: " + ", ".join(bags) + f"; summary {res.summary_path}")
    w = res.wall_s
    lines.append(f"wall time {w.get('total', 0):.0f} s (batch {w.get('batch', 0):.0f} s, graph "
                 f"{w.get('graph', 0):.0f} s, compare {w.get('compare', 0):.0f} s)")
    lines.append("OK" if res.ok else f"FAILED: {res.failure}")
    return "\n".join(lines)
