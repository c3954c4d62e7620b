"""Reading numeric fields of one topic from any rosbag, in bulk.

Supported inputs (``rosbags.highlevel.AnyReader`` opens all of them):

* rosbag2 directories (``metadata.yaml`` + mcap or sqlite3 storage);
* single rosbag2 storage files ``*.mcap`` / ``*.db3``;
* ROS 1 bags ``*.bag``.

The message definitions are taken from the bag itself (so bags of other
producers decode with their own types); bags without definitions are read
with this package's type store (:func:`typestore.get_typestore`).

Fast paths (plain mcap / sqlite3 rosbag2 storage) read the raw message bytes
without one Python object per message (:mod:`mcapfile`, one SQL query) and
decode them with :func:`cdr.decode`; everything else (ROS 1 bags,
message-compressed rosbag2) iterates ``AnyReader.messages``.  Either way the
result is the same :class:`Series`.

Errors are :class:`BagError` subclasses naming the file and the problem.
"""

import sqlite3
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import apsw
import numpy as np
import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError

from . import cdr, mcapfile
from .errors import BagFormatError, BagNotFoundError, BagTruncatedError, MessageTypeError, TopicNotFoundError
from .typestore import COMAG_SAMPLE, IMU, VECTOR3_STAMPED, get_typestore

# what rosbags, sqlite3/apsw and the decoders raise on damaged bytes (the fuzz of test/bagfuzz.py found
# OverflowError from a huge record length, OSError (EINVAL) from a seek to a damaged chunk offset,
# apsw.CorruptError from a damaged page, TypeError from a damaged metadata.yaml)
_READ_ERRORS = (AnyReaderError, Reader1Error, Reader2Error, KeyError, ValueError, TypeError,
                AssertionError, EOFError, UnicodeDecodeError, IndexError, OverflowError, OSError, struct.error,
                MemoryError, sqlite3.DatabaseError, apsw.Error, SerdeError, TypesysError)

# default field per message type for channel x/y/z
_CHANNEL_FIELDS = {
    COMAG_SAMPLE: "rate_{c}",
    IMU: "angular_velocity.{c}",
    VECTOR3_STAMPED: "vector.{c}",
    "geometry_msgs/msg/TwistStamped": "twist.angular.{c}",
    "geometry_msgs/msg/Vector3": "{c}",
}


@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    count: int
    qos: list = field(default_factory=list)     # offered_qos_profiles (rosbags Qos), rosbag2 bags only


@dataclass
class Series:
    """Numeric fields of one topic: ``values[path]`` (float64), time stamps ``t_ns`` (int64).

    Rows are in bag order (the order a recorder wrote them); ``time_source``
    says whether ``t_ns`` are the messages' ``header.stamp`` or the bag's
    log (receive) times.
    """
    path: str
    topic: str
    msgtype: str
    t_ns: np.ndarray
    values: dict
    time_source: str
    storage: str
    custom_data: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def _bag_paths(path):
    p = Path(path)
    if not p.exists():
        raise BagNotFoundError(f"bag {p} does not exist")
    return p


