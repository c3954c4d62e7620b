"""``ssins bag``: look at, repair and play rosbag2 bags.

* ``ssins bag info BAG``: what ``ros2 bag info`` shows (storage, size, start, end, duration, per topic
  type, count and QoS), a verifying read of every MCAP chunk (CRCs), the run's marks (repaired,
  partial, tainted, mixed time bases) and every ssins.* custom_data entry;
* ``ssins bag repair BAG [--out NEW] [--discard-original]``: rebuild the index of a bag whose
  recording was interrupted (:mod:`space_stable_ins.bags.repair`);
* ``ssins bag play BAG [options]``: the ``bag_play`` node, in this process, with the options of
  ``ros2 bag play`` (docs/bag_play.md).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import TYPE_CHECKING, Any

from .. import checks
from . import Subparsers

if TYPE_CHECKING:
    from ..bags.runbag import BagSummary

#: ``ssins bag repair`` refuses a bag written to more recently (the recorder flushes every 1 s)
IDLE_S = 3.0


def add_parser(subparsers: Subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("bag", help="rosbag2 bags: info, repair an interrupted recording, play")
    sub = p.add_subparsers(dest="bag_command", required=True)

    i = sub.add_parser("info", help="storage, size, time span, topics (type, count, QoS), damaged chunks, the run's "
                       "marks (repaired, partial, tainted) and ssins custom data",
                       description="Exit status 2 when a chunk is damaged (`ssins bag repair` drops it).")
    i.add_argument("bag", help="rosbag2 directory, .mcap, .db3 or ROS 1 .bag")
    i.add_argument("--quick", action="store_true", help="no verifying read of the chunks (CRCs): index only")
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

    add_play_parser(sub)
    return p


#: custom_data keys shown on their own lines by ``ssins bag info`` (the rest of ssins.* is printed as it is)
_SHOWN = ("ssins.scenario", "ssins.run_id", "ssins.repair", "ssins.tainted")


def _qos(profiles) -> str:
    """rosbags Qos list -> "reliable keep_last(5000) volatile" ('-' when none is stored)."""
    out = []
    for q in profiles:
        hist = q.history.name.lower()
        out.append(f"{q.reliability.name.lower()} {hist}" + (f"({q.depth})" if hist == "keep_last" else "")
                   + f" {q.durability.name.lower()}")
    return "; ".join(dict.fromkeys(out)) or "-"


def _indented(text, pad="    ") -> list:
    """A custom_data value readably: YAML mappings and lists one entry a line, else the text."""
    import yaml
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = None
    if isinstance(value, (dict, list)):
        text = yaml.safe_dump(value, sort_keys=False, default_flow_style=False, width=100)
    return [pad + line for line in str(text).rstrip().splitlines()]


def info_lines(s: BagSummary) -> list:
    """The lines ``ssins bag info`` prints for a :class:`runbag.BagSummary`."""
    from ..bags import runbag
    lines = [f"Files:             {', '.join(f.name for f in s.files)}",
             f"Bag size:          {s.size_bytes / 2**20:.1f} MiB ({s.size_bytes} bytes)",
             f"Storage id:        {s.storage}",
             f"Duration:          {s.duration_s:.9f} s",
             f"Start:             {runbag.format_time(s.first_ns) if s.first_ns is not None else '-'}",
             f"End:               {runbag.format_time(s.last_ns) if s.last_ns is not None else '-'}",
             f"Messages:          {s.total}",
             "Topic information:"]
    width = max((len(t) for t in s.topics), default=0)
    twidth = max((len(i.msgtype or "") for i in s.topics.values()), default=0)
    for name, info in sorted(s.topics.items()):
        lines.append(f"  {name:<{width}}  {info.msgtype or '(several types)':<{twidth}}  {info.count:>10}  "
                     f"QoS: {_qos(info.qos)}")
    if s.damaged:
        lines += [f"DAMAGED: {d}" for d in s.damaged]
        lines.append(f"  `ssins bag repair {s.path}` keeps the rest and drops these")
    bases = s.time_bases()
    if bases:
        lines.append(f"MIXED TIME BASES: wall-clock stamps on {', '.join(bases['wall clock'])}; sim time on "
                     f"{', '.join(bases['sim time'])} (the bag's duration mixes both)")
    rep = s.repair
    if rep:
        lines.append(f"repaired: {rep.get('repaired', '?')} by {rep.get('by', '?')}"
                     + (" (partial: data was dropped)" if s.partial else ""))
        lines += [f"  dropped: {d}" for d in rep.get("dropped") or []]
        lines += [f"  restored: {d}" for d in rep.get("restored") or []]
    taint = s.tainted
    if taint:
        span = ""
        if "first_ns" in taint and "last_ns" in taint:
            span = f", bag time {int(taint['first_ns']) * 1e-9:.6f} .. {int(taint['last_ns']) * 1e-9:.6f} s"
        lines.append(f"TAINTED: messages that may not be the run's own on {', '.join(taint['topics']) or '?'}"
                     f"{span}" + (f" ({taint['reason']})" if taint.get("reason") else "")
                     + (f" {taint['raw']!r}" if "raw" in taint else ""))
    if s.scenario_name is not None:
        lines.append(f"scenario: {s.scenario_name}")
    elif s.scenario_problem:
        lines.append(f"scenario: not usable ({s.scenario_problem})")
    else:
        lines.append("scenario: none stored")
    lines.append(f"run id: {s.run_id or 'none stored'}")
    for key in sorted(s.custom):
        if key.startswith("ssins.") and key not in _SHOWN:
            lines.append(f"{key}:")
            lines += _indented(s.custom[key])
    return lines


def run_info(args: argparse.Namespace) -> int:
    from ..bags import runbag
    from ..bags.errors import BagTruncatedError
    checks.input_path(args.bag, "BAG")
    try:
        s = runbag.summary(args.bag, verify=not args.quick)
    except BagTruncatedError:
        partial = runbag.unclosed_summary(args.bag)
        if partial is not None:         # what the interrupted recording holds, then the one error line
            print(f"{partial.path}: PARTIAL: not closed; what its whole chunks hold:")
            print("\n".join(info_lines(partial)))
            sys.stdout.flush()
        raise
    print(f"{s.path}:")
    print("\n".join(info_lines(s)))
    return 2 if s.damaged else 0


def run_repair(args: argparse.Namespace) -> int:
    from ..bags import repair
    from ..progress import Progress
    bars: dict[str, Any] = {}

    def progress(label, fraction):
        bars.setdefault(label, Progress(f"repair: {label}"))(fraction)
    checks.input_path(args.bag, "BAG")
    if args.out is not None:
        checks.new_bag(args.out, "--out")
    rep = repair.repair(args.bag, out=args.out, discard_original=args.discard_original,
                        progress=None if args.quiet else progress, idle_s=0.0 if args.force else IDLE_S)
    if rep.intact:
        print(f"{rep.bag}: closed, readable and every chunk checks out: nothing to repair "
              f"({sum(rep.counts.values())} messages)")
        return 0
    if rep.damaged_closed:
        print(f"{rep.bag}: closed, but chunks of it are damaged: dropping them")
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


BARE = "bare"              # ``--clock`` without a value


class _BareClock(argparse.Action):
    """``--clock [HZ]``: HZ, or :data:`BARE` when given alone (the default rate, which is already on)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, BARE if values is None else values)


