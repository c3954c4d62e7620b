"""The package's one MCAP module: rosbag2 MCAP files written and read with the ``mcap`` library.

Records are the library's record classes (``mcap.records``: Header, Schema, Channel, Message,
Chunk, MessageIndex, ChunkIndex, Statistics, Metadata, ... with their own ``write`` and ``read``);
the top-level records of a file come from its ``StreamReader``; chunk CRCs are checked by its
``get_chunk_data_stream(validate_crc=True)``.  What no library has, and only that, is here:

* :func:`scan_records`: a numba kernel that walks the records inside a decompressed chunk and
  returns channel, log time and data offset of every message at once (one Python object per
  message is what bounds reading a 7-h 200-Hz record: bench/bench_bags.py, "our scan");
* :meth:`McapWriter.write_block`: n messages of one channel laid out as message records by
  numpy, with their message index (bench/bench_bags.py, "write_block");
* :class:`McapWriter` itself: ``mcap.writer.Writer`` can neither take a block of pre-built
  records, nor an already verified chunk (repair), nor count bytes on a file that fails (disk
  full); this writer assembles the same records in the same order (schemas and channels in the
  first chunk and repeated in the summary, statistics, chunk and metadata indexes, summary offsets).

``ssins bag repair`` and the verifying read (:func:`scan`) use the same reader: every chunk is
decompressed, its CRC checked and every inner record walked; a damaged chunk is named and left out.
"""

import contextlib
import dataclasses
import os
import struct
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import CRCValidationError, StreamReader, get_chunk_data_stream
from numba import njit

from .errors import BagFormatError

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
LIBRARY = "space_stable_ins (mcap records)"
CHUNK_BYTES = 1 << 20
MESSAGE_HEADER = 9 + 22         # opcode, length; channel id, sequence, log time, publish time
#: what the library's reader and record classes raise on damaged or truncated bytes
READ_ERRORS = (McapError, ValueError, EOFError, OverflowError, MemoryError, UnicodeDecodeError, IndexError,
               KeyError, struct.error)


# ------------------------------------------------------------------------ the numba chunk scan

@njit(cache=True)
def _scan(buf, start, end, msg_cid, msg_log, msg_off, msg_len, oth_op, oth_off, oth_len):
    """Walk the records in buf[start:end]: (n_messages, n_other, error_offset), error_offset -1
    or the offset of a record that runs past ``end``."""
    pos = start
    nm = 0
    no = 0
    while pos < end:
        if pos + 9 > end:
            return nm, no, pos
        op = buf[pos]
        ln = np.int64(0)
        for b in range(8):
            ln |= np.int64(buf[pos + 1 + b]) << (8 * b)
        body = pos + 9
        if ln < 0 or body + ln > end:
            return nm, no, pos
        if op == 5:
            if ln < 22:
                return nm, no, pos
            cid = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
            t = np.int64(0)
            for b in range(8):
                t |= np.int64(buf[body + 6 + b]) << (8 * b)
            msg_cid[nm] = cid
            msg_log[nm] = t
            msg_off[nm] = body + 22
            msg_len[nm] = ln - 22
            nm += 1
        else:
            oth_op[no] = op
            oth_off[no] = body
            oth_len[no] = ln
            no += 1
        pos = body + ln
    return nm, no, -1


def scan_records(arr: np.ndarray, start: int, end: int) -> tuple:
    """Every record in ``arr[start:end]`` (uint8 array): ``(messages, others, error_offset)``.

    ``messages``: int64 arrays ``(channel_id, log_time, data_offset, data_length)`` of the
    message records; ``others``: ``[(opcode, content offset, content length)]`` of the other
    records; ``error_offset``: -1, or the offset of the first record that runs past ``end``.
    """
    size = end - start
    cap_m, cap_o = size // MESSAGE_HEADER + 1, size // 9 + 1
    m = [np.empty(cap_m, np.int64) for _ in range(4)]
    o = [np.empty(cap_o, np.int64) for _ in range(3)]
    nm, no, err = _scan(arr, start, end, *m, *o)
    others = [(int(o[0][i]), int(o[1][i]), int(o[2][i])) for i in range(no)]
    return tuple(a[:nm] for a in m), others, int(err)


