"""Bulk (vectorised) decoding and encoding of serialized ROS messages with numpy.

Decoding one message at a time with ``typestore.deserialize_cdr`` costs a few
microseconds per message in Python; a 7-h record at 200 Hz (Sect. 5.2:
5.04 M samples) would take tens of seconds.  Here the serialized messages of
one topic are stacked into a byte matrix ``M`` (one row per message, padded
with zeros to the longest) and the byte offset of every field is computed for
all rows at once by walking the type's field list, following the encoding
rules exactly:

* CDR (ROS 2): a 4-byte encapsulation header (byte 1 = 1 little endian,
  0 big endian), then each primitive aligned to its size (at most 8) relative
  to the start of the body; a string is a uint32 length (including the NUL)
  followed by the bytes; a sequence is a uint32 count followed by the
  elements, aligned only when the count is non-zero (as rosbags does);
* ROS 1: no header, no alignment, strings without NUL, little endian.

Supported: primitives, strings, nested messages, fixed arrays of anything
supported, sequences of primitives (only their length is used).  Sequences of
messages or strings cannot be walked in bulk: :func:`build_layout` returns
``None`` and the reader falls back to per-message deserialisation.
"""

import numpy as np

from rosbags.interfaces import Nodetype

from .errors import BagFormatError, MessageTypeError

_DTYPES = {"bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1",
           "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4",
           "int64": "i8", "uint64": "u8", "float32": "f4", "float64": "f8"}
_STRINGS = ("string", "bounded_string")


class Unsupported(Exception):
    """The type cannot be walked in bulk."""


def _flatten(store, msgtype, prefix, ops):
    """Append the serialization ops of ``msgtype`` to ``ops`` (recursive)."""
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
    """The flattened serialization ops of one message type."""

    def __init__(self, msgtype, ops):
        self.msgtype = msgtype
        self.ops = ops
        self.prims = {op[1]: op[2] for op in ops if op[0] == "prim"}

    def numeric_fields(self):
        """Dotted paths of every numeric leaf, in message order."""
        return [op[1] for op in self.ops if op[0] == "prim"]


def build_layout(store, msgtype):
    """:class:`Layout` of ``msgtype`` or ``None`` when it cannot be walked in bulk."""
    ops = []
    try:
        _flatten(store, msgtype, "", ops)
    except Unsupported:
        return None
    return Layout(msgtype, ops)


def numeric_fields(store, msgtype):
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


def stack_messages(datas):
    """Stack a list of ``bytes`` into ``(M, lengths)``; rows zero-padded to the longest."""
    lengths = np.fromiter(map(len, datas), np.int64, len(datas))
    return stack_joined(b"".join(datas), lengths)


def stack_joined(joined, lengths):
    """``(M, lengths)`` from the concatenated messages ``joined`` and their ``lengths``."""
    n = len(lengths)
    if n == 0:
        return np.zeros((0, 0), np.uint8), lengths
    width = int(lengths.max())
    joined = np.frombuffer(joined, np.uint8)
    if np.all(lengths == width):
        return joined.reshape(n, width), lengths
    M = np.zeros((n, width), np.uint8)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    mask = np.arange(width)[None, :] < lengths[:, None]
    M[mask] = joined[(starts[:, None] + np.arange(width)[None, :])[mask]]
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