def add_play_parser(sub: Subparsers) -> None:
    """``ssins bag play``: the options of ``ros2 bag play`` (Jazzy) that replay needs, plus ours (docs/bag_play.md)."""
    pl = sub.add_parser("play", help="publish a recorded bag's topics (the bag_play node, in this process)",
                        description="Publish the bag's topics in bag order with their recorded bytes, sim time on "
                        "/clock, after their subscribers matched; -r/--rate R paces bag time at R x wall time "
                        "(0: as fast as possible), --lockstep uses the simulator's credit window (the consumers ack "
                        "each sample: nothing is dropped). Prints a report of drops and gaps per topic and announces "
                        "the end on /ssins/flow/end. Keys: space pause / resume, right arrow next message, up / down "
                        "arrow rate. Exit status: the node's (0 done, 1 runtime error, 2 bad option, 130 SIGINT). "
                        "docs/bag_play.md: each option and how it differs from ros2 bag play.")
    pl.add_argument("bag")
    sel = pl.add_argument_group("topics (rosbag2's rule: (--topics or --regex) minus the excluded)")
    sel.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                     help="topics to play (default: the scenario, IMU, gimbal angles and truth topics)")
    sel.add_argument("--all-topics", action="store_true", help="every topic of the bag (ros2 bag play's default)")
    sel.add_argument("-e", "--regex", default=None, help="also play the topics whose whole name matches")
    sel.add_argument("--exclude-topics", "--exclude", nargs="+", default=None, metavar="TOPIC",
                     dest="exclude_topics", help="topics not to play")
    sel.add_argument("-x", "--exclude-regex", default=None, help="do not play the topics whose whole name matches")
    sel.add_argument("-m", "--remap", nargs="+", default=None, metavar="OLD:=NEW",
                     help="publish topic OLD as NEW (ROS remapping rules)")
    when = pl.add_argument_group("what and when")
    pace = when.add_mutually_exclusive_group()
    pace.add_argument("-r", "--rate", type=float, default=None, help="bag time per wall time (default 1; 0: no "
                      "pacing)")
    pace.add_argument("--lockstep", action="store_true", help="credit-window flow control on /ssins/imu")
    when.add_argument("-l", "--loop", action="store_true", help="start again at the start after the end, until "
                      "stopped (Ctrl-C or the ~/stop service)")
    when.add_argument("--start-offset", type=float, default=None, metavar="S",
                      help="start S seconds after the bag's first message")
    when.add_argument("--playback-duration", type=float, default=None, metavar="S",
                      help="play S bag seconds from the start (< 0: no limit)")
    until = when.add_mutually_exclusive_group()
    until.add_argument("--playback-until", "--playback-until-sec", type=float, default=None, metavar="T",
                       dest="playback_until", help="play the messages up to bag time T (s)")
    until.add_argument("--playback-until-nsec", type=int, default=None, metavar="NS",
                       help="the same in ns")
    when.add_argument("-d", "--delay", type=float, default=None, metavar="S", help="wait S wall seconds before "
                      "playing (at each loop)")
    when.add_argument("--clock", type=float, nargs="?", action=_BareClock, default=None, metavar="HZ",
                      help="/clock messages per second (default 100; a bare --clock keeps it; 0: no /clock)")
    when.add_argument("-p", "--start-paused", action="store_true", help="start paused (resume: space or ~/resume)")
    when.add_argument("--disable-keyboard-controls", action="store_true", help="no keys on the terminal")
    when.add_argument("--restamp", action="store_true", help="set header stamps to the play clock "
                      "(default: keep the recorded ones)")
    io = pl.add_argument_group("publishing")
    io.add_argument("--qos-profile-overrides-path", default=None, metavar="YAML",
                    help="QoS overrides per topic (rosbag2's format)")
    io.add_argument("--read-ahead-queue-size", type=int, default=None, metavar="N",
                    help="messages read ahead of the player (default 1000)")
    io.add_argument("--wait-for", nargs="+", default=None, metavar="NODE",
                    help="before the first message, wait for these nodes' subscriptions")
    io.add_argument("--min-subscribers", type=int, default=None, metavar="N",
                    help="matched subscribers each played data topic needs before the first message "
                         "(default 1; 0: do not wait)")
    io.add_argument("--wait-timeout", type=float, default=None, metavar="S",
                    help="give up (exit 1) after S s without them (default 30)")
    io.add_argument("--consumers", nargs="+", default=None,
                    help="lockstep: the nodes whose acks gate the samples (default mechanization, error_monitor, "
                         "bag_recorder)")
    io.add_argument("--window-samples", type=int, default=None, help="lockstep: credit window (default 200)")
    io.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    pl.set_defaults(func=run_play)


