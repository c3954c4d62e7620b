"""The package's BagWriter: the bulk path (write_block: numpy-laid-out MCAP message records) and
the per-message path (the recorder's) write the same messages; flush works on both storages; the
MCAP chunks carry CRCs that the ``mcap`` library checks; the numpy-built message index is the
library's record byte for byte; alignment bytes are zeroed.
"""

import numpy as np
import pytest
from mcap.data_stream import RecordBuilder
from mcap.records import MessageIndex
from rosbags.rosbag2 import Reader

from space_stable_ins.bags import mcapfile, reader
from space_stable_ins.bags.cdr import StampedEncoder
from space_stable_ins.bags.typestore import COMAG_SAMPLE, get_typestore
from space_stable_ins.bags.writer import BagWriter


def _write(path, storage, bulk):
    store = get_typestore()
    enc = StampedEncoder(store, COMAG_SAMPLE, "comag_polar")
    rng = np.random.default_rng(3)
    n = 5000                                           # several 1-MiB chunks of ~90-byte messages
    stamps = 1_000_000_000 + (np.arange(n, dtype=np.int64) + 1) * 5_000_000
    values = rng.standard_normal((n, len(enc.fields)))
    M = enc.encode(stamps, values)
    with BagWriter(path, storage) as w:
        conn = w.add_topic("/comag/raw", COMAG_SAMPLE)
        note = w.add_topic("/note", "std_msgs/msg/String")
        w.write(note, 1, bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data="start"),
                                                   "std_msgs/msg/String")))
        for part in (slice(0, 3000), slice(3000, n)):
            if bulk:
                w.write_block(conn, stamps[part], M[part])
            else:
                for t, row in zip(stamps[part].tolist(), M[part], strict=True):
                    w.write(conn, t, row.tobytes())
            assert w.flush()
        w.set_custom_data("k", "v")
    return values


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_per_message_writes_give_the_same_bag_as_the_bulk_path(tmp_path, storage):
    v_bulk = _write(tmp_path / "bulk", storage, True)
    _write(tmp_path / "plain", storage, False)
    with Reader(tmp_path / "bulk") as a, Reader(tmp_path / "plain") as b:
        ma = [(c.topic, t, bytes(d)) for c, t, d in a.messages()]
        mb = [(c.topic, t, bytes(d)) for c, t, d in b.messages()]
        assert {c.topic: c.msgcount for c in a.connections} == {c.topic: c.msgcount for c in b.connections} \
            == {"/comag/raw": 5000, "/note": 1}
    assert sorted(ma) == sorted(mb) and len(ma) == 5001
    for bag in ("bulk", "plain"):
        assert sorted(p.name for p in (tmp_path / bag).iterdir()) == \
            sorted(["metadata.yaml", f"{bag}_0.{'mcap' if storage == 'mcap' else 'db3'}"])
        s = reader.read_series(tmp_path / bag, "/comag/raw", ["rate_x", "pump_power"])
        np.testing.assert_array_equal(s.values["rate_x"], v_bulk[:, 2])
        assert s.custom_data == {"k": "v"}


@pytest.mark.parametrize("bulk", [True, False])
def test_mcap_chunks_carry_crcs_the_library_checks(tmp_path, bulk):
    from mcap.reader import make_reader
    _write(tmp_path / "bag", "mcap", bulk)
    f = next((tmp_path / "bag").glob("*.mcap"))
    with open(f, "rb") as fh:
        r = make_reader(fh, validate_crcs=True)
        summary = r.get_summary()
        assert len(summary.chunk_indexes) >= 2 and summary.statistics.message_count == 5001
        assert sum(1 for _ in r.iter_messages()) == 5001
    scan = mcapfile.scan(f)
    assert scan.complete and scan.summary and scan.n_messages == 5001 and not scan.damaged


def test_numpy_message_index_is_the_library_record():
    pairs = np.array([[5, 0], [7, 31], [6, 70]], "<u8")
    b = RecordBuilder()
    MessageIndex(channel_id=3, records=[tuple(int(x) for x in p) for p in pairs]).write(b)
    assert mcapfile._message_index(3, pairs) == b.end()


def test_alignment_bytes_are_zeroed(tmp_path):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu, NavSatFix
    imu, fix = Imu(), NavSatFix()
    imu.header.frame_id = fix.header.frame_id = "stable_element"
    store = get_typestore()
    with BagWriter(tmp_path / "z") as w:
        for topic, msg, msgtype in (("/imu", imu, "sensor_msgs/msg/Imu"), ("/fix", fix, "sensor_msgs/msg/NavSatFix")):
            raw = bytearray(serialize_message(msg))
            want = bytes(store.serialize_cdr(store.deserialize_cdr(bytes(raw), msgtype), msgtype))
            for a, b in __import__("space_stable_ins.bags.cdr", fromlist=["padding"]).padding(msgtype, 15):
                raw[a:b] = b"\xa5" * (b - a)             # what rclpy may leave there
            assert bytes(raw) != want
            w.write(w.add_topic(topic, msgtype), 1, bytes(raw))
            w.expected = getattr(w, "expected", {}) | {topic: want}
    with Reader(tmp_path / "z") as r:
        got = {c.topic: bytes(d) for c, _t, d in r.messages()}
    assert got == w.expected