def _inner(cls, arr, off, ln):
    """A record class read from content bytes inside a chunk."""
    return cls.read(ReadDataStream(BytesIO(bytes(arr[off:off + ln]))))


# ------------------------------------------------------------------------ reading

class Damaged(Exception):
    """A record that is not what its opcode says (message: what is wrong)."""


def _decompress(data, compression):
    try:
        if compression == "zstd":
            try:
                from compression import zstd  # Python >= 3.14
            except ImportError:
                from backports import zstd
            return zstd.decompress(data)
    except Exception as exc:        # noqa: BLE001 - corrupt compressed data, whatever the codec raises
        raise Damaged(f"cannot decompress the {compression} chunk: {exc}") from None
    return data


def chunk_data(chunk: Chunk) -> np.ndarray:
    """The records of ``chunk``, decompressed and CRC-checked by the library (uint8 array); Damaged if not."""
    if chunk.compression == "zstd":     # the library reads zstd only with the zstandard package: decompress here
        chunk = dataclasses.replace(chunk, compression="", data=_decompress(chunk.data, "zstd"))
    elif chunk.compression not in ("", "lz4"):
        raise Damaged(f"unsupported chunk compression {chunk.compression!r}")
    if chunk.uncompressed_size > 1 << 34:
        raise Damaged(f"implausible uncompressed size {chunk.uncompressed_size}")
    try:
        stream, n = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(n)
    except CRCValidationError:
        raise Damaged("CRC mismatch: the chunk's bytes are not the ones written") from None
    except (*READ_ERRORS, RuntimeError) as exc:     # lz4 raises RuntimeError on corrupt frames
        raise Damaged(f"cannot decompress the {chunk.compression} chunk: {exc}") from None
    if n != chunk.uncompressed_size:
        raise Damaged(f"uncompressed size {n} != {chunk.uncompressed_size}")
    return np.frombuffer(data, np.uint8)


def _chunk_length(chunk):
    return 8 * 3 + 4 + 4 + len(chunk.compression.encode()) + 8 + len(chunk.data)


def records(path: str | Path, fh: BinaryIO | None = None) -> Iterator[tuple[Any, int, int]]:
    """``(record, start, end)`` of the top-level records of the MCAP file ``path`` (chunks not opened).

    A closed file is read through its summary by the library's ``SeekingReader`` (header, schemas,
    channels, then each chunk by its chunk index with a ``StreamReader`` at its offset, then the
    metadata, then a ``DataEnd``): the message indexes between the chunks are never parsed (one
    Python tuple per message).  Schemas and channels from the summary come with ``start`` -1; a
    chunk that cannot be read where its index says comes as a :class:`Damaged` instead of a record.
    A file without a readable summary (an unclosed recording) is walked record by record by the
    ``StreamReader`` up to the footer; a truncated or damaged record there ends the iteration with
    :class:`Truncated`.  Raises BagFormatError when the file is no MCAP."""
    path = Path(path)
    with open(path, "rb") if fh is None else contextlib.nullcontext(fh) as fh:     # a caller's file stays open
        size = os.fstat(fh.fileno()).st_size
        if size < 8 or fh.read(8) != MAGIC:
            raise BagFormatError(f"{path}: not an MCAP file (bad magic bytes)")
        indexed = _summary(fh, size)
        yield from (_indexed(fh, size, *indexed) if indexed else _linear(fh, size))


def _summary(fh, size):
    """``(header, summary, metadata)`` by the library's seeking reader; None without a usable summary."""
    try:
        fh.seek(0)
        r = SeekingReader(fh, record_size_limit=size)
        header, summary = r.get_header(), r.get_summary()
        if summary is None or summary.statistics is None:
            return None
        if summary.statistics.message_count and not summary.chunk_indexes:
            return None                                 # messages outside chunks: walk the file
        if any(c.chunk_start_offset + c.chunk_length > size for c in summary.chunk_indexes):
            return None
        metadata = list(r.iter_metadata())
    except READ_ERRORS:
        return None
    return header, summary, metadata


