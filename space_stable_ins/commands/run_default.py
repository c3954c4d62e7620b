"""``ssins run-default``: the README's main job (space_stable_ins/mainjob.py) - the default scenario's 7-day
error through the batch engine as a bag, a short node-graph run of it as a bag, and ``ssins compare`` of
the two; PNGs, bags and a summary in out/.  A previous run's outputs in out/ are replaced."""

import argparse

from .. import checks
from ..cli import CommandError
from . import Subparsers


def add_parser(subparsers: Subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("run-default", help="the main job: the 7-day error of config/default.yaml (batch "
                              "engine, 168 h) checked against a short node-graph run; bags, PNGs, summary in out/")
    p.add_argument("--out", default="out", help="output directory (default out/)")
    p.add_argument("--hours", type=float, default=168.0, help="batch run length (default 168 h)")
    p.add_argument("--graph-hours", type=float, default=0.05, help="node-graph run length (default 0.05 h)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the graph (default: an exported ROS_DOMAIN_ID, else a free domain)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..core import scenario
    from ..graph.domain import DomainError, explicit_domain
    from ..mainjob import format_result, main_job
    for name in ("hours", "graph_hours"):
        checks.hours(getattr(args, name), f"--{name.replace('_', '-')}")
    checks.output_dir(args.out, "--out")
    try:
        explicit_domain(args.domain_id)
    except DomainError as exc:
        raise CommandError(str(exc)) from None
    scn = scenario.load("default")
    checks.batch_memory(scn, hours=args.hours)
    checks.graph_disk(scn, args.out, args.graph_hours)
    res = main_job(args.out, hours=args.hours, graph_hours=args.graph_hours, storage=args.storage,
                   domain_id=args.domain_id)
    print(format_result(res), flush=True)
    return 0 if res.ok else 1
