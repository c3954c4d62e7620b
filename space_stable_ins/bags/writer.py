"""The package's one rosbag2 writer (mcap or sqlite3): graph recorder, batch bags, raw-data bags.

``BagWriter("out/run")`` writes what ``ros2 bag record -o out/run`` writes: the directory
``out/run/`` with ``run_0.mcap`` (or ``run_0.db3``) and, at close, ``metadata.yaml``
(version 9, ``ros_distro: jazzy``); the MCAP file also holds rosbag2's metadata record, the db3
its ``metadata`` row.  The directory may exist already if it holds no bag yet (a run folder whose
logs were started first).

* mcap: :class:`mcapfile.McapWriter` (the ``mcap`` library's records; chunk CRCs set, so a
  damaged chunk is found); :meth:`BagWriter.write_block` lays out ``n`` messages at once
  (bench/bench_bags.py);
* sqlite3: rosbag2's schema through the standard ``sqlite3`` module, in WAL mode while open
  (rosbag2's "resilient" preset: an uncommitted transaction never touches the .db3, which is
  consistent on its own at every moment), back to a rollback journal at close, so a closed bag
  is the one .db3.  (rosbags' Writer names the file ``run.db3`` and offers neither a flush nor a
  bulk insert without its internals.)

:meth:`BagWriter.flush` makes what was written survive a crash of the process (mcap: the open
chunk is written and the file flushed to the OS; sqlite3: the transaction is committed).  No
fsync: power loss is not covered.  No provisional metadata.yaml: its absence marks an unclosed
bag, which ``ssins bag repair`` restores.  Every failure to write (a full disk, a read-only file
system ...) is one :class:`BagWriteError` naming the file and the errno; the bag is then left as
it was flushed (repairable) and every later call raises the same error.

Alignment bytes of the messages given to :meth:`BagWriter.write` are zeroed (:mod:`cdr`), so two
identical runs give identical bags.
"""

import contextlib
import errno as errno_mod
import os
import shutil
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Literal

import numpy as np
from rosbags.typesys.store import Typestore

from ..resources import expand_user
from . import cdr, mcapfile
from . import metadata as meta
from .errors import BagWriteError
from .metadata import BAG_VERSION, ROS_DISTRO
from .typestore import get_typestore

__all__ = ["BAG_VERSION", "STORAGES", "BagWriter", "Connection", "check_new_bag_path", "is_bag_dir", "qos_dict"]

STORAGES = ("mcap", "sqlite3")


@dataclass(frozen=True)
class Connection:
    """A topic of the bag being written."""
    id: int
    topic: str
    msgtype: str


def qos_dict(qos: Any) -> dict:
    """rclpy QoSProfile (or an object with history, depth, reliability, durability) -> a rosbag2 v9 QoS dict
    (offered_qos_profiles)."""
    name = lambda v: getattr(v, "name", str(v)).lower()       # noqa: E731 - rclpy enums, no rclpy import
    zero = {"sec": 0, "nsec": 0}
    return {"history": "keep_all" if name(qos.history) == "keep_all" else "keep_last", "depth": int(qos.depth),
            "reliability": "reliable" if name(qos.reliability) == "reliable" else "best_effort",
            "durability": "transient_local" if name(qos.durability) == "transient_local" else "volatile",
            "deadline": zero, "lifespan": zero, "liveliness": "automatic", "liveliness_lease_duration": zero,
            "avoid_ros_namespace_conventions": False}


def check_new_bag_path(output: str | Path) -> Path:
    """The bag directory to create for ``output``; BagWriteError naming what is wrong with it."""
    if not isinstance(output, (str, os.PathLike)) or not str(output).strip():
        raise BagWriteError("no bag path given")
    if "\0" in str(output):
        raise BagWriteError(f"bag path {str(output)!r} contains a NUL byte")
    path = expand_user(output)
    if path.name in ("", ".", ".."):
        raise BagWriteError(f"bag path {str(output)!r} names no bag (ends in {path.name!r})")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise BagWriteError(f"bag path {str(path)!r}: {str(parent)!r} is a file, not a directory")
    return path


def holds_bag(p: Path) -> bool:
    """Whether directory ``p`` holds a bag (metadata.yaml or a storage file)."""
    p = Path(p)
    return (p / "metadata.yaml").exists() or any(p.glob("*.mcap")) or any(p.glob("*.db3"))


def is_bag_dir(p: Path) -> bool:
    """A rosbag2 directory, or one holding nothing but a run's sidecars (or nothing): safe to replace."""
    from .runbag import SIDECARS
    p = Path(p)
    return p.is_dir() and (holds_bag(p) or all(q.name in SIDECARS for q in p.iterdir()))


def write_failed(path: str | Path, exc: BaseException) -> BagWriteError:
    """The one-line error of a failed write: the file, what the OS said and the errno's name."""
    if isinstance(exc, sqlite3.Error):
        code = getattr(exc, "sqlite_errorname", "") or type(exc).__name__
        return BagWriteError(f"cannot write {path}: {exc} ({code})")
    err = getattr(exc, "errno", None)
    name = errno_mod.errorcode.get(err or -1, "")
    why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return BagWriteError(f"cannot write {path}: {why}" + (f" ({name}, errno {err})" if name else ""))


