"""``ssins bag``: look at, repair and play rosbag2 bags.

* ``ssins bag info BAG``: topics, types, counts, time span, the stored scenario's name and run id;
* ``ssins bag repair BAG [--out NEW] [--discard-original]``: rebuild the index of a bag whose
  recording was interrupted (:mod:`space_stable_ins.bags.repair`);
* ``ssins bag play BAG [--topics ...] [--rate R | --lockstep]``: the ``bag_play`` node, in this process.
"""

import math
import os
import sys

from .. import checks

#: ``ssins bag repair`` refuses a bag written to more recently (the recorder flushes every 1 s)
IDLE_S = 3.0


def add_parser(subparsers):
    p = subparsers.add_parser("bag", help="rosbag2 bags: info, repair an interrupted recording, play")
    sub = p.add_subparsers(dest="bag_command", required=True)

    i = sub.add_parser("info", help="topics, types, counts, duration, the stored scenario and run id")
    i.add_argument("bag", help="rosbag2 directory, .mcap, .db3 or ROS 1 .bag")
    i.set_defaults(func=run_info)

    r = sub.add_parser("repair", help="rebuild metadata.yaml and the MCAP summary of a bag whose recording was "
                       "interrupted (the rosbag2 reindex); never destroys data",
                       description="Rebuild the index of an unclosed bag from what its storage holds: whole "
                       "MCAP chunks are kept, a truncated last record is dropped; sqlite3 keeps every committed "
                       "transaction. The repaired bag is verified (re-read with rosbags) before it replaces the "
                       "original, which is kept as BAG.orig unless --discard-original.")
    r.add_argument("bag", help="the bag directory (or its .mcap / .db3 file)")
    r.add_argument("--out", default=None, help="write the repaired bag here instead (the original stays as it is)")
    r.add_argument("--discard-original", action="store_true",
                   help="remove the original once the repaired bag verified (default: keep it as BAG.orig)")
    r.add_argument("--force", action="store_true",
                   help=f"repair even if the storage was written to in the last {IDLE_S:g} s (a live recording?)")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=run_repair)

    pl = sub.add_parser("play", help="publish a recorded bag's topics (the bag_play node, in this process)",
                        description="Publish the bag's topics in bag order with their recorded bytes, sim time on "
                        "/clock; --rate R paces bag time at R x wall time (0: as fast as possible), --lockstep "
                        "uses the simulator's credit window (the consumers ack each sample: nothing is dropped). "
                        "Exit status: the node's.")
    pl.add_argument("bag")
    pl.add_argument("--topics", nargs="+", default=None,
                    help="topics to play (default: the scenario, IMU, gimbal angles and truth topics)")
    pace = pl.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=None, help="bag time per wall time (default 1; 0: no pacing)")
    pace.add_argument("--lockstep", action="store_true", help="credit-window flow control on /ssins/imu")
    pl.add_argument("--consumers", nargs="+", default=None,
                    help="lockstep: the nodes whose acks gate the samples (default mechanization, error_monitor, "
                         "bag_recorder)")
    pl.add_argument("--window-samples", type=int, default=None, help="lockstep: credit window (default 200)")
    pl.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    pl.set_defaults(func=run_play)
    return p


def run_info(args):
    from ..bags import runbag
    checks.input_path(args.bag, "BAG")
    s = runbag.summary(args.bag)
    print(f"{s.path}: {len(s.topics)} topics, {s.total} messages"
          + (f", {s.duration_s:.3f} s (bag time {s.first_ns * 1e-9:.3f} .. {s.last_ns * 1e-9:.3f} s)"
             if s.first_ns is not None else ""))
    width = max((len(t) for t in s.topics), default=0)
    twidth = max((len(i.msgtype or "") for i in s.topics.values()), default=0)
    for name, info in sorted(s.topics.items()):
        print(f"  {name:<{width}}  {info.msgtype or '(several types)':<{twidth}}  {info.count:>10}")
    if s.scenario_name is not None:
        print(f"scenario: {s.scenario_name}")
    elif s.scenario_problem:
        print(f"scenario: not usable ({s.scenario_problem})")
    else:
        print("scenario: none stored")
    print(f"run id: {s.run_id or 'none stored'}")
    return 0


def run_repair(args):
    from ..bags import repair
    from ..progress import Progress
    bars = {}

    def progress(label, fraction):
        bars.setdefault(label, Progress(f"repair: {label}"))(fraction)
    checks.input_path(args.bag, "BAG")
    if args.out is not None:
        checks.new_bag(args.out, "--out")
    rep = repair.repair(args.bag, out=args.out, discard_original=args.discard_original,
                        progress=None if args.quiet else progress, idle_s=0.0 if args.force else IDLE_S)
    if rep.intact:
        print(f"{rep.bag}: closed and readable, nothing to repair ({sum(rep.counts.values())} messages)")
        return 0
    print(f"repaired {rep.bag} ({rep.storage}, {len(rep.files)} file{'s' if len(rep.files) != 1 else ''}): "
          f"{rep.total} messages recovered -> {rep.output}")
    width = max((len(t) for t in rep.counts), default=0)
    twidth = max((len(t or "") for t in rep.types.values()), default=0)
    for topic, n in sorted(rep.counts.items()):
        print(f"  {topic:<{width}}  {rep.types.get(topic) or '':<{twidth}}  {n:>10}")
    for line in rep.dropped:
        print(f"dropped: {line}")
    if rep.restored:
        print(f"restored custom_data: {', '.join(rep.restored)}")
    print("verified: re-read with rosbags, every topic's count matches the scan")
    if rep.original is not None and rep.output != rep.original:
        print(f"original kept at {rep.original}" + ("" if args.out else " (remove it when satisfied)"))
    return 0


def play_argv(args):
    """ROS arguments of the bag_play node for ``ssins bag play``."""
    from pathlib import Path

    from ..graph.runner import node_argv
    params = {"bag": str(Path(args.bag).resolve()), "pacing": "lockstep" if args.lockstep else "rate"}
    if args.rate is not None:
        params["rate"] = float(args.rate)
    for key, value in (("topics", args.topics), ("consumers", args.consumers),
                       ("window_samples", args.window_samples)):
        if value is not None:
            params[key] = value
    return node_argv(["bag_play"], params)


def run_play(args):
    from ..cli import CommandError
    if args.rate is not None and not (args.rate >= 0 and math.isfinite(args.rate)):
        raise CommandError(f"--rate must be a finite number >= 0, got {args.rate}")
    checks.input_path(args.bag, "BAG")
    from ..bags.reader import bag_topics
    bag_topics(args.bag)                  # a bag that does not open: BagError now, before the node starts
    if args.window_samples is not None and args.window_samples < 1:
        raise CommandError(f"--window-samples must be >= 1, got {args.window_samples}")
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            raise CommandError(f"--domain-id must be in 0..232, got {args.domain_id}")
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from ..nodes import bag_play
    status = bag_play.main(args=play_argv(args))
    sys.stdout.flush()
    return status
