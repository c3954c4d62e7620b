"""``ssins attribute RUN|SCENARIO``: which error source eats the budget (parts, residual, stacked plot)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from .. import checks
from ..cli import CommandError
from ..progress import Progress
from ..resources import scenario_path, shipped_scenarios
from . import Subparsers

if TYPE_CHECKING:
    from ..core.scenario import Scenario


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("attribute", help="split a run's position error into the contribution of each error source",
                       description="RUN is a scenario YAML (batch run) or a run's bag (ssins graph --record or "
                                   "ssins run --record): its stored scenario and its recorded error are used.")
    p.add_argument("run", help="scenario YAML (or a shipped scenario's name) or a run's rosbag2 bag "
                               "(directory / .mcap / .db3)")
    p.add_argument("--method", choices=("sim", "eq14"), default="sim",
                   help="sim: single-source batch runs (default); eq14: Eq. (12)/(14) for the constant terms")
    p.add_argument("--hours", type=float, help="override duration_h (scenario files only)")
    p.add_argument("--json", metavar="FILE", help="write the study as JSON (kind 'attribution')")
    p.add_argument("--out", default="out", help="directory for the PNGs")
    p.set_defaults(func=run)


def _is_bag(path):
    return (path.is_dir() and (path / "metadata.yaml").exists()) or path.suffix in (".mcap", ".db3", ".bag")


def load_run(path: str | Path, hours: float | None = None) -> tuple[Scenario, tuple | None]:
    """(scenario, recorded (t, lat, lon) or None) of a scenario file or a bag."""
    from ..core import scenario  # here, not at import: `ssins --help` imports every command's module
    path = scenario_path(path)
    try:
        exists = path.exists()
    except (OSError, ValueError):
        exists = True                        # checks.input_path names the problem
    if not exists:
        raise CommandError(f"{path}: no such scenario file or bag; the shipped scenarios, by name: "
                           + ", ".join(shipped_scenarios()))
    checks.input_path(path, "RUN")
    if hours is not None:
        checks.hours(hours, "--hours")
    if _is_bag(path):
        from ..bags import runbag  # errors are BagError, printed by cli.main
        scn = scenario.loads(runbag.scenario_text(path))
        s = runbag.error_series(path)
        if hours is not None:
            raise CommandError("--hours applies to scenario files only (a bag's duration is what was recorded)")
        if len(s["t"]) < 2:
            raise CommandError(f"bag {path} holds no /ssins/error/position series")
        scn = scn.with_changes(duration_h=float(s["t"][-1]) / 3600.0)
        return scn, (s["t"], s["lat"], s["lon"])
    scn = scenario.load(path)
    if hours is not None:
        scn = scn.with_changes(duration_h=hours)
    checks.batch_memory(scn)
    return scn, None


def run(args: argparse.Namespace) -> None:
    from ..report import plots
    from ..studies import attribution
    checks.output_dir(args.out, "--out")
    if args.json is not None:
        checks.output_file(args.json, "--json")
    scn, full = load_run(args.run, args.hours)
    res, t, parts, e_full, residual = attribution.attribute(scn, args.method, full,
                                                            progress=Progress(f"attribute {scn.name}"))
    print(attribution.format_table(res))
    out = Path(args.out)
    title = f"{scn.name}: contributions to the position error ({args.method})"
    res["plots"] = [plots.attribution_stack(out / f"{scn.name}_attribution.png", t, parts, e_full, residual, title),
                    plots.attribution_shares(out / f"{scn.name}_attribution_shares.png", res["rows"],
                                             f"{scn.name}: share of the mean-square radial error")]
    for png in res["plots"]:
        print(f"wrote {png}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2, default=float))
        print(f"wrote {args.json}")
