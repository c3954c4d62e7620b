"""``ssins raw``: comagnetometer raw-data bags (Sect. 5.2 of the paper).

* ``ssins raw synth --hours 7 --rate 200 --out BAG [...]`` synthesises a
  record with the noise model of :mod:`space_stable_ins.core.rawdata`
  (ComagnetometerSample messages, rosbag2 mcap or sqlite3);
* ``ssins raw import FILE --out BAG [...]`` imports a lab log (CSV/TSV, .npy/.npz, HDF5) with
  units, stamps and checks (:mod:`space_stable_ins.labdata.importer`, docs/rawdata.md);
* ``ssins raw info BAG`` lists the topics of any bag.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import TYPE_CHECKING, TextIO

from .. import checks
from ..cli import CommandError
from . import Subparsers

if TYPE_CHECKING:
    from ..core.rawdata import RawModel

#: bytes per ComagnetometerSample in a raw-data bag (measured: 4.73 MB for 36,000 samples, mcap; sqlite3 less)
BAG_BYTES_PER_SAMPLE = 140


class Progress:
    """Progress on stderr: a percentage every ``step`` (fraction) and the elapsed time."""

    def __init__(self, label: str, step: float = 0.1, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.label, self.step = label, step
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.next = step

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        if fraction >= self.next - 1e-12 or fraction >= 1.0:
            el = time.perf_counter() - self.t0
            print(f"{self.label}: {100 * min(fraction, 1.0):5.1f} %  ({el:.1f} s)", file=self.stream, flush=True)
            while self.next <= fraction + 1e-12:
                self.next += self.step


def add_parser(subparsers: Subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("raw", help="comagnetometer raw-data bags: synthesise, inspect")
    sub = p.add_subparsers(dest="raw_command", required=True)
    s = sub.add_parser("synth", help="write a synthetic raw-data bag (noise model parameterised by "
                       "Allan figures; defaults: RMS 0.01 deg/h over 7 h at 200 Hz)")
    s.add_argument("--out", required=True, help="output bag (a rosbag2 directory)")
    s.add_argument("--hours", type=float, default=7.0, help="record length, h (default 7)")
    s.add_argument("--rate", type=float, default=200.0, help="sample rate, Hz (default 200)")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--format", choices=("mcap", "sqlite3"), default="mcap", help="rosbag2 storage")
    s.add_argument("--topic", default="/comag/raw")
    s.add_argument("--frame-id", default="comag_polar")
    s.add_argument("--force", action="store_true", help="replace an existing bag at --out")
    add_model_arguments(s)
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=run_synth)
    add_import_parser(sub)
    i = sub.add_parser("info", help="list the topics of a bag")
    i.add_argument("bag")
    i.set_defaults(func=run_info)
    return p


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """Noise-model options of :class:`core.rawdata.RawModel` (users' units)."""
    from ..core.rawdata import RawModel
    d = RawModel()
    g = parser.add_argument_group("noise model (per rate channel)")
    g.add_argument("--arw", type=float, default=d.arw_deg_sqrt_h,
                   help=f"angle random walk, deg/sqrt(h) (default {d.arw_deg_sqrt_h:g})")
    g.add_argument("--bias-instability", type=float, default=d.bias_instability_deg_h,
                   help=f"bias instability B, deg/h (Allan floor 0.664 B; default {d.bias_instability_deg_h:g})")
    g.add_argument("--rrw", type=float, default=d.rrw_deg_h_sqrt_h,
                   help=f"rate random walk, deg/h/sqrt(h) (default {d.rrw_deg_h_sqrt_h:g})")
    g.add_argument("--drift", type=float, default=d.drift_deg_h_per_h,
                   help=f"linear drift, deg/h per hour (default {d.drift_deg_h_per_h:g})")
    g.add_argument("--thermal", type=float, default=d.thermal_deg_h_per_k,
                   help="coupling to the cell-temperature deviation, deg/h per K (default 0)")
    g.add_argument("--periodic-amp", type=float, default=d.periodic_amp_deg_h,
                   help="periodic disturbance amplitude, deg/h (default 0: off)")
    g.add_argument("--periodic-period", type=float, default=d.periodic_period_s,
                   help=f"periodic disturbance period, s (default {d.periodic_period_s:g})")
    g.add_argument("--bias", type=float, default=d.bias_deg_h, help="constant bias, deg/h (default 0)")
    g.add_argument("--bandwidth", type=float, default=d.bandwidth_hz,
                   help=f"instrument bandwidth (Eq. 2 low pass), Hz; 0: none (default {d.bandwidth_hz:g})")


def model_from_args(args: argparse.Namespace) -> RawModel:
    from ..core.rawdata import RawModel
    try:
        return RawModel(arw_deg_sqrt_h=args.arw, bias_instability_deg_h=args.bias_instability,
                        rrw_deg_h_sqrt_h=args.rrw, drift_deg_h_per_h=args.drift,
                        thermal_deg_h_per_k=args.thermal, periodic_amp_deg_h=args.periodic_amp,
                        periodic_period_s=args.periodic_period, bias_deg_h=args.bias,
                        bandwidth_hz=args.bandwidth)
    except ValueError as exc:
        raise CommandError(f"invalid noise model: {exc}") from None


def run_synth(args: argparse.Namespace) -> int:
    checks.hours(args.hours, "--hours")
    checks.positive(args.rate, "--rate")
    model = model_from_args(args)
    out = checks.new_bag(args.out, "--out", args.force)
    n = checks.sample_count(args.hours, args.rate, f"a {args.hours:g}-h record at {args.rate:g} Hz")
    checks.disk(n * BAG_BYTES_PER_SAMPLE, out,
                f"a {args.hours:g}-h record at {args.rate:g} Hz ({checks.format_count(n)} samples)",
                "a shorter record (--hours)")
    print(f"synthesising {args.hours:g} h at {args.rate:g} Hz ({n} samples, seed {args.seed}) -> {args.out}",
          file=sys.stderr)
    t0 = time.perf_counter()
    from ..bags import rawdata as rawbag
    info = rawbag.write_bag(args.out, model, args.rate, args.hours, args.seed, storage=args.format,
                             topic=args.topic, frame_id=args.frame_id, overwrite=args.force,
                             progress=Progress("synth", enabled=not args.quiet))
    el = time.perf_counter() - t0
    print(f"wrote {info['samples']} ComagnetometerSample messages on {args.topic} to {args.out} "
          f"({args.format}) in {el:.1f} s ({info['samples'] / el:.3g} samples/s)")
    print(f"random error (RMS after removing mean and linear trend): rate_x {info['rms_x_deg_h']:.4g} deg/h, "
          f"rate_y {info['rms_y_deg_h']:.4g} deg/h (model expectation {info['expected_rms_deg_h']:.4g} deg/h)")
    return 0


def run_info(args: argparse.Namespace) -> int:
    from ..bags.reader import bag_topics
    checks.input_path(args.bag, "BAG")
    topics = bag_topics(args.bag)
    if not topics:
        print(f"{args.bag}: no topics")
    for name, info in sorted(topics.items()):
        print(f"{name}  {info.msgtype}  {info.count} messages")
    return 0


def add_import_parser(sub: Subparsers) -> None:
    from ..core import rawchecks
    from ..core.rawimport import SCALE_UNITS, TIME_UNITS
    p = sub.add_parser("import", help="import a lab log (CSV/TSV, .npy/.npz, HDF5) as a raw-data bag, with "
                       "units, stamps and checks (docs/rawdata.md)",
                       description="Import a lab log into a raw-data bag. Columns are named by their header "
                       "label, the label without its [unit], or their number (1 = the first). Every check "
                       "class ends in the table with its count and first position.")
    p.add_argument("file", help="the log: .csv/.tsv/.txt/.dat, .npy, .npz, .h5/.hdf5")
    p.add_argument("--out", help="output bag (a rosbag2 directory)")
    s = p.add_argument_group("source")
    s.add_argument("--source-format", choices=("auto", "csv", "npy", "npz", "hdf5"), default="auto",
                   help="format of FILE (default: from its extension)")
    s.add_argument("--delimiter", default=None,
                   help="text: one character, or tab, space, whitespace (runs of blanks); default: the first "
                        "of , ; | in the first line, else tab if the tab-separated fields hold no blanks, "
                        "else whitespace (reported)")
    s.add_argument("--comment", default="#", help="text: comment character, to the end of the line "
                   "(default #; '' for none)")
    s.add_argument("--header", dest="header", action="store_true", default=None,
                   help="text: the first line is a header (default: detected: a field that is not a number)")
    s.add_argument("--no-header", dest="header", action="store_false", help="text: the first line is data")
    s.add_argument("--skip-rows", type=int, default=0, help="text: lines to skip before anything (default 0)")
    s.add_argument("--dataset", default=None, help="npz member, or HDF5 dataset or group (default: the npz's "
                   "1-D members, the HDF5 root group's 1-D datasets)")
    t = p.add_argument_group("time")
    t.add_argument("--time", metavar="COL", default=None, help="the time column")
    t.add_argument("--time-unit", choices=tuple(TIME_UNITS), default=None,
                   help="unit of the time column (default: its header's, else s)")
    t.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="sample rate: stamps start + k / rate without --time; with --time, the nominal rate "
                        "the stamps are checked against")
    t.add_argument("--start", default=None, help="time of the first sample (no --time) or of t = 0 of the "
                   "time column: seconds since the Unix epoch or ISO 8601 (default: the epoch)")
    c = p.add_argument_group("columns and units")
    for a in "xyz":
        c.add_argument(f"--{a}", metavar="COL", default=None, help=f"the column of the {a} axis rate")
    c.add_argument("--unit", action="append", default=[], metavar="[AXIS=]UNIT",
                   help="unit of an axis column (or of all): rad/s, deg/s, deg/h, V, mV; the header's unit is "
                        "used where present (a different option is an error)")
    c.add_argument("--scale", action="append", default=[], metavar="[AXIS=]K",
                   help="scale factor of a column in volts, in --scale-unit: rate = (V - offset) / K")
    c.add_argument("--scale-unit", choices=tuple(SCALE_UNITS), default=None, help="unit of --scale")
    c.add_argument("--offset", action="append", default=[], metavar="[AXIS=]V0",
                   help="offset subtracted from a column, in the column's unit (the voltage at zero rate)")
    c.add_argument("--field", action="append", default=[], metavar="FIELD=COL",
                   help="another numeric message field from a column, taken as SI (e.g. cell_temperature=T, "
                        "K, for replay's thermal regression)")
    o = p.add_argument_group("output")
    o.add_argument("--type", dest="msgtype", choices=("comag", "imu"), default="comag",
                   help="message type: comag = space_stable_ins/msg/ComagnetometerSample (x, y), imu = "
                        "sensor_msgs/msg/Imu (x, y, z) (default comag)")
    o.add_argument("--topic", default="/comag/raw", help="topic (default /comag/raw)")
    o.add_argument("--frame-id", default=None, help="frame_id (default comag_polar, imu for --type imu)")
    o.add_argument("--format", choices=("mcap", "sqlite3"), default="mcap", help="rosbag2 storage")
    o.add_argument("--compress", action="store_true", help="zstd-compress the mcap chunks")
    o.add_argument("--force", action="store_true", help="replace an existing bag at --out (once complete)")
    o.add_argument("--dry-run", action="store_true", help="read and check only, write no bag")
    k = p.add_argument_group("checks (what to do with each class of problem)")
    for name, acts in rawchecks.ACTIONS.items():
        k.add_argument(f"--on-{name.replace('_', '-')}", dest=f"on_{name}", choices=acts, default=acts[0],
                       help=f"{rawchecks.TITLES[name]}: {' | '.join(acts)} (default {acts[0]})")
    k.add_argument("--gap-factor", type=float, default=rawchecks.DEFAULT_GAP_FACTOR,
                   help=f"a gap: an interval longer than this many sample periods (default "
                        f"{rawchecks.DEFAULT_GAP_FACTOR:g})")
    k.add_argument("--rate-tolerance", type=float, default=rawchecks.DEFAULT_RATE_TOLERANCE,
                   help=f"relative difference of a window's rate from --rate allowed (default "
                        f"{rawchecks.DEFAULT_RATE_TOLERANCE:g}; windows of {rawchecks.RATE_WINDOW} intervals)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run_import)


def _axis_values(items, option, cast=str):
    """``[AXIS=]VALUE`` items -> {axis or "*": value}."""
    out = {}
    for item in items:
        axis, sep, value = item.partition("=")
        if not sep:
            axis, value = "*", item
        axis = axis.strip()
        if axis not in ("*", "x", "y", "z"):
            raise CommandError(f"{option} {item!r}: the axis must be x, y or z")
        try:
            out[axis] = cast(value.strip())
        except ValueError:
            raise CommandError(f"{option} {item!r}: {value!r} is not a number") from None
    return out


def run_import(args: argparse.Namespace) -> int:
    from ..core import rawchecks
    from ..core.rawimport import ImportOptionError
    from ..labdata import importer
    fields = {}
    for item in args.field:
        name, sep, col = item.partition("=")
        if not sep or not name or not col:
            raise CommandError(f"--field {item!r}: write FIELD=COL")
        fields[name.strip()] = col.strip()
    if args.rate is not None and not (args.rate > 0 and args.rate < float("inf")):
        raise CommandError(f"--rate must be > 0, got {args.rate}")
    opts = importer.ImportOptions(
        file=args.file, out=args.out, source_format=args.source_format, delimiter=args.delimiter,
        comment=args.comment, header=args.header, skip_rows=args.skip_rows, dataset=args.dataset,
        time=args.time, time_unit=args.time_unit, rate_hz=args.rate, start=args.start,
        axes={a: getattr(args, a) for a in "xyz" if getattr(args, a) is not None}, fields=fields,
        units=_axis_values(args.unit, "--unit"), scale=_axis_values(args.scale, "--scale", float),
        offset=_axis_values(args.offset, "--offset", float), scale_unit=args.scale_unit, msgtype=args.msgtype,
        topic=args.topic, frame_id=args.frame_id, storage=args.format, compress=args.compress,
        actions={c: getattr(args, f"on_{c}") for c in rawchecks.CLASSES}, gap_factor=args.gap_factor,
        rate_tolerance=args.rate_tolerance, force=args.force, dry_run=args.dry_run)
    if args.out is None and not args.dry_run:       # before any output: one line, as every bad option
        raise CommandError("give --out BAG (or --dry-run)")
    def started():      # once the file and the options are checked: a bad one stays one line
        if not args.quiet:
            print(f"importing {args.file}" + (f" -> {args.out}" if args.out and not args.dry_run else " (dry run)"),
                  file=sys.stderr)
    try:
        res = importer.run_import(opts, progress=Progress("import", enabled=not args.quiet), started=started)
    except ImportOptionError as exc:
        raise CommandError(str(exc)) from None
    print(res.format())
    if res.refused:
        raise CommandError(res.refusal())
    el = max(res.seconds, 1e-9)
    msg = importer.MSGTYPES[args.msgtype][0].rsplit("/", 1)[-1]
    if args.dry_run:
        print(f"dry run: {res.written} samples checked in {el:.1f} s ({res.checker.rows_in / el:.3g} rows/s); "
              f"no bag written")
    else:
        print(f"wrote {res.written} {msg} messages on {args.topic} to {args.out} ({args.format}) in {el:.1f} s "
              f"({res.checker.rows_in / el:.3g} rows/s)")
    return 0
