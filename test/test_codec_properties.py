"""Property-based tests (hypothesis) of the bulk CDR decoder and encoder (bags/cdr.py).

* random messages of the project's types (and of CameraInfo, which has every construct the
  decoder walks: strings, nested messages, fixed arrays, primitive sequences, bool), serialized
  by rosbags in either byte order: :func:`cdr.decode` gives every numeric field bit for bit;
* :class:`cdr.StampedEncoder`: random stamps, frame ids and float64 values (NaN, inf, -0.0
  included) encode to exactly rosbags' serialization and decode back to the same bits.
"""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.interfaces import Nodetype

from space_stable_ins.bags import cdr
from space_stable_ins.bags.typestore import COMAG_SAMPLE, get_typestore

STORE = get_typestore()
DECODED_TYPES = ["sensor_msgs/msg/Imu", "geometry_msgs/msg/Vector3Stamped", "sensor_msgs/msg/NavSatFix",
                 "rosgraph_msgs/msg/Clock", "std_msgs/msg/Header", COMAG_SAMPLE, "sensor_msgs/msg/CameraInfo",
                 "sensor_msgs/msg/ChannelFloat32"]
ENCODED_TYPES = [COMAG_SAMPLE, "geometry_msgs/msg/Vector3Stamped", "sensor_msgs/msg/Imu"]
_INT = {"int8": (-2**7, 2**7 - 1), "uint8": (0, 2**8 - 1), "byte": (0, 255), "char": (0, 255),
        "int16": (-2**15, 2**15 - 1), "uint16": (0, 2**16 - 1), "int32": (-2**31, 2**31 - 1),
        "uint32": (0, 2**32 - 1), "int64": (-2**63, 2**63 - 1), "uint64": (0, 2**64 - 1)}
_TEXT = st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=12)


def _base(name):
    if name == "bool":
        return st.booleans()
    if name in _INT:
        return st.integers(*_INT[name])
    if name in ("float32", "float64"):
        return st.floats(width=32 if name == "float32" else 64, allow_nan=True, allow_infinity=True)
    if name in ("string", "bounded_string"):
        return _TEXT
    raise AssertionError(name)


def _field(desc):
    kind, arg = desc
    if kind == Nodetype.BASE:
        return _base(arg[0])
    if kind == Nodetype.NAME:
        return message(arg)
    sub, count = arg
    if sub[0] == Nodetype.BASE and sub[1][0] in cdr._DTYPES:
        dtype = cdr._DTYPES[sub[1][0]]
        size = st.just(count) if kind == Nodetype.ARRAY else st.integers(0, 6)
        return size.flatmap(lambda n: st.lists(_base(sub[1][0]), min_size=n, max_size=n)).map(
            lambda v: np.array(v, dtype=dtype))
    elem = _field(sub)
    return st.lists(elem, min_size=count, max_size=count) if kind == Nodetype.ARRAY else st.lists(elem, max_size=3)


def message(msgtype):
    """A hypothesis strategy of rosbags messages of ``msgtype``."""
    cls = STORE.types[msgtype]
    fields = STORE.fielddefs[msgtype][1]
    return st.fixed_dictionaries({name: _field(desc) for name, desc in fields}).map(lambda kw: cls(**kw))


def _value(msg, path):
    obj = msg
    for part in path.split("."):
        name, _, idx = part.partition("[")
        obj = getattr(obj, name)
        if idx:
            obj = obj[int(idx[:-1])]
    return obj


def _bits(values, dtype):
    a = np.asarray(values, dtype=dtype)
    return a.view(f"u{a.dtype.itemsize}") if a.dtype.kind == "f" else a


@settings(max_examples=40, deadline=None)
@given(data=st.data(), msgtype=st.sampled_from(DECODED_TYPES), little=st.booleans())
def test_decode_gives_every_numeric_field_of_random_messages(data, msgtype, little):
    msgs = data.draw(st.lists(message(msgtype), min_size=1, max_size=5))
    raws = [bytes(STORE.serialize_cdr(m, msgtype, little_endian=little)) for m in msgs]
    layout = cdr.build_layout(STORE, msgtype)
    assert layout is not None, msgtype
    M, lengths = cdr.stack_messages(raws)
    fields = layout.numeric_fields()
    out = cdr.decode(M, lengths, layout, fields, what=msgtype)
    for f in fields:
        dtype = np.dtype(layout.prims[f])
        expected = [_value(m, f) for m in msgs]
        np.testing.assert_array_equal(_bits(out[f], dtype), _bits(expected, dtype), err_msg=f)


@settings(max_examples=40, deadline=None)
@given(data=st.data(), msgtype=st.sampled_from(ENCODED_TYPES), frame_id=_TEXT)
def test_stamped_encoder_matches_rosbags_and_decodes_back(data, msgtype, frame_id):
    enc = cdr.StampedEncoder(STORE, msgtype, frame_id)
    n = data.draw(st.integers(1, 20))
    stamps = np.array(data.draw(st.lists(st.integers(0, 2**31 * 10**9 - 1), min_size=n, max_size=n)), np.int64)
    values = np.array(data.draw(st.lists(st.lists(st.floats(), min_size=len(enc.fields), max_size=len(enc.fields)),
                                         min_size=n, max_size=n)), np.float64).reshape(n, len(enc.fields))
    M = enc.encode(stamps, values)
    layout = cdr.build_layout(STORE, msgtype)
    out = cdr.decode(M, np.full(n, M.shape[1]), layout, ["header.stamp.sec", "header.stamp.nanosec", *enc.fields])
    assert cdr.stamps_ns(out).tolist() == stamps.tolist()
    np.testing.assert_array_equal(_bits(np.column_stack([out[f] for f in enc.fields]), "f8"), _bits(values, "f8"))
    # every row is byte for byte what rosbags serializes for the message with these values
    for i in range(n):
        sec, nsec = divmod(int(stamps[i]), 10**9)
        flat = {"header.stamp.sec": sec, "header.stamp.nanosec": nsec, "header.frame_id": frame_id,
                **dict(zip(enc.fields, values[i].tolist(), strict=True))}
        assert bytes(STORE.serialize_cdr(_build(msgtype, flat), msgtype)) == M[i].tobytes()


def _build(msgtype, flat, prefix=""):
    """The rosbags message of ``msgtype`` whose leaves are ``flat[dotted path]``."""
    kwargs = {}
    for name, (kind, arg) in STORE.fielddefs[msgtype][1]:
        path = prefix + name
        if kind == Nodetype.NAME:
            kwargs[name] = _build(arg, flat, path + ".")
        elif kind == Nodetype.ARRAY:
            kwargs[name] = np.array([flat[f"{path}[{i}]"] for i in range(arg[1])], cdr._DTYPES[arg[0][1][0]])
        else:
            kwargs[name] = flat[path]
    return STORE.types[msgtype](**kwargs)