def decode(M, lengths, layout, wanted, *, ros1=False, what="message"):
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
    out = {}
    if n == 0:
        return {w: np.zeros(0, layout.prims[w]) for w in wanted}
    if ros1:
        endian, base = "<", 0
    else:
        if M.shape[1] < 4:
            raise BagFormatError(f"{what}: serialized message shorter than the CDR header")
        kinds = M[:, 1]
        if np.all(kinds == 1):
            endian = "<"
        elif np.all(kinds == 0):
            endian = ">"
        else:
            bad = int(np.flatnonzero((kinds != 0) & (kinds != 1))[0]) if np.any((kinds != 0) & (kinds != 1)) \
                else int(np.flatnonzero(kinds != kinds[0])[0])
            raise BagFormatError(f"{what} #{bad}: not CDR encoded (encapsulation header {bytes(M[bad, :4])!r})")
        base = 4
    need = set(wanted)
    pos = base

    def align(p, a):
        if ros1 or a <= 1:
            return p
        return base + ((p - base + a - 1) // a) * a

    for op in layout.ops:
        if op[0] == "prim":
            dt = np.dtype(endian + op[2])
            pos = align(pos, min(dt.itemsize, 8))
            if op[1] in need:
                _check(lengths, pos + dt.itemsize, what)
                out[op[1]] = _read(M, pos, dt).astype(dt.newbyteorder("="))
            pos = pos + dt.itemsize
        elif op[0] == "string":
            pos = align(pos, 4)
            _check(lengths, pos + 4, what)
            size = _read(M, pos, endian + "u4").astype(np.int64)
            if not ros1 and np.any(size < 1):
                raise BagFormatError(f"{what}: invalid string length in field {op[1]}")
            pos = _collapse(pos + 4 + size)
            _check(lengths, pos, what)
        else:   # sequence of primitives
            dt = np.dtype(endian + op[2])
            pos = align(pos, 4)
            _check(lengths, pos + 4, what)
            count = _read(M, pos, endian + "u4").astype(np.int64)
            pos = pos + 4
            a = min(dt.itemsize, 8)
            if not ros1 and a > 1:
                pos = np.where(count > 0, align(pos, a), pos)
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


def stamps_ns(fields, sec="header.stamp.sec", nsec="header.stamp.nanosec"):
    """int64 nanoseconds from decoded ``sec``/``nanosec`` arrays."""
    return fields[sec].astype(np.int64) * 1_000_000_000 + fields[nsec].astype(np.int64)


# ---------------------------------------------------------------- encoding

class StampedF64Encoder:
    """Bulk CDR (little endian) encoder for types made of a ``std_msgs/Header``
    followed only by float64 fields (``ComagnetometerSample``,
    ``geometry_msgs/Vector3Stamped``, ``sensor_msgs/Imu``, ...).

    ``encode(stamps_ns, values)`` returns an (n, size) uint8 matrix, one
    serialized message per row, identical to ``typestore.serialize_cdr``.
    """

    def __init__(self, store, msgtype, frame_id):
        layout = build_layout(store, msgtype)
        expect = [("prim", "header.stamp.sec", "i4"), ("prim", "header.stamp.nanosec", "u4"),
                  ("string", "header.frame_id")]
        if layout is None or layout.ops[:3] != expect or \
                any(op[0] != "prim" or op[2] != "f8" for op in layout.ops[3:]):
            raise MessageTypeError(f"{msgtype} is not a Header followed by float64 fields")
        self.msgtype = msgtype
        self.fields = [op[1] for op in layout.ops[3:]]
        fid = frame_id.encode() + b"\x00"
        head = 8 + 4 + len(fid)                       # body bytes up to the end of frame_id
        pad = (-head) % 8
        k = len(self.fields)
        spec = [("enc", "V4"), ("sec", "<i4"), ("nsec", "<u4"), ("slen", "<u4"),
                ("fid", f"V{len(fid)}")]
        if pad:
            spec.append(("pad", f"V{pad}"))
        if k:
            spec.append(("v", "<f8", (k,)))
        self.dtype = np.dtype(spec)
        self.size = self.dtype.itemsize
        self._fid = np.frombuffer(fid, f"V{len(fid)}")[0]
        self._enc = np.frombuffer(b"\x00\x01\x00\x00", "V4")[0]
        self.k = k

    def encode(self, stamps, values):
        """Serialize n messages: ``stamps`` int64 ns (n,), ``values`` float64 (n, k) in field order."""
        stamps = np.asarray(stamps, np.int64)
        values = np.asarray(values, np.float64)
        n = stamps.shape[0]
        if values.shape != (n, self.k):
            raise ValueError(f"values must have shape ({n}, {self.k}), got {values.shape}")
        rec = np.zeros(n, self.dtype)
        rec["enc"] = self._enc
        sec, nsec = np.divmod(stamps, 1_000_000_000)
        rec["sec"] = sec
        rec["nsec"] = nsec
        rec["slen"] = len(self._fid.tobytes())
        rec["fid"] = self._fid
        if self.k:
            rec["v"] = values
        return rec.view(np.uint8).reshape(n, self.size)