class _Db3:
    """rosbag2's sqlite3 storage (the schema rosbag2 and rosbags write)."""

    SCHEMA = f"""
    CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
    CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
    CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
      serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL, type_description_hash TEXT NOT NULL);
    CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, encoding TEXT NOT NULL,
      encoded_message_definition TEXT NOT NULL, type_description_hash TEXT NOT NULL);
    CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL,
      data BLOB NOT NULL);
    CREATE INDEX timestamp_idx ON messages (timestamp ASC);
    INSERT INTO schema(schema_version, ros_distro) VALUES (4, '{ROS_DISTRO}');
    """

    def __init__(self, file):
        self.con = sqlite3.connect(f"file:{file}?mode=rwc", uri=True)
        self.con.execute("PRAGMA journal_mode=WAL")
        self.con.execute("PRAGMA synchronous=NORMAL")
        self.con.executescript(self.SCHEMA)
        self.insert = "INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)"

    def add_schema(self, msgtype, encoding, text, digest):
        self.con.execute("INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                         "type_description_hash) VALUES (?, ?, ?, ?)", (msgtype, encoding, text, digest))

    def add_topic(self, cid, topic, msgtype, qos_text, digest):
        self.con.execute("INSERT INTO topics VALUES (?, ?, ?, ?, ?, ?)", (cid, topic, msgtype, "cdr", qos_text, digest))

    def write(self, cid, t, data):
        self.con.execute(self.insert, (cid, t, data))

    def write_block(self, cid, times, M):
        size = M.shape[1]
        raw = M.tobytes()
        self.con.executemany(self.insert, ((cid, t, raw[i * size:(i + 1) * size])
                                           for i, t in enumerate(times.tolist())))

    def flush(self):
        self.con.commit()

    def finish(self, metadata_text):
        self.con.execute("INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)",
                         (BAG_VERSION, metadata_text))
        self.con.commit()
        self.con.execute("PRAGMA journal_mode=DELETE")      # one self-contained .db3 (checkpoints the WAL)
        self.con.close()

    def abandon(self):
        with contextlib.suppress(sqlite3.Error):
            self.con.close()