def _check_play_args(args):
    from ..cli import CommandError
    for name, value, ok, what in (
            ("--rate", args.rate, lambda v: v >= 0 and math.isfinite(v), "a finite number >= 0"),
            ("--start-offset", args.start_offset, lambda v: v >= 0, ">= 0"),
            ("--delay", args.delay, lambda v: v >= 0, ">= 0"),
            ("--clock", None if args.clock == BARE else args.clock, lambda v: v >= 0, ">= 0"),
            ("--read-ahead-queue-size", args.read_ahead_queue_size, lambda v: v >= 1, ">= 1"),
            ("--min-subscribers", args.min_subscribers, lambda v: v >= 0, ">= 0"),
            ("--wait-timeout", args.wait_timeout, lambda v: v > 0, "> 0"),
            ("--playback-duration", args.playback_duration, lambda v: v == v, "a number")):
        if value is not None and not ok(value):
            raise CommandError(f"{name} must be {what}, got {value}")
    if args.all_topics and args.topics:
        raise CommandError("--all-topics and --topics: give one of them")
    for rule in args.remap or ():
        old, sep, new = rule.partition(":=")
        if not sep or not old or not new:
            raise CommandError(f"--remap {rule!r}: expected OLD:=NEW")
    if args.qos_profile_overrides_path is not None and not os.path.isfile(args.qos_profile_overrides_path):
        raise CommandError(f"--qos-profile-overrides-path: {args.qos_profile_overrides_path} is not a file")


