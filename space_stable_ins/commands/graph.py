"""``ssins graph``: the node graph as separate supervised processes, recorded to a bag."""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING, Any, TextIO

from .. import checks
from ..cli import CommandError
from . import Subparsers

if TYPE_CHECKING:
    from ..graph.options import GraphOptions

#: the sensor_simulator's own bound on its real_time_factor parameter (nodes/sensor_simulator.py declares it)
REAL_TIME_FACTOR_MAX = 1e6


def add_parser(subparsers: Subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "graph", help="run the ROS 2 node graph (5 processes) on a scenario, recording a bag",
        description="Start sensor_simulator, gimbal_controller, mechanization, error_monitor and "
                    "bag_recorder as separate processes (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), "
                    "supervise them, print the error summary and plot the errors read back from the bag.")
    p.add_argument("--scenario", default=None,
                   help="scenario YAML, or the name of a shipped one (default, paper_168h, ...); default: default; "
                        "with --play: the bag's scenario")
    p.add_argument("--hours", type=float, default=None, help="duration override (h)")
    p.add_argument("--record", default=None,
                   help="bag to write (a rosbag2 directory; must not exist; default out/<scenario>-<time>)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID for the graph (default: an exported ROS_DOMAIN_ID, else a free domain); "
                        "checked to be free either way")
    p.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: credit window, deterministic, as fast as the nodes go (default); "
                        "realtime: the simulator publishes on the wall-clock schedule")
    p.add_argument("--real-time-factor", type=float, default=1.0, help="realtime pacing: sim s per wall s")
    p.add_argument("--play", default=None, metavar="BAG",
                   help="re-run the downstream nodes against a recorded run: bag_play (lockstep) replaces the "
                        "simulator and gimbal controller")
    p.add_argument("--play-topics", nargs="+", default=None, help="topics bag_play publishes (see `ssins bag play`)")
    p.add_argument("--param", action="append", default=[], metavar="NODE.NAME=VALUE",
                   help="a node parameter, e.g. mechanization.max_gap_samples=10 (YAML value; repeatable)")
    p.add_argument("--imu-rate", type=float, default=None, help="IMU rate override (Hz)")
    p.add_argument("--nav-rate", type=float, default=None, help="navigation rate override (Hz)")
    p.add_argument("--plot", default=None, help="PNG of latitude/longitude error vs time (read from the bag)")
    p.add_argument("--summary", default=None, help="summary JSON (default <record>/summary.json)")
    p.add_argument("--log-dir", default=None, help="node logs (default <record>/logs/)")
    p.add_argument("--force", action="store_true", help="replace an existing bag at --record")
    p.add_argument("--dds-profile", default="auto",
                   help="Fast DDS XML for the nodes: auto (FASTRTPS_DEFAULT_PROFILES_FILE if set, else tuned), "
                        "tuned (20 ms heartbeats: see graph.runner.FAST_DDS_PROFILE), none, or a file")
    p.add_argument("--replay", choices=("auto", "on", "off"), default="auto",
                   help="raw-data replay (Sect. 5.2): start bag_replay and run the simulator with use_replay "
                        "(auto: when the scenario has a replay: mapping)")
    p.add_argument("--extra-node", action="append", default=[], metavar="NAME=COMMAND",
                   help="a user's node to run under the same supervision and logs (e.g. "
                        "'myfilter=python3 my_filter.py'; repeatable); its topics are recorded")
    p.add_argument("--stall-timeout", type=float, default=60.0,
                   help="give up when sim time does not advance for this long (s); after the last sample, "
                        "the producer's finish_timeout_s + 10 s if that is longer (it waits that long "
                        "for the consumers' last acks)")
    p.set_defaults(func=run)
    return p


def node_params(items: list[str]) -> dict[str, dict]:
    """``["mechanization.max_gap_samples=10", ...]`` -> {node: {parameter: value}}."""
    import yaml
    out: dict[str, dict] = {}
    for item in items:
        key, sep, value = item.partition("=")
        node, dot, name = key.partition(".")
        if not (sep and dot and node and name):
            raise CommandError(f"--param {item!r}: expected NODE.NAME=VALUE")
        try:
            out.setdefault(node, {})[name] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise CommandError(f"--param {item!r}: bad value ({exc})") from None
    return out


