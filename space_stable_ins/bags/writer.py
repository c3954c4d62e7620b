"""Writing rosbag2 bags (mcap or sqlite3) with bulk message writes.

:class:`BagWriter` wraps :class:`rosbags.rosbag2.Writer` (so metadata.yaml,
the schema/message-definition records, QoS and custom data are exactly what
rosbags writes) and adds :meth:`BagWriter.write_block`, which writes ``n``
already-serialized messages of equal size at once:

* mcap: the chunk (message records), its message index and chunk index are
  built with numpy, 1 MiB per chunk as rosbags does, with the chunk CRC filled
  in; about 30x faster than one ``Writer.write`` call per message;
* sqlite3: one ``executemany`` per block.

Should the rosbags internals this relies on ever change, ``write_block``
falls back to one ``Writer.write`` per message (same file, just slower).
"""

import shutil
import zlib
from collections import defaultdict
from io import BytesIO
from itertools import repeat
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk, write_record, write_string
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

from .errors import BagWriteError
from .typestore import get_typestore

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
CHUNK_BYTES = 1 << 20


class _BulkMcapWriter(McapWriter):
    """rosbags' MCAP storage writer plus a vectorised block write."""

    def write_block(self, connection, times, M):
        cid = connection.id
        if any(self.chunk.msgs.values()):
            self.close_chunk()
        prefix = self.chunk.bio.getvalue()        # schema/channel records not yet in a chunk
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        n, size = M.shape
        rec_t = np.dtype([("op", "u1"), ("len", "<u8"), ("cid", "<u2"), ("seq", "<u4"),
                          ("log", "<u8"), ("pub", "<u8"), ("data", f"V{size}")])
        per_chunk = max(1, CHUNK_BYTES // rec_t.itemsize)
        data_v = np.ascontiguousarray(M).view(f"V{size}")[:, 0]
        for s in range(0, n, per_chunk):
            e = min(n, s + per_chunk)
            rec = np.zeros(e - s, rec_t)
            rec["op"] = 0x05
            rec["len"] = 22 + size
            rec["cid"] = cid
            rec["log"] = times[s:e]
            rec["pub"] = times[s:e]
            rec["data"] = data_v[s:e]
            body = prefix + rec.tobytes()
            offsets = len(prefix) + np.arange(e - s, dtype=np.uint64) * rec_t.itemsize
            prefix = b""
            self._emit_chunk(cid, times[s:e], offsets, body)

    def _emit_chunk(self, cid, times, offsets, body):
        t0, t1 = int(times.min()), int(times.max())
        rec = BytesIO()
        rec.write(np.array([t0, t1, len(body)], "<u8").tobytes())
        rec.write(np.array([zlib.crc32(body)], "<u4").tobytes())
        compressed = self.compressor(body)
        write_string(rec, self.compression)
        rec.write(np.array([len(compressed)], "<u8").tobytes())
        rec.write(compressed)
        chunk_start = self.bio.tell()
        write_record(self.bio, 0x06, rec)
        chunk_end = self.bio.tell()
        # message index of the one channel in this chunk, sorted by log time
        order = np.argsort(times, kind="stable")
        pairs = np.empty((len(times), 2), "<u8")
        pairs[:, 0] = times[order]
        pairs[:, 1] = offsets[order]
        index_offset = self.bio.tell()
        rec = BytesIO()
        rec.write(np.array([cid], "<u2").tobytes())
        rec.write(np.array([pairs.nbytes], "<u4").tobytes())
        rec.write(pairs.tobytes())
        write_record(self.bio, 0x07, rec)
        # chunk index (written in the summary section by McapWriter.close)
        rec = BytesIO()
        rec.write(np.array([t0, t1, chunk_start, chunk_end - chunk_start], "<u8").tobytes())
        rec.write(np.array([10], "<u4").tobytes())
        rec.write(np.array([cid], "<u2").tobytes())
        rec.write(np.array([index_offset], "<u8").tobytes())
        rec.write(np.array([self.bio.tell() - chunk_end], "<u8").tobytes())
        write_string(rec, self.compression)
        rec.write(np.array([len(compressed), len(body)], "<u8").tobytes())
        self.chunks.append(rec)
        self.message_start_time = min(t0, self.message_start_time)
        self.message_end_time = max(t1, self.message_end_time)
        self.channel_stats[cid] += len(times)


class _BulkSqlite3Writer(Sqlite3Writer):
    def write_block(self, connection, times, M):
        n, size = M.shape
        raw = memoryview(np.ascontiguousarray(M).tobytes())
        rows = zip(repeat(connection.id), times.tolist(), (raw[i * size:(i + 1) * size] for i in range(n)))
        self.cursor.executemany('INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)', rows)


class _Writer(Writer):
    STORAGE_PLUGINS = {StoragePlugin.SQLITE3: _BulkSqlite3Writer, StoragePlugin.MCAP: _BulkMcapWriter}


class BagWriter:
    """A rosbag2 bag being written.  Use as a context manager.

    ``storage`` is ``"mcap"`` (default) or ``"sqlite3"``; ``compress=True``
    (mcap only) zstd-compresses the chunks.  With ``overwrite=True`` an
    existing bag directory at ``path`` is replaced.  If the ``with`` block
    raises, the partial bag is removed.
    """

    def __init__(self, path, storage="mcap", *, typestore=None, overwrite=False, compress=False):
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagWriteError(f"unknown storage format {storage!r}; use one of {sorted(STORAGES)}")
        if self.path.exists():
            if not overwrite:
                raise BagWriteError(f"{self.path} exists already; remove it or choose another output")
            if self.path.is_dir() and (self.path / "metadata.yaml").exists():
                shutil.rmtree(self.path)
            else:
                raise BagWriteError(f"{self.path} exists and is not a rosbag2 directory; not overwriting it")
        self.storage = storage
        self.typestore = typestore or get_typestore()
        try:
            self._w = _Writer(self.path, version=9, storage_plugin=STORAGES[storage])
            if compress:
                if storage != "mcap":
                    raise BagWriteError("compression is only supported for mcap storage")
                self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        except WriterError as exc:
            raise BagWriteError(f"{self.path}: {exc}") from None
        self._open = False

    def __enter__(self):
        try:
            self._w.open()
        except (WriterError, OSError) as exc:
            raise BagWriteError(f"cannot create bag {self.path}: {exc}") from None
        self._open = True
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            try:
                self._w.close()
            except Exception:   # noqa: BLE001 - the original error matters, not this one
                pass
            self._open = False
            shutil.rmtree(self.path, ignore_errors=True)
        return False

    def close(self):
        if self._open:
            self._w.close()
            self._open = False

    def add_topic(self, topic, msgtype):
        """Register ``topic`` with ``msgtype`` (definition from the type store); returns the connection."""
        try:
            return self._w.add_connection(topic, msgtype, typestore=self.typestore)
        except (WriterError, KeyError) as exc:
            raise BagWriteError(f"{self.path}: cannot add topic {topic} ({msgtype}): {exc}") from None

    def set_custom_data(self, key, value):
        """rosbag2 ``custom_data`` entry (string value) stored in metadata.yaml."""
        self._w.set_custom_data(key, str(value))

    def write(self, connection, timestamp_ns, data):
        """One serialized message."""
        self._w.write(connection, int(timestamp_ns), data)

    def write_block(self, connection, times_ns, M):
        """``n`` serialized messages of equal size: ``times_ns`` (n,) int64 log times, ``M`` (n, size) uint8."""
        times = np.asarray(times_ns, np.int64)
        M = np.asarray(M, np.uint8)
        if M.ndim != 2 or M.shape[0] != times.shape[0]:
            raise ValueError("M must be (n, size) with one row per time stamp")
        if len(times) == 0:
            return
        storage = self._w.storage
        if hasattr(storage, "write_block") and hasattr(self._w, "counts") and \
                self._w.compression_mode != CompressionMode.MESSAGE:
            storage.write_block(connection, times, M)
            self._w.counts[connection.id] += len(times)
            self._w.min_timestamp = min(self._w.min_timestamp, int(times.min()))
            self._w.max_timestamp = max(self._w.max_timestamp, int(times.max()))
        else:                                        # pragma: no cover - fallback
            raw = M.tobytes()
            size = M.shape[1]
            for i, t in enumerate(times.tolist()):
                self._w.write(connection, t, raw[i * size:(i + 1) * size])
