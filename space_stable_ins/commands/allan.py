"""``ssins allan BAG --topic T [--field F | --channel c] [--plot out.png]``.

Overlapping Allan deviation of one rate field of any bag (rosbag2 mcap /
sqlite3, ROS 1), with the angle random walk (slope -1/2 at tau = 1 s), bias
instability (flat minimum / 0.664) and rate random walk (slope +1/2 at
tau = 3 s) printed in deg/sqrt(h), deg/h and deg/h/sqrt(h)
(:mod:`space_stable_ins.core.allan`).  Time stamps are checked like a replay
(:func:`core.replay.check_timestamps`): out-of-order stamps and duplicates
are refused unless allowed, short gaps interpolated.
"""

import argparse
import sys

from .. import checks
from ..cli import CommandError
from . import Subparsers


def add_parser(subparsers: Subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("allan", help="Allan deviation and noise figures of a rate topic in a bag")
    p.add_argument("bag", help="bag: rosbag2 directory, .mcap, .db3 or ROS 1 .bag")
    p.add_argument("--topic", default="/comag/raw", help="topic (default /comag/raw)")
    p.add_argument("--field", default=None,
                   help="numeric field, dotted (default: rate_<channel> for ComagnetometerSample, "
                        "angular_velocity.<c> for Imu, vector.<c> for Vector3Stamped)")
    p.add_argument("--channel", choices=("x", "y", "z"), default=None, help="rate channel (default x)")
    p.add_argument("--units", choices=("rad/s", "deg/s", "deg/h"), default="rad/s",
                   help="units of the field (default rad/s)")
    p.add_argument("--detrend", choices=("none", "mean", "linear", "quadratic"), default="none",
                   help="remove a least-squares trend first (default none: the raw data, drift included)")
    p.add_argument("--plot", default=None, help="write the log-log plot to this PNG")
    p.add_argument("--max-gap-s", type=float, default=0.05, help="interpolate gaps up to this long (s)")
    p.add_argument("--allow-reorder", action="store_true", help="sort out-of-order time stamps")
    p.add_argument("--allow-duplicates", action="store_true", help="keep the first of duplicate stamps")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..bags import reader as bag_reader
    from ..core import allan, replay
    from ..core import units as u
    from .raw import Progress

    checks.input_path(args.bag, "BAG")
    if args.plot is not None:
        checks.output_file(args.plot, "--plot")
    if not args.max_gap_s >= 0:
        raise CommandError(f"--max-gap-s must be >= 0, got {args.max_gap_s}")
    topics = bag_reader.bag_topics(args.bag)
    if args.topic not in topics:
        bag_reader.read_series(args.bag, args.topic, [])      # raises TopicNotFoundError with the list
    msgtype = topics[args.topic].msgtype
    field = bag_reader.resolve_field(msgtype, args.field, args.channel)
    series = bag_reader.read_series(args.bag, args.topic, [field],
                                    progress=Progress("read", 0.25, enabled=not args.quiet))
    replay.check_finite(series.values[field], f"{args.bag} {args.topic} {field}", "--field / --channel")
    rep = replay.ReplayReport()
    grid = replay.check_timestamps(series.t_ns, allow_reorder=args.allow_reorder,
                                   allow_duplicates=args.allow_duplicates, max_gap_s=args.max_gap_s,
                                   report=rep, what=f"{args.bag} {args.topic}",
                                   options={"allow_reorder": "--allow-reorder",
                                            "allow_duplicates": "--allow-duplicates", "max_gap_s": "--max-gap-s"})
    y = replay.to_grid(series.values[field], grid) * replay.UNITS[args.units]
    if args.detrend != "none":
        y, _ = replay.extract_random_error(y, grid.dt, args.detrend)
    try:
        res = allan.oadev(y, 1.0 / grid.dt)
    except ValueError as exc:
        raise CommandError(f"{args.bag} {args.topic} {field}: {exc}") from None
    fit = res.fit()
    print(f"{args.bag}  {args.topic}  {field} ({msgtype})")
    print(f"{res.n_samples} samples, {res.n_samples * grid.dt / 3600:.4g} h at {1 / grid.dt:.6g} Hz"
          + (f"; {rep.n_filled} samples in {rep.n_gaps} gap(s) interpolated" if rep.n_gaps else "")
          + (f"; {rep.n_duplicates} duplicates dropped" if rep.n_duplicates else "")
          + ("; reordered" if rep.reordered else "")
          + (f"; {args.detrend} trend removed" if args.detrend != "none" else ""))
    print(f"RMS about the mean: {replay.rms(y - y.mean()) / u.DEG_PER_HOUR:.4g} deg/h")
    print(fit.format())
    print("tau (s)        ADEV (deg/h)")
    for t, a in zip(res.taus, res.adev, strict=True):
        print(f"{t:12.5g}   {a / u.DEG_PER_HOUR:.5g}")
    if args.plot:
        allan.plot(res, args.plot, fit, title=f"{args.topic} {field}")
        print(f"plot: {args.plot}", file=sys.stderr)
    return 0
