"""``ssins raw import``: a lab log (text, .npy/.npz, HDF5) -> checks -> a raw-data bag, streamed.

The bag has one topic of ``space_stable_ins/msg/ComagnetometerSample`` (axes x, y -> rate_x,
rate_y) or ``sensor_msgs/msg/Imu`` (x, y, z -> angular_velocity), rates in rad/s; message
fields no column feeds are NaN (Imu: orientation and acceleration marked "not provided",
covariance[0] = -1, REP-145).  Its rosbag2 ``custom_data`` key ``ssins.import`` (YAML) holds the
source file's name, size and SHA-256, the options, the column mapping with units and the check
table.  The bag is written under a temporary name next to ``--out`` and renamed when complete:
a refused or failed import leaves no bag and never touches an existing one.
"""

from __future__ import annotations

import datetime as dt
import math
import os
import resource
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from ..bags import typestore as tsm
from ..bags.cdr import StampedEncoder
from ..bags.errors import BagWriteError
from ..bags.writer import BagWriter, check_new_bag_path, is_bag_dir
from ..core import rawchecks
from ..core.rawimport import (
    RATE_UNITS,
    SI_UNIT,
    TIME_UNITS,
    VOLT_UNITS,
    ColumnCal,
    ImportOptionError,
    rate_calibration,
    resolve_unit,
    split_header_unit,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    from .arraysource import ArraySource
    from .textsource import TextSource

#: custom_data key of the import record (YAML mapping)
IMPORT_KEY = "ssins.import"
FORMATS = {".csv": "csv", ".tsv": "csv", ".tab": "csv", ".txt": "csv", ".dat": "csv", ".log": "csv",
           ".npy": "npy", ".npz": "npz", ".h5": "hdf5", ".hdf5": "hdf5", ".hdf": "hdf5", ".he5": "hdf5"}
MSGTYPES = {"comag": (tsm.COMAG_SAMPLE, {"x": "rate_x", "y": "rate_y"}, "comag_polar"),
            "imu": (tsm.IMU, {a: f"angular_velocity.{a}" for a in "xyz"}, "imu")}
AXES = ("x", "y", "z")
WRITE_ROWS = 1 << 16            # messages serialised per write_block call


@dataclass
class ImportOptions:
    """What ``ssins raw import`` was asked (users' units; see its ``--help``)."""
    file: str
    out: str | None = None
    source_format: str = "auto"
    delimiter: str | None = None
    comment: str = "#"
    header: bool | None = None
    skip_rows: int = 0
    dataset: str | None = None
    time: str | None = None
    time_unit: str | None = None
    rate_hz: float | None = None
    start: str | None = None
    axes: dict = field(default_factory=dict)        # {axis: column}
    fields: dict = field(default_factory=dict)      # {other message field: column}, SI
    units: dict = field(default_factory=dict)       # {axis or "*": unit}
    scale: dict = field(default_factory=dict)       # {axis or "*": V per scale_unit}
    offset: dict = field(default_factory=dict)      # {axis or "*": offset, in the column's unit}
    scale_unit: str | None = None
    msgtype: str = "comag"
    topic: str = "/comag/raw"
    frame_id: str | None = None
    storage: str = "mcap"
    compress: bool = False
    actions: dict = field(default_factory=dict)
    gap_factor: float = rawchecks.DEFAULT_GAP_FACTOR
    rate_tolerance: float = rawchecks.DEFAULT_RATE_TOLERANCE
    force: bool = False
    dry_run: bool = False


@dataclass
class ImportResult:
    """What an import read, found, did and wrote."""
    options: ImportOptions
    source: TextSource | ArraySource
    checker: rawchecks.StreamChecker
    columns: list                    # ColumnCal per message field
    stamps: dict
    written: int = 0
    refused: bool = False
    seconds: float = 0.0
    peak_rss_bytes: int = 0
    record: dict | None = None       # the ssins.import metadata

    def refusal(self) -> str:
        """The one line naming what was refused and the option that would accept it."""
        parts = []
        for name, c in self.checker.counts.items():
            if c.action == "refuse" and c.count:
                flag = "--on-" + name.replace("_", "-")
                other = "/".join(a for a in rawchecks.ACTIONS[name] if a != "refuse")
                parts.append(f"{c.count} {rawchecks.TITLES[name]} (first at {self.position(c)}; {flag} {other})")
        return "refused, no bag written: " + "; ".join(parts)

    def position(self, c: rawchecks.ClassCount) -> str:
        if c.first is None:
            return "-"
        s = f"{self.source.pos_label} {c.first}"
        if c.first_t_s is not None and math.isfinite(c.first_t_s):
            s += f", t = {c.first_t_s:.6g} s"
        return s

    def format(self) -> str:
        o, src, ch = self.options, self.source, self.checker
        mb = src.size / 1e6
        lines = [f"source     {o.file} ({src.kind}, {mb:.4g} MB, sha256 {src.sha256 or '-'})"]
        lay = src.describe()
        if src.kind == "csv":
            lines.append(f"layout     delimiter {lay['delimiter']!r} ({lay['delimiter_from']}), " +
                         (f"header line {lay['header_line']} ({lay['header_from']})" if lay["header_line"]
                          else f"no header ({lay['header_from']})") +
                         f", data from line {lay['first_data_line']}, {lay['columns']} columns, "
                         f"comment {lay['comment']!r}")
        else:
            lines.append(f"layout     {lay['rows']} rows, {lay['columns']} columns" +
                         (f", dataset {lay['dataset']}" if lay.get("dataset") else "") +
                         "".join(f"; {n}" for n in lay.get("notes", [])))
        lines.append(f"stamps     {self.stamps['from']}; start {self.stamps['start']}; sample period "
                     f"{ch.period_ns * 1e-9 if ch.period_ns else float('nan'):.6g} s ({self.stamps['period_from']})")
        for cal in self.columns:
            extra = ""
            if cal.scale is not None:
                extra = f", scale {cal.scale:g} {cal.scale_unit}"
            if cal.offset:
                extra += f", offset {cal.offset:g} {cal.unit}"
            lines.append(f"column     {cal.field} <- {cal.column} in {cal.unit} ({cal.unit_from}){extra}")
        lines.append("")
        lines += rawchecks.format_table(ch, self.position, self.stamps["from"] == "--rate")
        lines.append("")
        span = (ch.t_last_ns - ch.t_first_ns) * 1e-9 if ch.t_last_ns is not None else 0.0
        rate = ch.measured_rate_hz
        lines.append(f"rows       {ch.rows_in + ch.counts['bad_rows'].count} data rows read"
                     + (f" ({getattr(src, 'comment_lines', 0)} comment or empty lines skipped)"
                        if src.kind == "csv" else "") +
                     f"; {self.written} samples {'written' if not o.dry_run else 'checked (dry run)'}, "
                     f"{span:.6g} s" + (f", measured rate {rate:.8g} Hz" if rate else ""))
        lines.append(f"memory     peak {self.peak_rss_bytes / 2**20:.0f} MiB (RSS of this process)")
        return "\n".join(lines)


def source_format(o: ImportOptions) -> str:
    if o.source_format != "auto":
        return o.source_format
    fmt = FORMATS.get(Path(o.file).suffix.lower())
    if fmt is None:
        raise ImportOptionError(f"{o.file}: cannot tell the format from the extension "
                                f"{Path(o.file).suffix!r}; give --source-format csv, npy, npz or hdf5")
    return fmt


def open_source(o: ImportOptions) -> TextSource | ArraySource:
    """The source object of :mod:`.textsource` / :mod:`.arraysource` for the file."""
    if not os.path.isfile(o.file):
        raise ImportOptionError(f"{o.file}: no such file")
    fmt = source_format(o)
    if fmt == "csv":
        from .textsource import TextSource
        if o.dataset:
            raise ImportOptionError("--dataset is for .npz and HDF5 files, not text")
        return TextSource(o.file, delimiter=o.delimiter, comment=o.comment, header=o.header,
                          skip_rows=o.skip_rows)
    from .arraysource import ArraySource
    return ArraySource(o.file, fmt, o.dataset)


def resolve_column(ref: str, labels: list, what: str) -> int:
    """Index of the column ``ref``: its label, its label without a unit, or its number (1-based)."""
    ref = str(ref).strip()
    if ref in labels:
        return labels.index(ref)
    bases = [split_header_unit(lab)[0] for lab in labels]
    if bases.count(ref) == 1:
        return bases.index(ref)
    if ref.isdigit() and 1 <= int(ref) <= len(labels):
        return int(ref) - 1
    shown = ", ".join(f"{i + 1} {lab!r}" for i, lab in enumerate(labels[:30]))
    raise ImportOptionError(f"{what}: no column {ref!r}; the columns are {shown}")


def column_label(i: int, labels: list, source: TextSource | ArraySource) -> str:
    lab = labels[i]
    return f"column {i + 1}" if lab == str(i + 1) and source.kind == "csv" else f"column {i + 1} {lab!r}"


def parse_start(text: str | None) -> int:
    """``--start``: seconds since the Unix epoch, or ISO 8601 (UTC when no zone is given) -> ns."""
    if text is None:
        return 0
    try:
        v = float(text)
    except ValueError:
        try:
            d = dt.datetime.fromisoformat(str(text).replace("Z", "+00:00"))
        except ValueError:
            raise ImportOptionError(f"--start {text!r}: give seconds since the Unix epoch or an ISO 8601 "
                                    f"time (2024-03-01T12:00:00Z)") from None
        if d.tzinfo is None:
            d = d.replace(tzinfo=dt.UTC)
        v = d.timestamp()
    if not math.isfinite(v):
        raise ImportOptionError(f"--start {text!r} is not finite")
    return round(v * 1e9)


def iso(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns * 1e-9, dt.UTC).isoformat().replace("+00:00", "Z")


def _per_axis(d, axis):
    return d.get(axis, d.get("*"))


def _time_column(o: ImportOptions, labels, src) -> tuple:
    """``(time column index, time ns per unit, its unit note)``; all None with a sample rate instead."""
    if o.time is None:
        if o.rate_hz is None:
            raise ImportOptionError("no time: give the time column with --time COL, or the sample rate with "
                                    "--rate HZ (and --start)")
        return None, None, None
    tcol = resolve_column(o.time, labels, "--time")
    lab = labels[tcol]
    hunit = src.units.get(lab)
    if hunit is None and o.time_unit is None:
        unit, tnote = "s", "default"
    else:
        unit, tnote = resolve_unit(lab, hunit, o.time_unit, allowed=tuple(TIME_UNITS), what="--time")
    return tcol, TIME_UNITS[unit], f"{column_label(tcol, labels, src)} in {unit} ({tnote})"


def plan_columns(o: ImportOptions, src: TextSource | ArraySource) -> tuple:
    """``(time column index or None, time ns per unit, its unit note, [ColumnCal], [column index])``."""
    msgtype, axis_fields, _ = MSGTYPES[o.msgtype]
    labels = src.labels
    bad_axes = set(o.axes) - set(axis_fields)
    if bad_axes:
        raise ImportOptionError(f"{tsm.COMAG_SAMPLE if o.msgtype == 'comag' else msgtype} has no "
                                f"{'/'.join(sorted(bad_axes))} axis" +
                                ("; use --type imu for a third axis" if o.msgtype == "comag" else ""))
    axes = dict(o.axes)
    if not axes:                # by name only: columns called exactly like the message fields
        for a, f in axis_fields.items():
            bases = [split_header_unit(lab)[0] for lab in labels]
            if f in bases:
                axes[a] = f
        if not axes:
            raise ImportOptionError("which columns are the axes? give --x COL (and --y, --z); no column is "
                                    f"named {', '.join(axis_fields.values())}")
    for key in list(o.units) + list(o.scale) + list(o.offset):
        if key != "*" and key not in axes:
            raise ImportOptionError(f"a unit, scale or offset is given for axis {key!r}, which no column feeds")
    tcol, tunit_ns, tnote = _time_column(o, labels, src)
    cals, cols = [], []
    for a in AXES:
        if a not in axes:
            continue
        i = resolve_column(axes[a], labels, f"--{a}")
        lab = labels[i]
        unit, where = resolve_unit(lab, src.units.get(lab), _per_axis(o.units, a),
                                   allowed=tuple(RATE_UNITS) + tuple(VOLT_UNITS), what=f"axis {a}")
        cals.append(rate_calibration(axis_fields[a], column_label(i, labels, src), unit, where,
                                     scale=_per_axis(o.scale, a), scale_unit=o.scale_unit,
                                     offset=_per_axis(o.offset, a)))
        cols.append(i)
    store = tsm.get_typestore()
    numeric = set(StampedEncoder(store, msgtype, "x").fields)
    for f, ref in o.fields.items():
        if f not in numeric or f in axis_fields.values():
            raise ImportOptionError(f"--field {f}: not a numeric field of {msgtype} other than the axes")
        i = resolve_column(ref, labels, f"--field {f}")
        cals.append(ColumnCal(f, column_label(i, labels, src), SI_UNIT, "SI field", 1.0))
        cols.append(i)
    used = [tcol] if tcol is not None else []
    dup = {labels[i] for i in cols + used if (cols + used).count(i) > 1}
    if dup:
        raise ImportOptionError(f"column(s) {', '.join(sorted(dup))} given for two uses")
    return tcol, tunit_ns, tnote, cals, cols


def _template(o, enc, cals):
    """One message's values with nothing measured: NaN; Imu: no orientation, no acceleration."""
    v = np.full(len(enc.fields), np.nan)
    if o.msgtype == "imu":
        v[:] = 0.0
        for f in enc.fields:
            if f.startswith("angular_velocity."):
                v[enc.fields.index(f)] = np.nan
        v[enc.fields.index("orientation.w")] = 1.0
        v[enc.fields.index("orientation_covariance[0]")] = -1.0
        v[enc.fields.index("linear_acceleration_covariance[0]")] = -1.0
    return v, [enc.fields.index(c.field) for c in cals]


def _output_dirs(o):
    """(final bag path, temporary bag path inside a hidden sibling directory)."""
    final = check_new_bag_path(o.out)
    if final.exists():
        if not o.force:
            raise BagWriteError(f"{final} exists already; remove it, choose another --out or give --force")
        if not is_bag_dir(final):
            raise BagWriteError(f"{final} exists and is not a rosbag2 directory; not replacing it")
    tmpdir = final.parent / f".{final.name}.importing"
    return final, tmpdir, tmpdir / final.name


def run_import(o: ImportOptions, progress: Callable[[float], None] | None = None,
               started: Callable[[], None] | None = None) -> ImportResult:
    """Import ``o.file`` as :class:`ImportOptions` say; returns the :class:`ImportResult`.

    Problems with the file or the options raise :class:`ImportOptionError` (one line) before any work;
    ``started()`` is called once they are all checked, before the first row is read.  A refused check
    returns a result with ``refused`` set (and no bag)."""
    t0 = time.perf_counter()
    if o.msgtype not in MSGTYPES:
        raise ImportOptionError(f"--type {o.msgtype!r}: use comag or imu")
    msgtype, _, default_frame = MSGTYPES[o.msgtype]
    frame_id = o.frame_id if o.frame_id is not None else default_frame
    start_ns = parse_start(o.start)
    if o.out is None and not o.dry_run:
        raise ImportOptionError("give --out BAG (or --dry-run)")
    dirs = None if o.dry_run else _output_dirs(o)
    src = open_source(o)
    tcol, tunit_ns, tnote, cals, cols = plan_columns(o, src)
    try:
        checker = rawchecks.StreamChecker([c.field for c in cals], o.actions, rate_hz=o.rate_hz, start_ns=start_ns,
                                          gap_factor=o.gap_factor, rate_tolerance=o.rate_tolerance)
    except ValueError as exc:
        raise ImportOptionError(str(exc)) from None
    stamps = {"from": tnote if tcol is not None else "--rate", "start": iso(start_ns) if start_ns else
              "1970-01-01T00:00:00Z (the Unix epoch; --start sets it)",
              "period_from": f"--rate {o.rate_hz:g} Hz" if o.rate_hz else "estimated: median interval"}
    res = ImportResult(o, src, checker, cals, stamps)
    if started is not None:
        started()
    store = tsm.get_typestore()
    selected = ([tcol] if tcol is not None else []) + cols
    if dirs is None:
        _stream(res, src, selected, tcol, tunit_ns, progress, None, None)
        res.refused = checker.refused
    else:
        final, tmpdir, tmpbag = dirs
        shutil.rmtree(tmpdir, ignore_errors=True)
        try:
            # BagWriter removes the partial bag when the block raises (a refusal included)
            with BagWriter(tmpbag, o.storage, typestore=store, compress=o.compress) as bag:
                conn = bag.add_topic(o.topic, msgtype)
                _stream(res, src, selected, tcol, tunit_ns, progress, bag, conn)
                if checker.refused:
                    raise _Refused
                _finish(res, src, frame_id, msgtype, start_ns, t0)
                bag.set_custom_data(IMPORT_KEY, yaml.safe_dump(res.record, sort_keys=False))
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmpbag, final)
        except _Refused:
            res.refused, res.written = True, 0
        except OSError as exc:
            raise BagWriteError(f"cannot write {o.out}: {exc}") from None
        finally:
            shutil.rmtree(tmpdir, ignore_errors=True)
    if res.record is None:
        _finish(res, src, frame_id, msgtype, start_ns, t0)
    return res