def _read_one(fh, offset, size):
    fh.seek(offset)
    return next(StreamReader(fh, skip_magic=True, emit_chunks=True, record_size_limit=size).records)


def _indexed(fh, size, header, summary, metadata):
    yield header, 8, 8
    for rec in list(summary.schemas.values()) + list(summary.channels.values()):
        yield rec, -1, -1
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        start, end = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
        try:
            rec = _read_one(fh, start, size)
        except READ_ERRORS as exc:
            rec = Damaged(f"unreadable record ({_describe(exc)})")
        if not isinstance(rec, (Chunk, Damaged)):
            rec = Damaged(f"a {type(rec).__name__} record where the chunk index points")
        elif isinstance(rec, Chunk) and fh.tell() != end:
            rec = Damaged("its length is not the one in the chunk index")
        yield rec, start, end
    for rec in metadata:
        yield rec, -1, -1
    yield DataEnd(data_section_crc=0), -1, -1


def _linear(fh, size):
    fh.seek(8)
    it = StreamReader(fh, skip_magic=True, emit_chunks=True, record_size_limit=size).records
    start = 8
    while True:
        try:
            rec = next(it)
        except StopIteration:
            return
        except READ_ERRORS as exc:
            raise Truncated(start, size, exc) from None
        end = fh.tell()
        if isinstance(rec, Chunk) and end - start < 9 + _chunk_length(rec):
            raise Truncated(start, size, ValueError("the chunk's length field is damaged"))
        yield rec, start, end
        start = end
        if isinstance(rec, Footer):
            return


class Truncated(Exception):
    """The MCAP file holds no whole record from ``offset`` on."""

    def __init__(self, offset: int, size: int, cause: str) -> None:
        self.offset, self.size, self.why = offset, size, _describe(cause)
        super().__init__(f"no whole MCAP record at offset {offset} of {size} bytes ({self.why})")


def _describe(exc):
    if isinstance(exc, EndOfFile):
        return "the file ends inside the record"
    text = " ".join(str(a) for a in exc.args) if exc.args else ""
    return text[:120] or type(exc).__name__


class _Collector:
    """Message bytes of the wanted topics, chunk by chunk, as byte matrices."""

    def __init__(self, topics, sink=None):
        self.topics = set(topics)
        self.channels = {}                          # id -> topic
        self.rows = {t: [] for t in self.topics}    # topic -> [(log, M, lengths)]
        self.sink = sink

    def add(self, topic, log, M, lengths):
        if self.sink is not None:
            self.sink(topic, log, M, lengths)
        else:
            self.rows[topic].append((log, M, lengths))

    def chunk(self, arr, cid, log, off, length):
        for c in np.unique(cid):
            topic = self.channels.get(int(c))
            if topic not in self.topics:
                continue
            sel = cid == c
            o, ln = off[sel], length[sel]
            width = int(ln.max())
            stride = int(o[1] - o[0]) if len(o) > 1 else width
            if np.all(ln == width) and stride >= width and np.all(np.diff(o) == stride):
                # equally spaced records of equal size (the usual case): a strided view
                M = np.lib.stride_tricks.as_strided(arr[int(o[0]):], shape=(len(o), width),
                                                    strides=(stride, 1)).copy()
            else:
                idx = o[:, None] + np.arange(width)[None, :]
                mask = np.arange(width)[None, :] < ln[:, None]
                M = np.zeros((len(o), width), np.uint8)
                M[mask] = arr[idx[mask]]
            self.add(topic, log[sel].copy(), M, ln.copy())

    def result(self):
        out = {}
        for topic, parts in self.rows.items():
            if not parts:
                out[topic] = (np.zeros(0, np.int64), np.zeros((0, 0), np.uint8), np.zeros(0, np.int64))
                continue
            width = max(p[1].shape[1] for p in parts)
            Ms = [p[1] if p[1].shape[1] == width else np.pad(p[1], ((0, 0), (0, width - p[1].shape[1])))
                  for p in parts]
            out[topic] = (np.concatenate([p[0] for p in parts]), np.concatenate(Ms),
                          np.concatenate([p[2] for p in parts]))
        return out