def extra_nodes(items: list[str]) -> dict[str, list[str]]:
    """``["name=command args", ...]`` -> {name: argv}."""
    import shlex
    out = {}
    for item in items:
        name, sep, command = item.partition("=")
        if not (sep and name.strip() and command.strip()):
            raise CommandError(f"--extra-node {item!r}: expected NAME=COMMAND")
        try:
            out[name.strip()] = shlex.split(command)
        except ValueError as exc:
            raise CommandError(f"--extra-node {item!r}: {exc}") from None
    return out


def check_args(args: argparse.Namespace) -> None:
    """The options a run would trip on later (a plot path after the run, a DDS profile in every node),
    checked before :func:`graph.runner.run_graph` starts anything; InputError / CommandError, exit 2."""
    from ..graph.domain import DomainError, explicit_domain
    if args.hours is not None:
        checks.hours(args.hours, "--hours")
    for name in ("imu_rate", "nav_rate", "stall_timeout"):
        if getattr(args, name) is not None:
            checks.positive(getattr(args, name), "--" + name.replace("_", "-"))
    checks.positive(args.real_time_factor, "--real-time-factor", REAL_TIME_FACTOR_MAX,
                    "the sensor_simulator's limit")
    try:
        explicit_domain(args.domain_id)
    except DomainError as exc:
        raise CommandError(str(exc)) from None
    if args.record is not None:
        checks.output_dir(args.record, "--record")
    for option, value in (("--summary", args.summary), ("--plot", args.plot)):
        if value is not None:
            checks.output_file(value, option)
    if args.log_dir is not None:
        checks.output_dir(args.log_dir, "--log-dir")
    if args.play is not None:
        checks.input_path(args.play, "--play")
    if args.dds_profile not in ("auto", "tuned", "none"):
        checks.xml_file(args.dds_profile, "--dds-profile")
    elif args.dds_profile == "auto" and os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        checks.xml_file(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"], "FASTRTPS_DEFAULT_PROFILES_FILE")
    if args.scenario is not None or args.play is None:       # a played bag's scenario is known only from it
        from ..core import scenario
        from ..resources import config_path
        checks.graph_disk(scenario.load(args.scenario or config_path("default.yaml")), args.record or "out",
                          args.hours, args.imu_rate)


def options_from_args(args: argparse.Namespace, **extra: Any) -> GraphOptions:
    from ..graph.runner import GraphOptions
    from ..resources import scenario_path
    scenario_file = None if args.scenario is None else str(scenario_path(args.scenario))
    return GraphOptions(scenario_file=scenario_file, record=args.record, hours=args.hours,
                        storage=args.storage, domain_id=args.domain_id, imu_rate=args.imu_rate,
                        nav_rate=args.nav_rate, plot=args.plot, summary=args.summary,
                        log_dir=args.log_dir, force=args.force, stall_timeout=args.stall_timeout,
                        dds_profile=args.dds_profile, replay=args.replay, pacing=args.pacing,
                        real_time_factor=args.real_time_factor, play=args.play, play_topics=args.play_topics,
                        node_params=node_params(args.param), extra_nodes=extra_nodes(args.extra_node), **extra)


def execute(opts: GraphOptions, out: TextIO | None = None) -> int:
    """Run the graph with ``opts`` and print the report; exit status 0 ok, 1 failed, 130/143 interrupted."""
    from ..graph.runner import GraphError, format_report, run_graph
    out = out or sys.stdout
    try:
        res = run_graph(opts, out=out)
    except GraphError as exc:
        raise CommandError(str(exc)) from None
    out.write(format_report(res) + "\n")
    out.flush()
    return res.exit_status


def run(args: argparse.Namespace) -> int:
    check_args(args)
    return execute(options_from_args(args))