class _Refused(Exception):
    """A check set to refuse found something: leave the bag unwritten."""


def _finish(res, src, frame_id, msgtype, start_ns, t0):
    res.peak_rss_bytes = peak_rss()
    res.seconds = time.perf_counter() - t0
    res.record = import_record(res, src, frame_id, msgtype, start_ns)


def _stream(res, src, selected, tcol, tunit_ns, progress, bag, conn):
    """Read, convert, check and (with a bag) write every chunk."""
    o, checker, cals = res.options, res.checker, res.columns
    store = tsm.get_typestore()
    msgtype, _, default_frame = MSGTYPES[o.msgtype]
    enc = StampedEncoder(store, msgtype, o.frame_id if o.frame_id is not None else default_frame)
    template, idx = _template(o, enc, cals)

    def write(chunk):
        n = len(chunk)
        for a in range(0, n if bag is not None else 0, WRITE_ROWS):      # bounded serialisation buffers
            t = chunk.t_ns[a:a + WRITE_ROWS]
            M = np.repeat(template[None, :], t.shape[0], axis=0)
            M[:, idx] = chunk.values[a:a + WRITE_ROWS]
            bag.write_block(conn, t, enc.encode(t, M))
        res.written += n

    def take_bad_rows():
        bad = src.take_bad_rows()
        if bad:
            checker.bad_rows(bad)

    try:
        for pos, k, raw in src.chunks(selected, progress):
            take_bad_rows()
            if tcol is not None:
                t_ns, vals = raw[:, 0] * tunit_ns, raw[:, 1:]
            else:
                t_ns, vals = None, raw
            si = np.column_stack([c.convert(vals[:, j]) for j, c in enumerate(cals)])
            write(checker.feed(pos, si, t_ns, k))
        take_bad_rows()
        write(checker.finish())
        if progress is not None:
            progress(1.0)
    except ValueError as exc:
        if isinstance(exc, ImportOptionError):
            raise
        raise ImportOptionError(f"{o.file}: {exc}") from None