def read_topics(path: str | Path, topics: Iterable[str], progress: Callable[[float], None] | None = None,
                sink: Callable[[str, np.ndarray, np.ndarray, np.ndarray], None] | None = None) -> dict:
    """Messages of ``topics`` in the MCAP file ``path``, in file order (not sorted).

    Without ``sink``: ``{topic: (log_times int64 (n,), M uint8 (n, width), lengths (n,))}``.  With
    ``sink(topic, log_times, M, lengths)`` the messages are handed over chunk by chunk instead (and
    ``{}`` is returned), so a big file never needs its whole byte matrix in memory.  Raises
    :class:`BagFormatError` for a truncated or damaged file (naming the chunk).
    """
    path = Path(path)
    col = _Collector(topics, sink)
    size = max(1, path.stat().st_size)
    try:
        for rec, start, end in records(path):
            if isinstance(rec, Damaged):
                raise BagFormatError(f"{path}: the chunk at offset {start}: {rec}")
            if isinstance(rec, Chunk):
                try:
                    arr = chunk_data(rec)
                except Damaged as exc:
                    raise BagFormatError(f"{path}: the chunk at offset {start}: {exc}") from None
                (cid, log, off, length), others, err = scan_records(arr, 0, arr.shape[0])
                if err >= 0:
                    raise BagFormatError(f"{path}: the chunk at offset {start}: a damaged record at chunk "
                                         f"offset {err}")
                for op, o, n in others:
                    if op == Opcode.CHANNEL:
                        ch = _inner(Channel, arr, o, n)
                        col.channels[ch.id] = ch.topic
                if len(cid):
                    col.chunk(arr, cid, log, off, length)
                if progress is not None:
                    progress(min(1.0, end / size))
            elif isinstance(rec, Channel):
                col.channels[rec.id] = rec.topic
            elif isinstance(rec, Message):          # a file without chunks: one at a time
                topic = col.channels.get(rec.channel_id)
                if topic in col.topics:
                    M = np.frombuffer(rec.data, np.uint8)[None, :]
                    col.add(topic, np.array([rec.log_time], np.int64), M, np.array([len(rec.data)], np.int64))
            elif isinstance(rec, (DataEnd, Footer)):
                return {} if sink is not None else col.result()
    except Truncated as exc:
        raise BagFormatError(f"{path}: truncated or damaged MCAP file: {exc}") from None
    raise BagFormatError(f"{path}: truncated MCAP file (it ends without a data-end record)")


# ------------------------------------------------------------------------ the verifying scan

@dataclass
class ChunkEntry:
    """A whole chunk of a scanned file: where its record is and its rebuilt message index."""
    start: int
    end: int
    t0: int
    t1: int
    index: dict                 # channel id -> (n, 2) uint64: log time, record offset in the chunk


@dataclass
class McapScan:
    """What an MCAP file holds, as far as it is whole (:func:`scan`)."""
    path: Path
    size: int
    header: Header | None = None
    header_end: int = 0
    schemas: dict = field(default_factory=dict)       # id -> Schema
    channels: dict = field(default_factory=dict)      # id -> Channel
    outside: set = field(default_factory=set)         # ("schema" | "channel", id) found outside chunks
    chunks: list = field(default_factory=list)        # [ChunkEntry], file order
    counts: dict = field(default_factory=dict)        # channel id -> messages
    spans: dict = field(default_factory=dict)         # channel id -> (first, last) log time
    t_min: int = 2**63 - 1
    t_max: int = 0
    small: dict = field(default_factory=dict)         # channel id -> [message data] of the ``keep`` topics
    metadata: dict = field(default_factory=dict)      # metadata record name -> {key: value}
    damaged: list = field(default_factory=list)       # one line per chunk or record left out
    end: int = 0                                      # where the whole part ends
    complete: bool = False                            # a data-end record or the footer was reached
    summary: bool = False                             # the file ends with a footer and the end magic

    @property
    def n_messages(self) -> int:
        return int(sum(self.counts.values()))


