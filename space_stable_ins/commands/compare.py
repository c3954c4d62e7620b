"""``ssins compare RUN_A RUN_B [...]``: graph and batch bags side by side (space_stable_ins/compare.py)."""

import argparse
import json
from pathlib import Path

from .. import checks
from ..cli import CommandError
from . import Subparsers


def add_parser(subparsers: Subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compare", help="compare runs (any mix of graph bags and batch bags): errors, scenarios, differences",
        description="One row per run (duration, max and RMS latitude / east / radial error, '1 nmile per N "
                    "hours'), the stored scenarios key by key, and the largest difference of each run from the "
                    "first over their common time span at the coarser output interval; overlay PNGs.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="bags (rosbag2 directories) of ssins graph / ssins run "
                   "--record; the first is the reference")
    p.add_argument("--json", default=None, metavar="FILE", help="write the comparison as JSON")
    p.add_argument("--out", default="out", help="directory of the PNGs (default out/)")
    p.add_argument("--name", default="compare", help="PNG name prefix (default compare: <out>/compare_errors.png, "
                   "<out>/compare_differences.png)")
    p.add_argument("--no-plots", action="store_true", help="no PNGs")
    p.add_argument("--fail-above", type=float, default=None, metavar="NMILE",
                   help="exit status 1 when the largest difference from the reference exceeds this (nmile)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from .. import compare as cmp_mod
    if args.fail_above is not None and not args.fail_above >= 0:
        raise CommandError(f"--fail-above must be >= 0, got {args.fail_above}")
    for path in args.runs:
        checks.input_path(path, "RUN")
    if args.json is not None:
        checks.output_file(args.json, "--json")
    if not args.no_plots:
        checks.output_dir(args.out, "--out")
    try:
        cmp = cmp_mod.compare(args.runs)
    except cmp_mod.CompareError as exc:
        raise CommandError(str(exc)) from None
    if not args.no_plots:
        cmp_mod.write_plots(cmp, args.out, args.name)
    print(cmp_mod.format_report(cmp))
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(cmp.as_json(), indent=1, allow_nan=False) + "\n")
        print(f"wrote {path}")
    big = cmp.largest
    if args.fail_above is not None and big is not None and big["max_radial_nmi"] > args.fail_above:
        print(f"ssins compare: FAILED: {big['run']} differs from {big['reference']} by "
              f"{big['max_radial_nmi']:.3g} nmile > {args.fail_above:g}")
        return 1
    return 0
