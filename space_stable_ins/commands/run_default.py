"""``ssins run-default``: the README's main job - the node graph on config/default.yaml.

Records ``<out>/default.mcap`` (a rosbag2 directory), writes
``<out>/default_errors.png`` and ``<out>/default_summary.json`` and prints the
summary.  A previous run's outputs in ``<out>`` are replaced.
"""

from pathlib import Path


def add_parser(subparsers):
    p = subparsers.add_parser("run-default", help="the main job: the node graph on config/default.yaml "
                              "(0.1 h), bag + error plot + summary in out/")
    p.add_argument("--out", default="out", help="output directory (default out/)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: from the pid)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.set_defaults(func=run)
    return p


def run(args):
    from ..graph.runner import GraphOptions
    from ..resources import config_path
    from .graph import execute
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    suffix = "mcap" if args.storage == "mcap" else "db3"
    opts = GraphOptions(scenario_file=str(config_path("default.yaml")), record=str(out / f"default.{suffix}"),
                        storage=args.storage, domain_id=args.domain_id, plot=str(out / "default_errors.png"),
                        summary=str(out / "default_summary.json"), log_dir=str(out / "default_logs"),
                        force=True)
    return execute(opts)