def _scan_chunk(scan, rec, start, end, keep):
    arr = chunk_data(rec)
    (cid, log, doff, dlen), others, err = scan_records(arr, 0, arr.shape[0])
    if err >= 0:
        raise Damaged(f"incomplete record at chunk offset {err}")
    schemas, channels = {}, {}
    for op, o, n in others:
        try:
            if op == Opcode.SCHEMA:
                s = _inner(Schema, arr, o, n)
                schemas[s.id] = s
            elif op == Opcode.CHANNEL:
                c = _inner(Channel, arr, o, n)
                channels[c.id] = c
        except READ_ERRORS as exc:
            raise Damaged(f"a damaged {Opcode(op).name.lower()} record inside ({_describe(exc)})") from None
        if op == 0 or 0x10 <= op <= 0x7F:
            raise Damaged(f"invalid opcode 0x{op:02x} inside the chunk")
    ids = [int(c) for c in np.unique(cid)]
    unknown = [c for c in ids if c not in scan.channels and c not in channels]
    if unknown:
        raise Damaged(f"messages of channel {unknown[0]}, which has no channel record")
    for k, v in schemas.items():
        scan.schemas.setdefault(k, v)
    for k, v in channels.items():
        scan.channels.setdefault(k, v)
    index = {}
    for c in ids:
        sel = cid == c
        t = log[sel]
        order = np.argsort(t, kind="stable")
        pairs = np.empty((len(t), 2), "<u8")
        pairs[:, 0] = t[order]
        pairs[:, 1] = (doff[sel] - MESSAGE_HEADER)[order]       # the record's offset, not its data's
        index[c] = pairs
        scan.counts[c] = scan.counts.get(c, 0) + len(t)
        a, b = scan.spans.get(c, (int(pairs[0, 0]), int(pairs[-1, 0])))
        scan.spans[c] = (min(a, int(pairs[0, 0])), max(b, int(pairs[-1, 0])))
        if scan.channels[c].topic in keep:
            scan.small.setdefault(c, []).extend(bytes(arr[o:o + n]) for o, n in zip(doff[sel], dlen[sel], strict=True))
    t0, t1 = (int(log.min()), int(log.max())) if len(log) else (rec.message_start_time, rec.message_end_time)
    if len(log):
        scan.t_min, scan.t_max = min(scan.t_min, t0), max(scan.t_max, t1)
    scan.chunks.append(ChunkEntry(start, end, t0, t1, index))


def _scan_record(out: McapScan, rec, start: int, end: int, keep: set, skipped: dict) -> None:
    """One top-level record of :func:`scan` into ``out`` (a DataEnd sets ``out.complete``)."""
    if isinstance(rec, Header):
        out.header, out.header_end = rec, end
    elif isinstance(rec, Damaged):
        out.damaged.append(f"{out.path.name}: the damaged chunk at offset {start} ({rec})")
    elif isinstance(rec, Chunk):
        try:
            _scan_chunk(out, rec, start, end, keep)
        except Damaged as exc:
            out.damaged.append(f"{out.path.name}: the damaged chunk at offset {start} ({exc})")
    elif isinstance(rec, Schema):
        out.schemas.setdefault(rec.id, rec)
        if start >= 0:                  # in the data section, not (only) in the summary
            out.outside.add(("schema", rec.id))
    elif isinstance(rec, Channel):
        out.channels.setdefault(rec.id, rec)
        if start >= 0:
            out.outside.add(("channel", rec.id))
    elif isinstance(rec, Metadata):
        out.metadata[rec.name] = dict(rec.metadata)
    elif isinstance(rec, DataEnd):
        out.complete = True
    elif isinstance(rec, Message):
        skipped["message"] += 1