def play_argv(args: argparse.Namespace) -> list[str]:
    """ROS arguments of the bag_play node for ``ssins bag play``."""
    from pathlib import Path

    from ..graph.runner import node_argv
    params: dict[str, Any] = {"bag": str(Path(args.bag).resolve()), "pacing": "lockstep" if args.lockstep else "rate"}
    if args.rate is not None:
        params["rate"] = float(args.rate)
    topics = args.topics
    if args.all_topics or (topics is None and args.regex):      # ros2: --regex alone selects by it only
        topics = [""]
    optional = {
        "topics": topics, "consumers": args.consumers, "window_samples": args.window_samples,
        "exclude_topics": args.exclude_topics, "regex": args.regex, "exclude_regex": args.exclude_regex,
        "loop": args.loop or None, "start_offset_s": _float(args.start_offset),
        "playback_duration_s": _float(args.playback_duration), "playback_until_s": _float(args.playback_until),
        "playback_until_ns": args.playback_until_nsec, "delay_s": _float(args.delay),
        "clock_hz": None if args.clock in (None, BARE) else float(args.clock),
        "start_paused": args.start_paused or None,
        "keyboard_controls": False if args.disable_keyboard_controls else None,
        "qos_profile_overrides_path": str(Path(args.qos_profile_overrides_path).resolve())
        if args.qos_profile_overrides_path else None,
        "read_ahead_queue_size": args.read_ahead_queue_size, "restamp": args.restamp or None,
        "wait_for_subscribers": args.wait_for, "min_subscribers": args.min_subscribers,
        "start_timeout_s": _float(args.wait_timeout)}
    params.update({k: v for k, v in optional.items() if v is not None})
    argv = node_argv(["bag_play"], params)
    for rule in args.remap or ():
        argv += ["-r", rule]
    return argv


def _float(v):
    return None if v is None else float(v)


def run_play(args: argparse.Namespace) -> int:
    from ..cli import CommandError
    _check_play_args(args)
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
