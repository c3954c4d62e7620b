"""``ssins run SCENARIO [--record OUT.mcap]``: the batch engine on a scenario file, with a summary, CSV and
PNG, and optionally a rosbag2 bag with the node graph's result topics (bags/batchbag.py)."""

import argparse

from .. import checks
from ..cli import CommandError
from . import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("run", help="run a scenario through the batch engine")
    p.add_argument("scenario", help="scenario YAML file, or the name of a shipped one (default, paper_168h, ...)")
    p.add_argument("--hours", type=float, help="override duration_h")
    p.add_argument("--seed", type=int, help="override the random seed")
    p.add_argument("--horizontal-damping", action="store_true", help="switch on level velocity damping")
    p.add_argument("--out", default="out", help="output directory (CSV, PNG)")
    p.add_argument("--record", default=None, metavar="BAG",
                   help="also write the run as a rosbag2 bag (a directory) with the graph's nav/truth/error topics")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default=None,
                   help="bag storage (default: sqlite3 if BAG ends in .db3, else mcap)")
    p.add_argument("--force", action="store_true", help="replace an existing bag at --record")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
    import numpy as np  # here, not at import: `ssins --help` imports every command's module

    from .. import runs
    from ..core import scenario
    out = checks.output_dir(args.out, "--out")
    if args.record is not None:
        checks.new_bag(args.record, "--record", args.force)
    if args.hours is not None:
        checks.hours(args.hours, "--hours")
    if args.seed is not None and args.seed < 0:
        raise CommandError(f"--seed must be >= 0, got {args.seed}")
    scn = scenario.load(args.scenario)
    changes = {}
    if args.hours is not None:
        changes["duration_h"] = args.hours
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.horizontal_damping:
        changes["damping"] = dict(scn.raw.get("damping") or {}, horizontal=True)
    if changes:
        scn = scn.with_changes(**changes)
    checks.batch_memory(scn)
    try:
        res, bag = runs.run_batch(scn, args.record, storage=args.storage, force=args.force)
    except runs.RunError as exc:
        raise CommandError(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)
    csv = out / f"{scn.name}_errors.csv"
    np.savetxt(csv, np.column_stack([res.t, res.lat_err_nmi, res.lon_err_nmi,
                                     res.analytic_lat_nmi, res.analytic_lon_nmi]),
               delimiter=",", header="t_s,lat_err_nmi,east_err_nmi,analytic_lat_nmi,analytic_east_nmi",
               comments="")
    from ..plots import plot_errors
    png = plot_errors(out / f"{scn.name}_errors.png", res.t, res.lat_err_nmi, res.lon_err_nmi,
                      analytic=(res.analytic_lat_nmi, res.analytic_lon_nmi),
                      title=f"{scn.name}: position error (batch engine)")
    print(format_summary(res.summary()))
    print(f"wrote {csv}\nwrote {png}")
    if bag:
        print(runs.format_bag(bag))


def format_summary(s: dict) -> str:
    return (f"after {s['duration_h']:.2f} h: max |latitude error| {s['max_lat_nmi']:.4f} nmile, "
            f"max |longitude (east) error| {s['max_lon_nmi']:.4f} nmile, max radial {s['max_radial_nmi']:.4f} "
            f"nmile -> accuracy 1 nmile per {s['hours_per_nmile']:.1f} h")