def scan(path: str | Path, keep: Iterable[str] = ()) -> McapScan:
    """:class:`McapScan` of the MCAP file ``path``: every record read by the library up to the data
    end (or the first one that is not whole), every chunk checked (CRC, every inner record whole,
    every message on a known channel); a damaged chunk is named in ``damaged`` and left out.  The
    message data of the topics in ``keep`` are collected in ``small``."""
    path = Path(path)
    size = path.stat().st_size
    out = McapScan(path, size)
    keep = set(keep)
    skipped: defaultdict[str, int] = defaultdict(int)
    try:
        with open(path, "rb") as fh:
            for rec, start, end in records(path, fh):
                out.end = max(out.end, end)
                _scan_record(out, rec, start, end, keep, skipped)
                if out.complete:
                    break
            if out.complete:                    # the summary: read to the footer and the end magic
                fh.seek(max(0, size - 8))
                out.summary = fh.read(8) == MAGIC
    except Truncated as exc:
        out.damaged.append(f"{path.name}: the truncated rest of the file from offset {exc.offset} "
                           f"({exc.size - exc.offset} bytes: {exc.why})")
    if out.header is None:
        raise BagFormatError(f"{path}: no MCAP header record after the magic bytes")
    for what, n in skipped.items():
        out.damaged.append(f"{path.name}: {n} {what} record(s) outside chunks (not kept by repair)")
    return out


def read_chunk(fh: BinaryIO, entry: ChunkEntry) -> Chunk:
    """The Chunk record of ``entry`` read again from the open file."""
    fh.seek(entry.start + 9)
    return Chunk.read(ReadDataStream(fh))


# ------------------------------------------------------------------------ writing