def _describe(exc, limit=200):
    """One line (errors are one line for the user), at most ``limit`` characters."""
    if isinstance(exc, UnicodeDecodeError):         # its args hold the whole undecodable text
        return f"text that is not {exc.encoding} at byte {exc.start} ({exc.reason})"
    text = " ".join(str(a) for a in exc.args) if exc.args else type(exc).__name__
    text = " ".join((text or type(exc).__name__).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


MCAP_MAGIC = mcapfile.MAGIC


def unclosed(p: Path) -> str | None:
    """Why the bag at ``p`` looks like an interrupted recording (no index yet), or None.

    mcap: no end magic (no summary, no footer); sqlite3: a -wal or hot -journal next to the .db3
    (uncommitted or unmerged transactions), or, without metadata.yaml, an empty ``metadata``
    table (rosbags and rosbag2 fill it at close); a directory: no metadata.yaml.
    """
    p = Path(p)
    files = [p] if p.is_file() else sorted(p.glob("*.mcap")) + sorted(p.glob("*.db3"))
    has_meta = (p.parent if p.is_file() else p).joinpath("metadata.yaml").exists()
    if p.is_dir() and files and not has_meta:
        return "it has no metadata.yaml"
    for f in files:
        if f.suffix == ".mcap":
            with open(f, "rb") as fh:
                head = fh.read(8)
                fh.seek(max(0, f.stat().st_size - 8))
                tail = fh.read(8)
            if head == MCAP_MAGIC and tail != MCAP_MAGIC:
                return f"{f.name} has no summary section (it ends without the MCAP end magic)"
        elif f.suffix == ".db3":
            why = _db3_unclosed(f, check_table=not has_meta)
            if why:
                return why
    return None


def _db3_unclosed(f, check_table):
    for side, what in (("-wal", "a write-ahead log"), ("-journal", "a rollback journal")):
        q = f.with_name(f.name + side)
        if q.exists() and q.stat().st_size > 0:
            return f"{f.name} has {what} ({q.name}) with transactions not merged into it"
    if not check_table:
        return None
    try:
        con = sqlite3.connect(f"file:{f}?mode=ro&immutable=1", uri=True)
        try:
            if con.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'metadata'").fetchone() \
                    and not con.execute("SELECT 1 FROM metadata LIMIT 1").fetchone():
                return f"{f.name} has no metadata row (it is written at close)"
        finally:
            con.close()
    except sqlite3.DatabaseError:
        return None             # not for us to say: the reader reports the damage
    return None


def _truncated(p, why):
    return BagTruncatedError(f"{p}: the bag was not closed ({why}): its recording was interrupted "
                             f"(or is still going on); `ssins bag repair {p}` rebuilds its index")


def _open(p):
    try:
        reader = AnyReader([p], default_typestore=get_typestore())
        reader.open()
    except _READ_ERRORS as exc:
        why = unclosed(p)
        if why:
            raise _truncated(p, why) from None
        if isinstance(exc, FileNotFoundError):
            raise BagFormatError(f"{p}: not a rosbag ({_describe(exc)})") from None
        raise BagFormatError(f"{p}: cannot read the bag (corrupt, truncated or not a rosbag): "
                             f"{_describe(exc)}") from None
    # rosbags opens an unclosed .db3 without complaint (it ignores -wal and -journal): say so
    if p.suffix == ".db3" or (p.is_dir() and any(p.glob("*.db3"))):
        why = unclosed(p)
        if why:
            reader.close()
            raise _truncated(p, why)
    return reader


def _topic_infos(p, reader):
    try:
        return {name: TopicInfo(name, info.msgtype, info.msgcount,
                                [q for c in info.connections for q in getattr(c.ext, "offered_qos_profiles", ())])
                for name, info in reader.topics.items()}
    except _READ_ERRORS as exc:
        raise BagFormatError(f"{p}: cannot read the bag's topics (damaged index or metadata.yaml?): "
                             f"{_describe(exc)}") from None


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """``{topic: TopicInfo}`` of a bag."""
    return bag_info(path)[0]


def bag_info(path: str | Path) -> tuple[dict[str, TopicInfo], dict]:
    """``({topic: TopicInfo}, custom_data)`` of a bag."""
    p = _bag_paths(path)
    reader = _open(p)
    try:
        return _topic_infos(p, reader), _custom_data(reader)
    finally:
        reader.close()


def bag_times(path: str | Path) -> tuple[int | None, int | None]:
    """``(first, last)`` message time stamps of a bag (ns; ``(None, None)`` when it holds no message)."""
    p = _bag_paths(path)
    reader = _open(p)
    try:
        if not reader.message_count:
            return None, None
        return int(reader.start_time), int(reader.end_time) - 1        # rosbags: end = last + 1
    except _READ_ERRORS as exc:
        raise BagFormatError(f"{p}: cannot read the bag's time span (damaged index?): {_describe(exc)}") from None
    finally:
        reader.close()


def iter_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """``(topic, t_ns, message)`` of the given topics (default: all), deserialized, in bag order."""
    return _iterate(path, topics, decode=True)


def iter_raw(path: str | Path, topics: Iterable[str] | None = None, start_ns: int | None = None,
             stop_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, t_ns, serialized bytes)`` of the given topics (default: all), in bag order; only
    ``start_ns <= t_ns < stop_ns`` when given (the storage's index skips the rest)."""
    return _iterate(path, topics, decode=False, start=start_ns, stop=stop_ns)


def _iterate(path, topics, decode, start=None, stop=None):
    p = _bag_paths(path)
    reader = _open(p)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        for conn, t, raw in reader.messages(connections=conns, start=start, stop=stop):
            yield conn.topic, t, reader.deserialize(raw, conn.msgtype) if decode else raw
    except _READ_ERRORS as exc:
        raise BagFormatError(f"{p}: cannot read the bag's messages (damaged?): {_describe(exc)}") from None
    finally:
        reader.close()


def resolve_field(msgtype: str, field_name: str | None = None, channel: str | None = None) -> str:
    """The dotted field path for a request ``field_name`` and/or ``channel`` (x, y, z).

    ``ComagnetometerSample``: channel x -> ``rate_x``; ``sensor_msgs/Imu``:
    ``angular_velocity.<c>``; ``geometry_msgs/Vector3Stamped``: ``vector.<c>``.
    A given ``field_name`` wins; for the standard types a bare ``x``/``y``/``z``
    is taken as the channel.
    """
    if field_name in ("x", "y", "z") and msgtype in _CHANNEL_FIELDS and msgtype != "geometry_msgs/msg/Vector3":
        channel, field_name = field_name, None
    if field_name:
        return field_name
    c = channel or "x"
    if c not in ("x", "y", "z"):
        raise MessageTypeError(f"channel must be x, y or z, got {c!r}")
    if msgtype not in _CHANNEL_FIELDS:
        raise MessageTypeError(f"message type {msgtype} has no default rate channel; "
                               "name the numeric field to use (e.g. some.value)")
    return _CHANNEL_FIELDS[msgtype].format(c=c)


def _storage_kind(p):
    """('mcap'|'sqlite3'|'ros1'|'other', [storage files]) of a bag path."""
    if p.is_file():
        suf = p.suffix.lower()
        return {".mcap": "mcap", ".db3": "sqlite3", ".bag": "ros1"}.get(suf, "other"), [p]
    meta = p / "metadata.yaml"
    if not meta.exists():
        raise BagFormatError(f"{p}: a directory without metadata.yaml is not a rosbag2 bag")
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        storage = info["storage_identifier"]
        files = [p / Path(f).name for f in info["relative_file_paths"]]
        mode = str(info.get("compression_mode", "") or "").lower()
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagFormatError(f"{p}: invalid metadata.yaml ({_describe(exc)})") from None
    if mode not in ("", "none"):
        return "other", files
    return storage if storage in ("mcap", "sqlite3") else "other", files


def _sqlite_rows(files, topic):
    """Log times, message matrix and lengths of ``topic`` from sqlite3 storage files (bag order)."""
    logs, lens, parts = [], [], []
    for f in files:
        try:
            con = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
            try:
                cur = con.execute("SELECT messages.timestamp, messages.data FROM messages JOIN topics "
                                  "ON messages.topic_id = topics.id WHERE topics.name = ? "
                                  "ORDER BY messages.id", (topic,))
                while True:
                    rows = cur.fetchmany(65536)
                    if not rows:
                        break
                    logs.append(np.fromiter((r[0] for r in rows), np.int64, len(rows)))
                    datas = [r[1] for r in rows]
                    lens.append(np.fromiter(map(len, datas), np.int64, len(datas)))
                    parts.append(b"".join(datas))
            finally:
                con.close()
        except sqlite3.DatabaseError as exc:
            raise BagFormatError(f"{f}: corrupt sqlite3 storage ({exc})") from None
    log = np.concatenate(logs) if logs else np.zeros(0, np.int64)
    lengths = np.concatenate(lens) if lens else np.zeros(0, np.int64)
    M, lengths = cdr.stack_joined(b"".join(parts), lengths)
    return log, M, lengths


def _topic_type(p, reader, topic, expected_types):
    """(topic info, message type, a type store that defines it) of ``topic`` in the open bag."""
    topics = reader.topics
    if topic not in topics:
        avail = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(topics.items())) or "none"
        raise TopicNotFoundError(f"{p}: topic {topic!r} not found; topics in the bag: {avail}")
    info = topics[topic]
    msgtype = info.msgtype
    if msgtype is None:
        raise MessageTypeError(f"{p}: topic {topic} carries several message types")
    if expected_types and msgtype not in expected_types:
        raise MessageTypeError(f"{p}: topic {topic} has message type {msgtype}; "
                               f"expected {' or '.join(sorted(expected_types))}")
    store = reader.typestore
    if msgtype not in store.fielddefs:
        store = get_typestore()
    if msgtype not in store.fielddefs:
        raise MessageTypeError(f"{p}: no definition for message type {msgtype}")
    return info, msgtype, store


def read_series(path: str | Path, topic: str, fields: Iterable[str], *, expected_types: Iterable[str] | None = None,
                time_source: str = "auto", progress: Callable[[float], None] | None = None) -> Series:
    """Read the numeric ``fields`` (dotted paths) of ``topic`` from the bag at ``path``.

    ``expected_types``: optional collection of allowed message types;
    ``time_source``: ``"header"`` (``header.stamp``), ``"log"`` (bag log time)
    or ``"auto"`` (header when the type has one).  ``progress(fraction)`` is
    called while reading big bags.  Returns a :class:`Series`.
    """
    p = _bag_paths(path)
    reader = _open(p)
    try:
        info, msgtype, store = _topic_type(p, reader, topic, expected_types)
        numeric = cdr.numeric_fields(store, msgtype)
        has_header = "header.stamp.sec" in numeric
        if time_source == "auto":
            time_source = "header" if has_header else "log"
        if time_source == "header" and not has_header:
            raise MessageTypeError(f"{p}: {msgtype} has no header; use the bag's log time stamps")
        fields = list(fields)
        for f in fields:
            if f not in numeric:
                raise MessageTypeError(f"{p}: topic {topic} ({msgtype}) has no numeric field {f!r}; "
                                       f"numeric fields: {', '.join(numeric)}")
        want = fields + (["header.stamp.sec", "header.stamp.nanosec"] if time_source == "header" else [])
        layout = cdr.build_layout(store, msgtype)
        kind, files = _storage_kind(p)
        what = f"{p}: topic {topic}"
        custom = _custom_data(reader)
        if kind == "mcap" and layout is not None:
            logs, parts = [], []

            def sink(_topic, log_part, M, lengths):
                logs.append(log_part)
                parts.append(cdr.decode(M, lengths, layout, want, what=what))
            for f in files:
                mcapfile.read_topics(f, [topic], progress, sink=sink)
            log = np.concatenate(logs) if logs else np.zeros(0, np.int64)
            vals = {w: np.concatenate([q[w] for q in parts]) if parts else
                    np.zeros(0, layout.prims[w]) for w in want}
        elif kind == "sqlite3" and layout is not None:
            log, M, lengths = _sqlite_rows(files, topic)
            vals = cdr.decode(M, lengths, layout, want, what=what)
        else:
            log, vals = _read_generic(reader, info, store, msgtype, layout, want, what, progress)
        if log.shape[0] != info.msgcount and info.msgcount:
            raise BagFormatError(f"{what}: read {log.shape[0]} messages, the bag index lists {info.msgcount}")
    except _READ_ERRORS as exc:
        raise BagFormatError(f"{p}: cannot read topic {topic}: {_describe(exc)}") from None
    finally:
        reader.close()
    t_ns = cdr.stamps_ns(vals) if time_source == "header" else log
    values = {f: vals[f].astype(np.float64) for f in fields}
    return Series(path=str(p), topic=topic, msgtype=msgtype, t_ns=t_ns, values=values,
                  time_source=time_source, storage=kind, custom_data=custom)


def _read_generic(reader, info, store, msgtype, layout, want, what, progress):
    """Fallback: one rosbags tuple per message (ROS 1 bags, compressed rosbag2)."""
    logs, datas = [], []
    total = max(1, info.msgcount)
    for i, (_, t, raw) in enumerate(reader.messages(connections=info.connections)):
        logs.append(t)
        datas.append(bytes(raw))
        if progress is not None and i % 100000 == 0:
            progress(min(1.0, i / total))
    log = np.asarray(logs, np.int64)
    ros1 = not reader.is2
    if layout is not None:
        M, lengths = cdr.stack_messages(datas)
        return log, cdr.decode(M, lengths, layout, want, ros1=ros1, what=what)
    out = {w: np.empty(len(datas)) for w in want}
    for i, raw in enumerate(datas):
        msg = reader.deserialize(raw, msgtype)
        for w in want:
            obj = msg
            for part in w.split("."):
                obj = getattr(obj, part)
            out[w][i] = obj
    return log, out


def _custom_data(reader):
    """rosbag2 ``custom_data`` of the bag ({} for ROS 1 bags or when absent)."""
    if not reader.is2:
        return {}
    meta = getattr(getattr(reader.readers[0], "storage", None), "metadata", None)
    custom = getattr(meta, "custom", None)
    return {str(k): v for k, v in custom.items()} if isinstance(custom, dict) else {}
