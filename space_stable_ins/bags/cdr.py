"""The package's one CDR (ROS 2 serialization) layout: field offsets, bulk decode, bulk encode, zeroed padding.

Encoding rules (OMG XCDR1 as ROS 2 writes it; rosbags and rclpy agree):

* a 4-byte encapsulation header (byte 1 = 1 little endian, 0 big endian), then the body;
* each primitive aligned to its size (at most 8) relative to the start of the body;
* a string is a uint32 length (NUL included) followed by the bytes;
* a sequence is a uint32 count followed by the elements, aligned only when the count is non-zero;
* ROS 1: no header, no alignment, strings without NUL, little endian.

Every stamped message starts with a ``std_msgs/Header``: ``header.stamp`` at byte :data:`STAMP_AT`,
the frame_id length at :data:`FRAME_ID_AT`, its bytes right after.  Everything after the header of a
fixed-size type (``sensor_msgs/Imu``, ``NavSatFix``, ``Vector3Stamped``, ...) then sits at an offset
that depends only on the frame_id length: :func:`field_offset`, :func:`float64_span` and
:func:`padding` give it from the type store, for the node adapters and the recorder.

Bulk decoding (:func:`decode`): the messages of one topic are stacked into a byte matrix ``M``
(one row per message, zero-padded to the longest) and the offset of every field is computed for
all rows at once.  Supported: primitives, strings, nested messages, fixed arrays, sequences of
primitives (only their length is used); :func:`build_layout` returns ``None`` for anything else
and the reader falls back to per-message deserialisation.

Padding: rclpy's serializer leaves the alignment bytes as it found them in its buffer (measured:
pointer bytes), so two identical runs would give different bags.  :func:`zero_padding` and the
encoders write zeros there, as rosbags does.
"""

from collections.abc import Iterable
from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from .errors import BagFormatError, MessageTypeError

ENCAPSULATION_LE = b"\x00\x01\x00\x00"
BODY_AT = 4                 # the body starts after the encapsulation header
STAMP_AT = 4                # header.stamp.sec (int32), header.stamp.nanosec (uint32)
FRAME_ID_AT = 12            # header.frame_id: uint32 length (NUL included), then the bytes
_DTYPES = {"bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1",
           "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4",
           "int64": "i8", "uint64": "u8", "float32": "f4", "float64": "f8"}
_STRINGS = ("string", "bounded_string")
_HEADER_OPS = [("prim", "header.stamp.sec", "i4"), ("prim", "header.stamp.nanosec", "u4"),
               ("string", "header.frame_id")]