class BagWriter:
    """A rosbag2 bag being written; a context manager (or :meth:`open` / :meth:`close`).

    ``storage`` is ``"mcap"`` (default) or ``"sqlite3"``; ``compress=True`` (mcap only)
    zstd-compresses the chunks.  With ``overwrite=True`` an existing bag directory at ``path`` is
    replaced.  If the ``with`` block raises anything but a write failure, the partial bag is removed.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", *, typestore: Typestore | None = None,
                 overwrite: bool = False, compress: bool = False) -> None:
        self.path = check_new_bag_path(path)
        if storage not in STORAGES:
            raise BagWriteError(f"unknown storage format {storage!r}; use one of {sorted(STORAGES)}")
        if compress and storage != "mcap":
            raise BagWriteError("compression is only supported for mcap storage")
        if self.path.exists():
            if not self.path.is_dir() or (holds_bag(self.path) and not overwrite):
                raise BagWriteError(f"{self.path} exists already; remove it or choose another output")
            if holds_bag(self.path):
                shutil.rmtree(self.path)
        self.storage = storage
        self.compression = "zstd" if compress else ""
        self.typestore = typestore or get_typestore()
        self.file = meta.storage_file(self.path, storage)
        self.connections: dict = {}
        self.custom: dict = {}
        self._topics: dict = {}             # connection id -> metadata.Topic
        self._schemas: dict = {}            # msgtype -> schema id (mcap)
        self._zero: dict = {}               # connection id -> cdr.PaddingZeroer
        self._counts: dict = {}
        self._t = [2**63 - 1, 0]
        self._fh: BinaryIO | None = None
        self._st: Any = None                # mcapfile.McapWriter or _Db3 once open
        self.failed: BagWriteError | None = None                 # the BagWriteError once a write failed
        self.closed = False

    # -- open, close -------------------------------------------------------------
    def open(self) -> "BagWriter":
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            if self.storage == "mcap":
                self._fh = open(self.file, "xb", buffering=0)     # noqa: SIM115 -- the writer's, closed by close()
                self._st = mcapfile.McapWriter(self._fh, self.compression)
                self._st.start()
            else:
                self._st = _Db3(self.file)
        except (OSError, sqlite3.Error) as exc:
            self._release()
            raise BagWriteError(f"cannot create bag {self.path}: {write_failed(self.file, exc)}") from None
        return self

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Literal[False]:
        if exc_type is None:
            self.close()
        else:
            self._release()
            if not isinstance(exc, BagWriteError) or self.failed is None:
                shutil.rmtree(self.path, ignore_errors=True)
        return False

    def _release(self):
        if isinstance(self._st, _Db3):
            self._st.abandon()
        if self._fh is not None:
            with contextlib.suppress(OSError):
                self._fh.close()
        self._fh = self._st = None

    def _fail(self, exc):
        self.failed = write_failed(self.file, exc)
        self._release()
        raise self.failed from None

    def _check(self):
        if self.failed is not None:
            raise self.failed
        if self._st is None:
            raise BagWriteError(f"{self.path}: the bag is not open")

    def close(self) -> dict:
        """Close the bag (index, summary, metadata.yaml); returns the counts per topic.

        A bag whose writing failed is released as it was flushed (no metadata.yaml: repairable) and
        the write failure raised again."""
        if self.closed:
            return self.counts
        if self.failed is not None:
            raise self.failed
        if self._st is None:
            return self.counts
        info = self.metadata()
        try:
            if self.storage == "mcap":
                self._st.add_metadata("rosbag2", {"serialized_metadata": meta.serialized(info)})
                self._st.finish()
                assert self._fh is not None     # the MCAP file, open since open()
                self._fh.close()
            else:
                self._st.finish(meta.serialized(info))
            self._fh = self._st = None
            meta.write_yaml(self.path, info)
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc)
        self.closed = True
        return self.counts

    def metadata(self) -> dict:
        """The metadata.yaml contents of what is written so far."""
        topics = []
        for cid, t in self._topics.items():
            t.count = self._counts[cid]
            topics.append(t)
        n = sum(self._counts.values())
        return meta.bag_metadata(self.storage, [self.file], [(topics, self._t[0] if n else 0, self._t[1] if n else 0)],
                                 self.custom, self.compression)

    @property
    def counts(self) -> dict:
        return {topic: int(self._counts[conn.id]) for topic, conn in self.connections.items()}

    # -- topics, custom data -----------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos: Any = None) -> Connection:
        """Register ``topic`` with ``msgtype`` (definition from the type store); returns the connection.

        ``qos``: the rclpy QoS it was recorded with (stored as offered_qos_profiles).
        """
        self._check()
        if topic in self.connections:
            raise BagWriteError(f"{self.path}: topic {topic} added twice")
        try:
            text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            digest = self.typestore.hash_rihs01(msgtype)
        except Exception as exc:    # noqa: BLE001 - KeyError, TypesysError: a type the store lacks
            raise BagWriteError(f"{self.path}: cannot add topic {topic} ({msgtype}): unknown type ({exc})") from None
        qos = [qos_dict(qos)] if qos is not None else []
        cid = len(self.connections) + 1
        try:
            if self.storage == "mcap":
                if msgtype not in self._schemas:
                    self._schemas[msgtype] = self._st.add_schema(msgtype, "ros2msg", text.encode())
                self._st.add_channel(topic, "cdr", self._schemas[msgtype],
                                     {"offered_qos_profiles": meta.qos_text(qos), "topic_type_hash": digest})
            else:
                if msgtype not in self._schemas:
                    self._st.add_schema(msgtype, "ros2msg", text, digest)
                    self._schemas[msgtype] = len(self._schemas) + 1
                self._st.add_topic(cid, topic, msgtype, meta.qos_text(qos), digest)
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc)
        conn = Connection(cid, topic, msgtype)
        self.connections[topic] = conn
        self._topics[cid] = meta.Topic(topic, msgtype, "cdr", qos, digest)
        self._counts[cid] = 0
        self._zero[cid] = cdr.PaddingZeroer(msgtype, self.typestore).zero
        return conn

    def set_custom_data(self, key: str, value: str) -> None:
        """rosbag2 ``custom_data`` entry (string value) stored in metadata.yaml (and in the storage file)."""
        self.custom[str(key)] = str(value)

    # -- messages --------------------------------------------------------------
    def write(self, connection: Connection, timestamp_ns: int, data: bytes | bytearray | memoryview) -> None:
        """One serialized message; its alignment bytes are zeroed."""
        if self.failed is not None or self._st is None:
            self._check()
        cid = connection.id
        try:
            self._st.write(cid, timestamp_ns, self._zero[cid](data))
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc)
        self._counts[cid] += 1
        t = self._t
        if timestamp_ns < t[0]:
            t[0] = timestamp_ns
        if timestamp_ns > t[1]:
            t[1] = timestamp_ns

    def write_block(self, connection: Connection, times_ns: np.ndarray, M: np.ndarray) -> None:
        """``n`` serialized messages of equal size: ``times_ns`` (n,) int64 log times, ``M`` (n, size) uint8
        (the bulk encoders of :mod:`cdr` write zero padding)."""
        times = np.asarray(times_ns, np.int64)
        M = np.asarray(M, np.uint8)
        if M.ndim != 2 or M.shape[0] != times.shape[0]:
            raise ValueError("M must be (n, size) with one row per time stamp")
        self._check()
        if len(times) == 0:
            return
        try:
            self._st.write_block(connection.id, times, M)
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc)
        self._counts[connection.id] += len(times)
        self._t = [min(self._t[0], int(times.min())), max(self._t[1], int(times.max()))]

    def flush(self) -> bool:
        """Make everything written so far durable against a crash of this process."""
        self._check()
        try:
            self._st.flush()
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc)
        return True