class McapWriter:
    """A rosbag2 MCAP file being written to ``fh`` (an open binary file; the caller closes it).

    Everything goes out in whole records: the header at :meth:`start`; schemas, channels and
    messages into the open chunk, written when it holds :data:`CHUNK_BYTES` or at :meth:`flush`,
    each chunk with its message indexes in one ``write``; :meth:`finish` adds the metadata record
    (rosbag2's serialized metadata), the data end, the summary and the footer.  A failed write
    raises the OSError of the file; what was written before it is a prefix of whole records
    (``ssins bag repair`` restores it).
    """

    def __init__(self, fh: BinaryIO, compression: str = "") -> None:
        if compression not in ("", "zstd"):
            raise ValueError(f"unsupported compression {compression!r}")
        self.fh = fh
        self.compression = compression
        self.pos = 0
        self.schemas: dict = {}
        self.channels: dict = {}
        self.counts: dict = defaultdict(int)
        self.t_min, self.t_max = 2**63 - 1, 0
        self._chunk_indexes: list = []
        self._metadata: list = []
        self._open_chunk()

    def _open_chunk(self):
        self._buf = RecordBuilder()
        self._index = defaultdict(list)         # channel id -> [(log time, record offset)]
        self._t0, self._t1 = 2**63 - 1, 0

    def _out(self, data):
        view = memoryview(data)
        while view:
            n = self.fh.write(view)
            if n is None:           # a non-blocking raw file that took nothing
                raise OSError("write returned None")
            view = view[n:]
            self.pos += n

    def start(self, header: "Header | None" = None) -> None:
        """The magic and the header record (``header``: one read from another file, for repair)."""
        b = RecordBuilder()
        (header or Header(PROFILE, LIBRARY)).write(b)
        self._out(MAGIC + b.end())

    def add_schema(self, name: str, encoding: str, data: bytes, sid: "int | None" = None, inline: bool = True) -> int:
        """A schema (id: the next one, or ``sid``), written into the open chunk (unless not ``inline``:
        repair, whose copied chunks hold it) and repeated in the summary."""
        sid = len(self.schemas) + 1 if sid is None else sid
        self.schemas[sid] = Schema(id=sid, data=data, encoding=encoding, name=name)
        if inline:
            self.schemas[sid].write(self._buf)
        return sid

    def add_channel(self, topic: str, encoding: str, schema_id: int, metadata: dict, cid: "int | None" = None,
                    inline: bool = True) -> int:
        """A channel (id: the next one, or ``cid``), written into the open chunk (unless not ``inline``)
        and repeated in the summary."""
        cid = len(self.channels) + 1 if cid is None else cid
        self.channels[cid] = Channel(id=cid, topic=topic, message_encoding=encoding, metadata=dict(metadata),
                                     schema_id=schema_id)
        if inline:
            self.channels[cid].write(self._buf)
        self.counts[cid] += 0
        return cid

    def write(self, cid: int, log_time: int, data: bytes) -> None:
        """One message (the recorder's path)."""
        buf = self._buf
        self._index[cid].append((log_time, buf.count))
        Message(channel_id=cid, log_time=log_time, data=data, publish_time=log_time, sequence=0).write(buf)
        self.counts[cid] += 1
        if log_time < self._t0:
            self._t0 = log_time
        if log_time > self._t1:
            self._t1 = log_time
        if buf.count > CHUNK_BYTES:
            self._close_chunk()

    def write_block(self, cid: int, times: np.ndarray, M: np.ndarray) -> None:
        """``n`` messages of equal size at once: message records laid out by numpy, chunk by chunk."""
        if self._index:
            self._close_chunk()
        prefix = self._buf.end()           # schema / channel records not yet in a chunk
        self._open_chunk()
        n, size = M.shape
        rec_t = np.dtype([("op", "u1"), ("len", "<u8"), ("cid", "<u2"), ("seq", "<u4"),
                          ("log", "<u8"), ("pub", "<u8"), ("data", f"V{size}")])
        per_chunk = max(1, CHUNK_BYTES // rec_t.itemsize)
        data_v = np.ascontiguousarray(M).view(f"V{size}")[:, 0]
        for s in range(0, n, per_chunk):
            e = min(n, s + per_chunk)
            rec = np.zeros(e - s, rec_t)
            rec["op"] = Opcode.MESSAGE
            rec["len"] = 22 + size
            rec["cid"] = cid
            rec["log"] = rec["pub"] = times[s:e]
            rec["data"] = data_v[s:e]
            offsets = len(prefix) + np.arange(e - s, dtype=np.uint64) * rec_t.itemsize
            self._emit(prefix + rec.tobytes(), {cid: _index_pairs(times[s:e], offsets)},
                       int(times[s:e].min()), int(times[s:e].max()))
            prefix = b""
        self.counts[cid] += n
        self.t_min, self.t_max = min(self.t_min, int(times.min())), max(self.t_max, int(times.max()))

    def add_chunk(self, chunk: Chunk, index: dict, t0: int, t1: int) -> None:
        """A chunk read from another file (repair), as it is, with its rebuilt message index."""
        if self._index or self._buf.count:
            self._close_chunk()
        self._write_chunk(chunk, index, t0, t1)
        for cid, pairs in index.items():
            self.counts[cid] += len(pairs)
        if index:
            self.t_min, self.t_max = min(self.t_min, t0), max(self.t_max, t1)

    def _close_chunk(self):
        body = self._buf.end()
        index = {cid: np.array(v, "<u8").reshape(-1, 2) for cid, v in self._index.items()}
        for cid in index:
            index[cid] = index[cid][np.argsort(index[cid][:, 0], kind="stable")]
        t0, t1 = self._t0, self._t1
        if index:
            self.t_min, self.t_max = min(self.t_min, t0), max(self.t_max, t1)
        self._open_chunk()
        if body:
            self._emit(body, index, t0 if index else 0, t1 if index else 0)

    def _emit(self, body, index, t0, t1):
        data = _compress(body, self.compression)
        chunk = Chunk(compression=self.compression, data=data, message_start_time=t0, message_end_time=t1,
                      uncompressed_crc=zlib.crc32(body), uncompressed_size=len(body))
        self._write_chunk(chunk, index, t0, t1)

    def _write_chunk(self, chunk, index, t0, t1):
        b = RecordBuilder()
        chunk.write(b)
        chunk_len = b.count
        offsets = {}
        for cid, pairs in index.items():
            offsets[cid] = self.pos + b.count
            b.write(_message_index(cid, pairs))
        chunk_start = self.pos
        self._out(b.end())
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_start, chunk_length=chunk_len,
            message_index_offsets=offsets, message_index_length=self.pos - chunk_start - chunk_len,
            compression=chunk.compression, compressed_size=len(chunk.data), uncompressed_size=chunk.uncompressed_size))

    def flush(self) -> None:
        """Write the open chunk (if it holds messages) and flush the file to the OS (no fsync)."""
        if self._index:
            self._close_chunk()
        self.fh.flush()

    def add_metadata(self, name: str, data: dict) -> None:
        self._metadata.append((name, dict(data)))

    def finish(self) -> None:
        """Close the open chunk; write the metadata records, the data end, the summary, the footer, the magic."""
        if self._index or self._buf.count:
            self._close_chunk()
        b = RecordBuilder()
        meta_index = []
        for name, data in self._metadata:
            start = b.count
            Metadata(name=name, metadata=data).write(b)
            meta_index.append(MetadataIndex(offset=self.pos + start, length=b.count - start, name=name))
        DataEnd(data_section_crc=0).write(b)
        summary_start = self.pos + b.count
        groups = []

        def group(opcode, items):
            start = b.count
            for item in items:
                item.write(b)
            if b.count > start:
                groups.append(SummaryOffset(group_opcode=opcode, group_start=self.pos + start,
                                            group_length=b.count - start))
        group(Opcode.SCHEMA, self.schemas.values())
        group(Opcode.CHANNEL, self.channels.values())
        n = int(sum(self.counts.values()))
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=0, channel_count=len(self.channels),
            channel_message_counts=dict(sorted(self.counts.items())),
            chunk_count=len(self._chunk_indexes), message_count=n, message_start_time=self.t_min if n else 0,
            message_end_time=self.t_max if n else 0, metadata_count=len(meta_index), schema_count=len(self.schemas))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, meta_index)
        offsets_start = self.pos + b.count
        for g in groups:
            g.write(b)
        summary = b.end()
        crc_start = summary_start - self.pos
        footer_fields = (summary_start, offsets_start)
        crc = zlib.crc32(summary[crc_start:])
        crc = zlib.crc32(bytes([Opcode.FOOTER]) + (20).to_bytes(8, "little") + footer_fields[0].to_bytes(8, "little")
                         + footer_fields[1].to_bytes(8, "little"), crc)
        Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc).write(b)
        self._out(summary + b.end() + MAGIC)
        self.fh.flush()


def _compress(body, compression):
    if compression == "zstd":
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        return zstd.compress(body)
    return body


def _index_pairs(times, offsets):
    order = np.argsort(times, kind="stable")
    pairs = np.empty((len(times), 2), "<u8")
    pairs[:, 0] = times[order]
    pairs[:, 1] = offsets[order]
    return pairs


def _message_index(cid, pairs):
    """The MessageIndex record of one channel in a chunk, its entries laid out by numpy: the same bytes
    as ``mcap.records.MessageIndex.write`` (tested), which costs one Python tuple per message."""
    body = np.uint16(cid).tobytes() + np.uint32(pairs.nbytes).tobytes() + np.ascontiguousarray(pairs, "<u8").tobytes()
    return bytes([Opcode.MESSAGE_INDEX]) + len(body).to_bytes(8, "little") + body


def schema_text(schema: Schema) -> str:
    """The definition text of a schema ('' if it is not UTF-8)."""
    try:
        return schema.data.decode("utf-8")
    except UnicodeDecodeError:
        return ""