def peak_rss() -> int:
    """Peak resident memory of this process, bytes: Linux VmHWM (ru_maxrss would include the parent's
    peak before exec), else ru_maxrss (KiB on Linux)."""
    try:
        with open("/proc/self/status") as f:
            return next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("VmHWM:"))
    except (OSError, StopIteration, ValueError):
        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def import_record(res: ImportResult, src: TextSource | ArraySource, frame_id: str, msgtype: str,
                  start_ns: int) -> dict:
    """The ``ssins.import`` mapping stored in the bag."""
    o, ch = res.options, res.checker
    opts = {k: v for k, v in asdict(o).items() if v not in (None, {}, False) or k in ("header",)}
    opts.pop("force", None)
    checks: dict[str, dict[str, Any]] = {}
    for name, c in ch.counts.items():
        checks[name] = {"count": c.count, "first": c.first, "action": c.action, "done": c.done}
        if c.first_t_s is not None and math.isfinite(c.first_t_s):
            checks[name]["first_t_s"] = c.first_t_s
        if c.detail:
            checks[name]["detail"] = {k: (float(v) if isinstance(v, float) else int(v)) for k, v in c.detail.items()}
    return {
        "source": {"file": os.path.basename(o.file), "path": os.path.abspath(o.file), "size_bytes": int(src.size),
                   "sha256": src.sha256, "format": src.kind, "position": src.pos_label, "layout": src.describe()},
        "options": opts,
        "message": {"type": msgtype, "topic": o.topic, "frame_id": frame_id, "storage": o.storage},
        "columns": {c.field: c.as_dict() for c in res.columns},
        "stamps": {"from": res.stamps["from"], "start_ns": int(start_ns),
                   "first_ns": None if ch.t_first_ns is None else int(ch.t_first_ns) + int(start_ns),
                   "last_ns": None if ch.t_last_ns is None else int(ch.t_last_ns) + int(start_ns),
                   "period_s": None if ch.period_ns is None else ch.period_ns * 1e-9,
                   "period_from": res.stamps["period_from"],
                   "measured_rate_hz": ch.measured_rate_hz},
        "rows": {"data_rows": int(ch.rows_in + ch.counts["bad_rows"].count), "written": int(res.written)},
        "checks": checks,
        "peak_rss_bytes": res.peak_rss_bytes,
    }