def align(pos: int, size: int) -> int:
    """``pos`` rounded up to a multiple of ``min(size, 8)`` relative to the body (CDR alignment)."""
    a = min(size, 8)
    return pos if a <= 1 else BODY_AT + ((pos - BODY_AT + a - 1) // a) * a


class Unsupported(Exception):
    """The type cannot be walked in bulk."""


def _flatten(store, msgtype, prefix, ops):
    try:
        _, fields = store.fielddefs[msgtype]
    except KeyError:
        raise Unsupported(f"type {msgtype} not in type store") from None
    for name, desc in fields:
        _flatten_desc(store, desc, prefix + name, ops)


def _flatten_desc(store, desc, path, ops):
    kind, arg = desc
    if kind == Nodetype.BASE:
        base = arg[0]
        if base in _STRINGS:
            ops.append(("string", path))
        elif base in _DTYPES:
            ops.append(("prim", path, _DTYPES[base]))
        else:
            raise Unsupported(f"base type {base}")
    elif kind == Nodetype.NAME:
        _flatten(store, arg, path + ".", ops)
    elif kind == Nodetype.ARRAY:
        sub, count = arg
        for i in range(count):
            _flatten_desc(store, sub, f"{path}[{i}]", ops)
    elif kind == Nodetype.SEQUENCE:
        sub, _ = arg
        if sub[0] == Nodetype.BASE and sub[1][0] in _DTYPES:
            ops.append(("seq", path, _DTYPES[sub[1][0]]))
        else:
            raise Unsupported(f"sequence of non-primitive at {path}")
    else:
        raise Unsupported(f"node type {kind}")


class Layout:
    """The flattened serialization ops of one message type: ("prim", path, dtype), ("string", path),
    ("seq", path, element dtype)."""

    def __init__(self, msgtype: str, ops: list) -> None:
        self.msgtype = msgtype
        self.ops = ops
        self.prims = {op[1]: op[2] for op in ops if op[0] == "prim"}

    def numeric_fields(self) -> list:
        """Dotted paths of every numeric leaf, in message order."""
        return [op[1] for op in self.ops if op[0] == "prim"]

    @property
    def fixed_after_header(self) -> bool:
        """A Header followed by primitives only: every offset is a function of the frame_id length."""
        return self.ops[:3] == _HEADER_OPS and all(op[0] == "prim" for op in self.ops[3:])


def build_layout(store: Typestore, msgtype: str) -> "Layout | None":
    """:class:`Layout` of ``msgtype`` or ``None`` when it cannot be walked in bulk."""
    ops: list = []
    try:
        _flatten(store, msgtype, "", ops)
    except Unsupported:
        return None
    return Layout(msgtype, ops)


def numeric_fields(store: Typestore, msgtype: str) -> list:
    """Numeric leaf paths of ``msgtype`` (also for types :func:`build_layout` rejects)."""
    out = []

    def walk(t, prefix):
        for name, desc in store.fielddefs[t][1]:
            kind, arg = desc
            if kind == Nodetype.BASE and arg[0] in _DTYPES:
                out.append(prefix + name)
            elif kind == Nodetype.NAME:
                walk(arg, prefix + name + ".")
    walk(msgtype, "")
    return out


# ------------------------------------------------------------------ fixed layouts (after a Header)

def _default_store():
    from .typestore import get_typestore
    return get_typestore()


@lru_cache(maxsize=256)
def fixed_layout(msgtype: str, frame_id_bytes: int) -> tuple:
    """``(fields, padding, size)`` of a Header-plus-primitives type whose frame_id has
    ``frame_id_bytes`` bytes (NUL included): ``fields`` {path: (offset, dtype code)} in message order,
    ``padding`` ((start, stop), ...) of the alignment bytes, ``size`` of the serialized message."""
    layout = build_layout(_default_store(), msgtype)
    if layout is None or not layout.fixed_after_header:
        raise MessageTypeError(f"{msgtype} is not a Header followed by fixed-size fields")
    return _place(layout, frame_id_bytes)


def _place(layout, frame_id_len):
    fields, pads = {}, []
    pos = FRAME_ID_AT + 4 + frame_id_len
    for _, path, code in layout.ops[3:]:
        size = np.dtype(code).itemsize
        at = align(pos, size)
        if at > pos:
            pads.append((pos, at))
        fields[path] = (at, code)
        pos = at + size
    return fields, tuple(pads), pos


def frame_id_bytes(data: bytes | bytearray | memoryview) -> int:
    """The frame_id length (NUL included) of a serialized message that starts with a Header."""
    return int.from_bytes(data[FRAME_ID_AT:FRAME_ID_AT + 4], "little" if data[1] == 1 else "big")


def field_offset(msgtype: str, path: str, frame_id_len: int) -> int:
    """Byte offset of the primitive ``path`` in a serialized ``msgtype`` with that frame_id length."""
    return fixed_layout(msgtype, frame_id_len)[0][path][0]


@lru_cache(maxsize=256)
def offsets(msgtype: str, paths: tuple, frame_id_len: int) -> tuple:
    """:func:`field_offset` of several fields at once (one cached call: the nodes' per-message path)."""
    return tuple(field_offset(msgtype, p, frame_id_len) for p in paths)


@lru_cache(maxsize=256)
def float64_span(msgtype: str, frame_id_len: int) -> tuple:
    """``(offset, count)`` of the float64 fields of ``msgtype``, which must follow each other
    (Imu: all 37; NavSatFix: latitude .. position_covariance[8], 12; Vector3Stamped: 3)."""
    fields = [at for at, code in fixed_layout(msgtype, frame_id_len)[0].values() if code == "f8"]
    if not fields or fields != list(range(fields[0], fields[0] + 8 * len(fields), 8)):
        raise MessageTypeError(f"{msgtype}: its float64 fields are not contiguous")
    return fields[0], len(fields)


def padding(msgtype: str, frame_id_len: int) -> tuple:
    """``[(start, stop)]`` of the alignment bytes of a fixed-layout ``msgtype`` (see :func:`fixed_layout`)."""
    return fixed_layout(msgtype, frame_id_len)[1]


class PaddingZeroer:
    """``zero(data) -> bytes`` with the alignment bytes of a serialized ``msgtype`` set to 0.

    Fixed-layout types: the padding ranges per frame_id length (cached), about 1 us a message.
    Other types (strings or sequences after the header): a rosbags round trip, which writes zeros
    (tens of us: for the low-rate topics that have such types).  Types rosbags does not know, or
    data that does not parse, are returned as they are.
    """

    def __init__(self, msgtype: str, store: Typestore | None = None) -> None:
        self.msgtype = msgtype
        self.store = store or _default_store()
        layout = build_layout(self.store, msgtype)
        self.fixed = layout is not None and layout.fixed_after_header
        self.plain = layout is not None and not self.fixed and not _can_pad(layout)

    def zero(self, data: bytes) -> bytes | memoryview:
        if self.plain:
            return data
        try:
            if self.fixed:
                pads = padding(self.msgtype, frame_id_bytes(data))
                if not pads:
                    return data
                buf = bytearray(data)
                for a, b in pads:
                    buf[a:b] = bytes(b - a)
                return bytes(buf)
            msg = self.store.deserialize_cdr(bytes(data), self.msgtype)
            return self.store.serialize_cdr(msg, self.msgtype, little_endian=data[1] == 1)
        except Exception:       # noqa: BLE001 - damaged or foreign data: recorded as it came
            return data


def _can_pad(layout):
    """Whether a walkable type can have alignment bytes: a primitive that needs them while every
    offset is still fixed, or anything but a byte after the first string or sequence."""
    pos = BODY_AT
    for i, op in enumerate(layout.ops):
        if op[0] != "prim":
            return any(o[0] != "prim" or np.dtype(o[2]).itemsize > 1 for o in layout.ops[i + 1:])
        size = np.dtype(op[2]).itemsize
        if align(pos, size) > pos:
            return True
        pos += size
    return False


# ------------------------------------------------------------------ bulk decode

def stack_messages(datas: list) -> tuple:
    """Stack a list of ``bytes`` into ``(M, lengths)``; rows zero-padded to the longest."""
    lengths = np.fromiter(map(len, datas), np.int64, len(datas))
    return stack_joined(b"".join(datas), lengths)


def stack_joined(joined: bytes, lengths: np.ndarray) -> tuple:
    """``(M, lengths)`` from the concatenated messages ``joined`` and their ``lengths``."""
    n = len(lengths)
    if n == 0:
        return np.zeros((0, 0), np.uint8), lengths
    width = int(lengths.max())
    data = np.frombuffer(joined, np.uint8)
    if np.all(lengths == width):
        return data.reshape(n, width), lengths
    M = np.zeros((n, width), np.uint8)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    mask = np.arange(width)[None, :] < lengths[:, None]
    M[mask] = data[(starts[:, None] + np.arange(width)[None, :])[mask]]
    return M, lengths


def _gather(M, pos, nbytes):
    """Bytes ``pos .. pos + nbytes`` of every row, (n, nbytes) uint8 (pos scalar or per row)."""
    if np.ndim(pos) == 0:
        return np.ascontiguousarray(M[:, int(pos):int(pos) + nbytes])
    rows = np.arange(M.shape[0])[:, None]
    return M[rows, pos[:, None] + np.arange(nbytes)[None, :]]


def _read(M, pos, dtype):
    raw = _gather(M, pos, np.dtype(dtype).itemsize)
    return raw.view(dtype)[:, 0]


def _collapse(pos):
    if np.ndim(pos) and pos.size and np.all(pos == pos[0]):
        return int(pos[0])
    return pos


def _endian(M, what):
    if M.shape[1] < 4:
        raise BagFormatError(f"{what}: serialized message shorter than the CDR header")
    kinds = M[:, 1]
    if np.all(kinds == 1):
        return "<"
    if np.all(kinds == 0):
        return ">"
    odd = (kinds != 0) & (kinds != 1)
    bad = int(np.flatnonzero(odd)[0]) if np.any(odd) else int(np.flatnonzero(kinds != kinds[0])[0])
    raise BagFormatError(f"{what} #{bad}: not CDR encoded (encapsulation header {bytes(M[bad, :4])!r})")


def decode(M: np.ndarray, lengths: np.ndarray, layout: Layout, wanted: Iterable[str], *, ros1: bool = False,
           what: str = "message") -> dict:
    """Values of the numeric fields ``wanted`` (dotted paths) for all rows of ``M``.

    Returns ``{path: ndarray}`` with each field in its own dtype.  Raises
    :class:`BagFormatError` when a row is shorter than its type requires or the
    encoding is not CDR, :class:`MessageTypeError` for an unknown field.
    """
    n = M.shape[0]
    wanted = list(wanted)
    for w in wanted:
        if w not in layout.prims:
            raise MessageTypeError(f"{what}: type {layout.msgtype} has no numeric field {w!r}; "
                                   f"numeric fields: {', '.join(layout.numeric_fields())}")
    if n == 0:
        return {w: np.zeros(0, layout.prims[w]) for w in wanted}
    endian, base = ("<", 0) if ros1 else (_endian(M, what), BODY_AT)
    out = {}
    need = set(wanted)
    pos: Any = base                     # an offset, then per message (n,) offsets

    def aligned(p, size):
        return p if ros1 else align(p, size)

    for op in layout.ops:
        if op[0] == "prim":
            dt = np.dtype(endian + op[2])
            pos = aligned(pos, dt.itemsize)
            if op[1] in need:
                _check(lengths, pos + dt.itemsize, what)
                out[op[1]] = _read(M, pos, dt).astype(dt.newbyteorder("="))
            pos = pos + dt.itemsize
        elif op[0] == "string":
            pos = aligned(pos, 4)
            _check(lengths, pos + 4, what)
            size = _read(M, pos, endian + "u4").astype(np.int64)
            if not ros1 and np.any(size < 1):
                raise BagFormatError(f"{what}: invalid string length in field {op[1]}")
            pos = _collapse(pos + 4 + size)
            _check(lengths, pos, what)
        else:   # sequence of primitives
            dt = np.dtype(endian + op[2])
            pos = aligned(pos, 4)
            _check(lengths, pos + 4, what)
            count = _read(M, pos, endian + "u4").astype(np.int64)
            pos = pos + 4
            if not ros1 and dt.itemsize > 1:
                pos = np.where(count > 0, align(pos, dt.itemsize), pos)
            pos = _collapse(pos + count * dt.itemsize)
            _check(lengths, pos, what)
        if len(out) == len(need):
            break
    return out


def _check(lengths, end, what):
    short = lengths < end
    if np.any(short):
        i = int(np.flatnonzero(short)[0])
        need = int(end if np.ndim(end) == 0 else end[i])
        raise BagFormatError(f"{what} #{i}: serialized data is truncated "
                             f"({int(lengths[i])} bytes, the type needs at least {need})")


def stamps_ns(fields: dict, sec: str = "header.stamp.sec", nsec: str = "header.stamp.nanosec") -> np.ndarray:
    """int64 nanoseconds from decoded ``sec``/``nanosec`` arrays."""
    return fields[sec].astype(np.int64) * 1_000_000_000 + fields[nsec].astype(np.int64)


# ------------------------------------------------------------------ bulk encode

class StampedEncoder:
    """Bulk little-endian CDR encoder of a Header-plus-primitives type with one frame_id
    (``ComagnetometerSample``, ``Vector3Stamped``, ``Imu``, ``NavSatFix``, ...).

    ``encode(stamps_ns, values)``: ``values`` is a mapping {dotted field path: scalar or (n,)
    array} (fields not given are zero) or an (n, k) array of the first k fields in message order
    (:attr:`fields`).  Returns an (n, size) uint8 matrix, one serialized message per row, byte for
    byte what ``typestore.serialize_cdr`` writes (padding zero).
    """

    def __init__(self, store: Typestore, msgtype: str, frame_id: str) -> None:
        layout = build_layout(store, msgtype)
        if layout is None or not layout.fixed_after_header:
            raise MessageTypeError(f"{msgtype} is not a Header followed by fixed-size fields")
        self.msgtype = msgtype
        fid = frame_id.encode() + b"\x00"
        offsets, _pads, self.size = _place(layout, len(fid))
        self.fields = list(offsets)
        names = ["enc", "sec", "nsec", "slen", "fid", *self.fields]
        formats = ["V4", "<i4", "<u4", "<u4", f"V{len(fid)}"] + ["<" + code for _, code in offsets.values()]
        at = [0, STAMP_AT, STAMP_AT + 4, FRAME_ID_AT, FRAME_ID_AT + 4] + [a for a, _ in offsets.values()]
        self.dtype = np.dtype({"names": names, "formats": formats, "offsets": at, "itemsize": self.size})
        self._fid = np.frombuffer(fid, f"V{len(fid)}")[0]
        self._slen = len(fid)
        self._enc = np.frombuffer(ENCAPSULATION_LE, "V4")[0]

    def encode(self, stamps: np.ndarray, values: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        stamps = np.asarray(stamps, np.int64)
        n = stamps.shape[0]
        rec = np.zeros(n, self.dtype)
        rec["enc"] = self._enc
        rec["sec"], rec["nsec"] = np.divmod(stamps, 1_000_000_000)
        rec["slen"] = self._slen
        rec["fid"] = self._fid
        if isinstance(values, dict):
            unknown = set(values) - set(self.fields)
            if unknown:
                raise MessageTypeError(f"{self.msgtype} has no field(s) {sorted(unknown)}; "
                                       f"fields: {', '.join(self.fields)}")
            for path, v in values.items():
                v = np.asarray(v)
                if v.ndim and v.shape != (n,):
                    raise ValueError(f"{self.msgtype}.{path}: expected a scalar or shape ({n},), got {v.shape}")
                rec[path] = v
        else:
            values = np.asarray(values)
            if values.ndim != 2 or values.shape[0] != n or values.shape[1] > len(self.fields):
                raise ValueError(f"values must have shape ({n}, k <= {len(self.fields)}), got {values.shape}")
            for j in range(values.shape[1]):
                rec[self.fields[j]] = values[:, j]
        return rec.view(np.uint8).reshape(n, self.size)

