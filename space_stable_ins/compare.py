"""Runs side by side: any mix of graph bags and batch bags (the same result topics, bags/runbag.py).

Per run: duration, output interval, max and RMS latitude / east / radial error and "1 nmile per
N hours" (``runbag.error_summary``).  Between runs: the stored scenarios key by key, and the
largest difference of each run from the first (the reference) over their common time span, at
the coarser of the two output intervals (on the coarser run's stamps; the finer run taken at
the same stamps, interpolated linearly only where it has none).  No rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from .bags import reader, runbag
from .bags.errors import BagError, TopicNotFoundError
from .core import units

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence

#: what a bag needs to be compared
REQUIRED_TOPICS = (runbag.TOPIC_ERROR_POSITION,)
STAMP_TOL_S = 1e-6


class CompareError(Exception):
    """The runs cannot be compared as asked (message says why)."""


@dataclass
class Run:
    label: str
    path: str
    engine: str                 # "batch", "graph" or "bag" (a bag of neither)
    scenario: dict | None       # the stored scenario mapping (None: none stored)
    series: dict                # runbag.error_series
    summary: dict               # runbag.error_summary
    interval_s: float           # median spacing of the error stamps
    notes: list = field(default_factory=list)

    @property
    def start_s(self) -> float:
        """When the run began: one output interval before its first error stamp (sim time 0 for ssins runs)."""
        return max(0.0, float(self.series["t"][0]) - self.interval_s)

    @property
    def scenario_name(self) -> str:
        return str((self.scenario or {}).get("name", "?"))


def _label(path, taken):
    p = Path(path)
    name = p.name
    for suffix in (".mcap", ".db3", ".bag"):
        if name.endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
    label, i = name, 2
    while label in taken:
        label, i = f"{name}#{i}", i + 1
    return label


def load_run(path: str | Path, label: str | None = None) -> Run:
    """A :class:`Run` from a graph or batch bag; a bag without the needed topics is a
    :class:`TopicNotFoundError` listing the topics it has."""
    topics, custom = reader.bag_info(path)
    missing = [t for t in REQUIRED_TOPICS if t not in topics]
    if missing:
        have = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(topics.items())) or "none"
        raise TopicNotFoundError(f"{path}: not a run bag: it has no {', '.join(missing)} "
                                 f"(geometry_msgs/msg/Vector3Stamped, written by ssins graph and ssins run "
                                 f"--record); topics in the bag: {have}")
    series = runbag.error_series(path)
    if len(series["t"]) < 1:
        raise TopicNotFoundError(f"{path}: {runbag.TOPIC_ERROR_POSITION} has no messages")
    notes = []
    scn = None
    try:
        scn = yaml.safe_load(runbag.scenario_text(path))
        if not isinstance(scn, dict):
            notes.append("stored scenario is not a mapping")
            scn = None
    except BagError:
        notes.append("no scenario stored")
    except yaml.YAMLError:
        notes.append("stored scenario is not valid YAML")
    taint = runbag.parse_tainted(custom.get(runbag.TAINTED_KEY))
    if taint:
        notes.append(f"TAINTED: foreign messages were seen on {', '.join(taint['topics']) or '?'} while it was recorded"
                     + (f" ({taint['reason']})" if taint.get("reason") else ""))
    engine = custom.get(runbag.ENGINE_KEY) or \
        ("graph" if runbag.TOPIC_IMU in topics or runbag.RUN_ID_KEY in custom else "bag")
    t = series["t"]
    interval = float(np.median(np.diff(t))) if len(t) > 1 else float(t[0])
    return Run(label=label or _label(path, ()), path=str(path), engine=engine, scenario=scn, series=series,
               summary=runbag.error_summary(series), interval_s=interval, notes=notes)


def load_runs(paths: Iterable[str | Path]) -> list[Run]:
    taken: set[str]
    runs, taken = [], set()
    for p in paths:
        run = load_run(p, _label(p, taken))
        taken.add(run.label)
        runs.append(run)
    return runs


# ---------------------------------------------------------------- scenarios

def flatten(mapping: Mapping[str, Any] | None, prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; lists stay values."""
    out = {}
    for k, v in (mapping or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _same(a, b):
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return float(a) == float(b)
    return a == b


def scenario_diff(runs: Iterable[Run]) -> list[dict[str, Any]]:
    """[{"key": dotted key, "values": {run label: value (None: absent)}}] of every key whose stored value
    differs between the runs (runs without a stored scenario are left out)."""
    flat = {r.label: flatten(r.scenario) for r in runs if r.scenario is not None}
    keys = []
    for f in flat.values():
        keys += [k for k in f if k not in keys]
    out = []
    for k in keys:
        vals = {label: f.get(k) for label, f in flat.items()}
        first = next(iter(vals.values()))
        if not all(_same(v, first) for v in vals.values()) or any(k not in f for f in flat.values()):
            out.append({"key": k, "values": vals})
    return out


# ---------------------------------------------------------------- differences

def _at(run, grid):
    """(lat, lon) of ``run`` at times ``grid``; interpolated (bool) if some stamp was not in the run."""
    t = run.series["t"]
    i = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    j = np.clip(i - 1, 0, len(t) - 1)
    near = np.where(np.abs(t[j] - grid) < np.abs(t[i] - grid), j, i)
    if np.all(np.abs(t[near] - grid) <= STAMP_TOL_S):
        return run.series["lat"][near], run.series["lon"][near], False
    return np.interp(grid, t, run.series["lat"]), np.interp(grid, t, run.series["lon"]), True


def difference(ref: Run, run: Run) -> dict[str, Any]:
    """``run`` - ``ref`` over their common span at the coarser interval (nmile)."""
    ta, tb = ref.series["t"], run.series["t"]
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    start = max(ref.start_s, run.start_s)
    coarse = ref if ref.interval_s >= run.interval_s else run
    tc = coarse.series["t"]
    grid = tc[(tc >= lo - STAMP_TOL_S) & (tc <= hi + STAMP_TOL_S)]
    out = {"run": run.label, "reference": ref.label, "interval_s": max(ref.interval_s, run.interval_s),
           "common_start_h": start / units.HOUR, "common_end_h": hi / units.HOUR,
           "common_span_h": max(0.0, hi - start) / units.HOUR, "n": len(grid)}
    if len(grid) == 0:
        out.update(max_lat_nmi=None, max_lon_nmi=None, max_radial_nmi=None, t_max_h=None, interpolated=False,
                   t=grid, d_lat=grid, d_lon=grid)
        return out
    a_lat, a_lon, ia = _at(ref, grid)
    b_lat, b_lon, ib = _at(run, grid)
    d_lat, d_lon = b_lat - a_lat, b_lon - a_lon
    radial = np.hypot(d_lat, d_lon)
    k = int(np.argmax(radial))
    out.update(max_lat_nmi=float(np.max(np.abs(d_lat))), max_lon_nmi=float(np.max(np.abs(d_lon))),
               max_radial_nmi=float(radial[k]), t_max_h=float(grid[k] / units.HOUR), interpolated=bool(ia or ib),
               t=grid, d_lat=d_lat, d_lon=d_lon)
    return out


def public(d: Mapping[str, Any]) -> dict[str, Any]:
    """A difference dict without its arrays (for JSON)."""
    return {k: v for k, v in d.items() if k not in ("t", "d_lat", "d_lon")}


@dataclass
class Comparison:
    runs: list[Run]
    diffs: list[dict[str, Any]]     # difference(runs[0], r) for r in runs[1:]
    scenario_diff: list[dict[str, Any]]
    plots: list[Path] = field(default_factory=list)

    @property
    def largest(self) -> dict[str, Any] | None:
        found = [d for d in self.diffs if d["max_radial_nmi"] is not None]
        return max(found, key=lambda d: d["max_radial_nmi"]) if found else None

    def rows(self) -> list[dict[str, Any]]:
        """One flat dict per run."""
        by_run = {d["run"]: d for d in self.diffs}
        out = []
        for r in self.runs:
            s = r.summary
            d = by_run.get(r.label)
            out.append({"run": r.label, "path": r.path, "engine": r.engine, "scenario": r.scenario_name,
                        "n": s["n"], "duration_h": s["duration_h"], "interval_s": r.interval_s,
                        "max_lat_nmi": s["max_lat_nmi"], "max_east_nmi": s["max_lon_nmi"],
                        "max_radial_nmi": s["max_radial_nmi"], "rms_lat_nmi": s["rms_lat_nmi"],
                        "rms_east_nmi": s["rms_lon_nmi"], "rms_radial_nmi": s["rms_radial_nmi"],
                        "final_radial_nmi": s["final_radial_nmi"], "hours_per_nmile": s["hours_per_nmile"],
                        "max_diff_vs_ref_nmi": d["max_radial_nmi"] if d else None,
                        "common_span_h": d["common_span_h"] if d else None,
                        "notes": "; ".join(r.notes)})
        return out

    def max_difference(self) -> dict[str, Any]:
        big = self.largest
        return {"reference": self.runs[0].label, "pairs": [public(d) for d in self.diffs],
                "max_radial_nmi": big["max_radial_nmi"] if big else None,
                "between": [big["reference"], big["run"]] if big else None}

    def as_json(self) -> Any:
        """The comparison as strict-JSON data (inf, e.g. "1 nmile per inf hours" of an error-free run, is null)."""
        return jsonable({"kind": "compare", "rows": self.rows(), "scenario_diff": self.scenario_diff,
                "max_difference": self.max_difference(), "plots": [str(p) for p in self.plots]})


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars as Python numbers and inf/NaN as None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def compare(paths: Sequence[str | Path]) -> Comparison:
    """Load the bags at ``paths`` (at least two) and compare them; returns a :class:`Comparison`."""
    if len(paths) < 2:
        raise CompareError("give at least two runs (graph or batch bags)")
    runs = load_runs(paths)
    diffs = [difference(runs[0], r) for r in runs[1:]]
    return Comparison(runs=runs, diffs=diffs, scenario_diff=scenario_diff(runs))


def write_plots(cmp: Comparison, out_dir: str | Path, name: str = "compare") -> list[Path]:
    """Overlay of the errors and of the differences from the reference; returns the PNG paths."""
    from . import plots
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [plots.plot_compare_errors(out / f"{name}_errors.png", cmp.runs, cmp.diffs)]
    if any(d["n"] for d in cmp.diffs):
        paths.append(plots.plot_compare_differences(out / f"{name}_differences.png", cmp.diffs))
    cmp.plots = [Path(p) for p in paths]
    return cmp.plots


# ---------------------------------------------------------------- text

def _g(v, digits=4):
    if v is None:
        return "-"
    if isinstance(v, float) and not np.isfinite(v):
        return "inf"
    return f"{v:.{digits}g}"


def _interval(s):
    return f"{s:g} s" if s < 120 else f"{s / 60:g} min"


def format_table(cmp: Comparison) -> str:
    head = ["run", "engine", "scenario", "hours", "interval", "max lat", "max east", "max radial", "RMS lat",
            "RMS east", "RMS radial", "1 nmile per", "max |diff| vs ref"]
    lines = [head]
    for row in cmp.rows():
        lines.append([row["run"], row["engine"], row["scenario"], _g(row["duration_h"]), _interval(row["interval_s"]),
                      _g(row["max_lat_nmi"]), _g(row["max_east_nmi"]), _g(row["max_radial_nmi"]),
                      _g(row["rms_lat_nmi"]), _g(row["rms_east_nmi"]), _g(row["rms_radial_nmi"]),
                      _g(row["hours_per_nmile"]) + " h",
                      "(reference)" if row["max_diff_vs_ref_nmi"] is None and row["run"] == cmp.runs[0].label
                      else _g(row["max_diff_vs_ref_nmi"], 3)])
    widths = [max(len(r[i]) for r in lines) for i in range(len(head))]
    text = ["  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
            for r in lines]
    text.insert(1, "  ".join("-" * w for w in widths))
    return "errors in nmile (east = (R_N + h) cos L d_lambda)\n" + "\n".join(text)


def format_report(cmp: Comparison) -> str:
    out = [format_table(cmp)]
    for r in cmp.runs:
        if r.notes:
            out.append(f"note: {r.label}: {'; '.join(r.notes)}")
    if cmp.scenario_diff:
        out.append("scenario differences (key by key):")
        for d in cmp.scenario_diff:
            vals = " | ".join(f"{k} {'(absent)' if v is None else repr(v)}" for k, v in d["values"].items())
            out.append(f"  {d['key']}: {vals}")
    else:
        out.append("scenarios: identical" if all(r.scenario is not None for r in cmp.runs)
                   else "scenarios: identical where stored")
    out.append(f"largest difference from {cmp.runs[0].label} over the common span (at the coarser interval):")
    for d in cmp.diffs:
        if d["n"] == 0:
            out.append(f"  {d['run']}: no common time span")
            continue
        out.append(f"  {d['run']}: {d['common_span_h']:.4g} h in common, {d['n']} points every "
                   f"{_interval(d['interval_s'])}{' (interpolated)' if d['interpolated'] else ''}: "
                   f"max |d lat| {d['max_lat_nmi']:.3g}, max |d east| {d['max_lon_nmi']:.3g}, "
                   f"max radial {d['max_radial_nmi']:.3g} nmile (at {d['t_max_h']:.4g} h)")
    for p in cmp.plots:
        out.append(f"plot {p}")
    return "\n".join(out)
