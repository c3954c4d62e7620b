"""``ssins graph``: the node graph as separate supervised processes, recorded to a bag."""

import sys

from ..cli import CommandError


def add_parser(subparsers):
    p = subparsers.add_parser(
        "graph", help="run the ROS 2 node graph (5 processes) on a scenario, recording a bag",
        description="Start sensor_simulator, gimbal_controller, mechanization, error_monitor and "
                    "bag_recorder as separate processes (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), "
                    "supervise them, print the error summary and plot the errors read back from the bag.")
    p.add_argument("--scenario", required=True, help="scenario YAML (e.g. config/default.yaml)")
    p.add_argument("--hours", type=float, default=None, help="duration override (h)")
    p.add_argument("--record", required=True, help="bag to write (a rosbag2 directory; must not exist)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID for the graph (default: derived from the pid, 20..79)")
    p.add_argument("--imu-rate", type=float, default=None, help="IMU rate override (Hz)")
    p.add_argument("--nav-rate", type=float, default=None, help="navigation rate override (Hz)")
    p.add_argument("--plot", default=None, help="PNG of latitude/longitude error vs time (read from the bag)")
    p.add_argument("--summary", default=None, help="summary JSON (default <record>.summary.json)")
    p.add_argument("--log-dir", default=None, help="node logs (default <record>.logs/)")
    p.add_argument("--force", action="store_true", help="replace an existing bag at --record")
    p.add_argument("--dds-profile", default="auto",
                   help="Fast DDS XML for the nodes: auto (FASTRTPS_DEFAULT_PROFILES_FILE if set, else tuned), "
                        "tuned (20 ms heartbeats: see graph.runner.FAST_DDS_PROFILE), none, or a file")
    p.add_argument("--replay", choices=("auto", "on", "off"), default="auto",
                   help="raw-data replay (Sect. 5.2): start bag_replay and run the simulator with use_replay "
                        "(auto: when the scenario has a replay: mapping)")
    p.add_argument("--stall-timeout", type=float, default=60.0,
                   help="give up when sim time does not advance for this long (s)")
    p.set_defaults(func=run)
    return p


def options_from_args(args, **extra):
    from ..graph.runner import GraphOptions
    return GraphOptions(scenario_file=args.scenario, record=args.record, hours=args.hours,
                        storage=args.storage, domain_id=args.domain_id, imu_rate=args.imu_rate,
                        nav_rate=args.nav_rate, plot=args.plot, summary=args.summary,
                        log_dir=args.log_dir, force=args.force, stall_timeout=args.stall_timeout,
                        dds_profile=args.dds_profile, replay=args.replay, **extra)


def execute(opts, out=None):
    """Run the graph with ``opts`` and print the report; exit status 0 ok, 1 failed, 130 interrupted."""
    from ..graph.runner import GraphError, format_report, run_graph
    out = out or sys.stdout
    try:
        res = run_graph(opts, out=out)
    except GraphError as exc:
        raise CommandError(str(exc)) from None
    out.write(format_report(res) + "\n")
    out.flush()
    if res.ok:
        return 0
    return 130 if res.failure and res.failure.startswith("interrupted") else 1


def run(args):
    return execute(options_from_args(args))
