"""space_stable_ins.bags: type store, bulk codec, writer and reader, error reporting."""
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores
from rosbags.typesys import get_typestore as rosbags_typestore

from space_stable_ins.bags import (
    BagError,
    BagFormatError,
    BagNotFoundError,
    BagWriteError,
    MessageTypeError,
    TopicNotFoundError,
    cdr,
    reader,
)
from space_stable_ins.bags import typestore as tsm
from space_stable_ins.bags.writer import BagWriter
from space_stable_ins.core import rawdata

HOURS = 0.01          # 7200 samples at 200 Hz


@pytest.fixture(scope="module")
def comag_bags(tmp_path_factory):
    """The same synthetic record as an mcap and an sqlite3 bag, plus the arrays."""
    root = tmp_path_factory.mktemp("bags")
    bags = {}
    for storage in ("mcap", "sqlite3"):
        bags[storage] = root / f"raw_{storage}"
        from space_stable_ins.bags import rawdata as rawbag
        rawbag.write_bag(bags[storage], None, 200.0, HOURS, seed=3, storage=storage)
    data = rawdata.synthesize(None, 200.0, HOURS, seed=3)
    return bags, data


def _imu_msg(store, t_ns, frame, w):
    T = store.types
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    ros1 = "seq" in [f for f, _ in store.fielddefs["std_msgs/msg/Header"][1]]
    header = T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame) if ros1 else \
        T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
    return T["sensor_msgs/msg/Imu"](
        header=header, orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=T["geometry_msgs/msg/Vector3"](x=w[0], y=w[1], z=w[2]),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.8),
        linear_acceleration_covariance=np.zeros(9))


def test_typestore_registers_custom_message():
    store = tsm.get_typestore()
    assert tsm.COMAG_SAMPLE in store.fielddefs
    names = [f for f, _ in store.fielddefs[tsm.COMAG_SAMPLE][1]]
    assert names == ["header", *tsm.COMAG_FIELDS]
    text = tsm.msgdef(tsm.COMAG_SAMPLE)
    assert "float64 probe_px" in text and "std_msgs/Header header" in text


def test_bulk_encoder_matches_rosbags_serializer():
    store = tsm.get_typestore()
    for msgtype, frame in ((tsm.COMAG_SAMPLE, "comag_polar"), (tsm.VECTOR3_STAMPED, "f"),
                           (tsm.IMU, "imu_link_1")):
        enc = cdr.StampedEncoder(store, msgtype, frame)
        rng = np.random.default_rng(0)
        stamps = np.array([1, 1_000_000_001, 1_700_000_000_123_456_789], np.int64)
        vals = rng.standard_normal((3, len(enc.fields)))
        M = enc.encode(stamps, vals)
        for i in range(3):
            msg = store.deserialize_cdr(M[i].tobytes(), msgtype)
            assert bytes(store.serialize_cdr(msg, msgtype)) == M[i].tobytes()
        layout = cdr.build_layout(store, msgtype)
        dec = cdr.decode(M, np.full(3, M.shape[1]), layout, [*enc.fields, "header.stamp.nanosec"])
        assert np.array_equal(np.stack([dec[f] for f in enc.fields], -1), vals)
        assert np.array_equal(cdr.stamps_ns({"header.stamp.sec": store.deserialize_cdr(
            M[2].tobytes(), msgtype).header.stamp.sec * np.ones(1, np.int64),
            "header.stamp.nanosec": dec["header.stamp.nanosec"][2:]}), stamps[2:])


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_roundtrip_custom_message(comag_bags, storage):
    bags, data = comag_bags
    s = reader.read_series(bags[storage], "/comag/raw", list(tsm.COMAG_FIELDS))
    assert s.msgtype == tsm.COMAG_SAMPLE and s.storage == storage and s.time_source == "header"
    assert len(s) == len(data["t"])
    for f in tsm.COMAG_FIELDS:
        assert np.array_equal(s.values[f], data[f]), f
    assert np.array_equal(s.t_ns, rawdata.START_NS + np.arange(1, len(s) + 1) * 5_000_000)
    assert "space_stable_ins.calibration" in s.custom_data


def test_bulk_read_agrees_with_rosbags_deserialize(comag_bags):
    from rosbags.highlevel import AnyReader
    bags, _ = comag_bags
    s = reader.read_series(bags["mcap"], "/comag/raw", ["rate_x", "probe_py"])
    with AnyReader([bags["mcap"]]) as r:
        msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()]
    assert np.array_equal(s.values["rate_x"], [m.rate_x for m in msgs])
    assert np.array_equal(s.values["probe_py"], [m.probe_py for m in msgs])
    assert msgs[0].header.frame_id == "comag_polar"


def test_mcap_ros2_support_decodes_custom_message(comag_bags):
    """An independent reader (mcap + mcap-ros2-support) decodes the bag with the schema it carries."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    bags, data = comag_bags
    mcap_file = next(Path(bags["mcap"]).glob("*.mcap"))
    with open(mcap_file, "rb") as fh:
        rd = make_reader(fh, decoder_factories=[DecoderFactory()])
        got = [(m.rate_x, m.probe_px, m.cell_temperature, m.header.frame_id, schema.name, schema.encoding)
               for schema, _, _, m in rd.iter_decoded_messages(topics=["/comag/raw"])]
    assert len(got) == len(data["t"])
    assert got[0][3:] == ("comag_polar", tsm.COMAG_SAMPLE, "ros2msg")
    assert np.array_equal([g[0] for g in got], data["rate_x"])
    assert np.array_equal([g[1] for g in got], data["probe_px"])
    assert np.array_equal([g[2] for g in got], data["cell_temperature"])


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_standard_imu_and_vector3_topics(tmp_path, storage):
    """Bags written by another producer (rosbags per message), variable frame_id lengths."""
    store = rosbags_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / "std"
    rng = np.random.default_rng(1)
    w = rng.standard_normal((50, 3))
    T = store.types
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as wr:
        ci = wr.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        cv = wr.add_connection("/vec", "geometry_msgs/msg/Vector3Stamped", typestore=store)
        for k in range(50):
            t = 10**9 + k * 10_000_000
            wr.write(ci, t, store.serialize_cdr(_imu_msg(store, t, "imu" + "x" * (k % 7), w[k]),
                                                "sensor_msgs/msg/Imu"))
            v = T["geometry_msgs/msg/Vector3Stamped"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=k),
                                                frame_id="v"),
                vector=T["geometry_msgs/msg/Vector3"](x=w[k, 0], y=w[k, 1], z=w[k, 2]))
            wr.write(cv, t, store.serialize_cdr(v, "geometry_msgs/msg/Vector3Stamped"))
    f = reader.resolve_field("sensor_msgs/msg/Imu", None, "y")
    assert f == "angular_velocity.y"
    s = reader.read_series(path, "/imu", [f, "angular_velocity.z"])
    assert np.array_equal(s.values[f], w[:, 1]) and np.array_equal(s.values["angular_velocity.z"], w[:, 2])
    assert np.array_equal(s.t_ns, 10**9 + np.arange(50) * 10_000_000)
    s = reader.read_series(path, "/vec", [reader.resolve_field("geometry_msgs/msg/Vector3Stamped", "x")])
    assert np.array_equal(s.values["vector.x"], w[:, 0])
    assert np.array_equal(s.t_ns, 10**9 + np.arange(50))


def test_ros1_bag(tmp_path):
    store = rosbags_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "imu.bag"
    w = np.random.default_rng(2).standard_normal((40, 3))
    with Writer1(path) as wr:
        c = wr.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        for k in range(40):
            t = 5 * 10**9 + k * 5_000_000
            wr.write(c, t, store.serialize_ros1(_imu_msg(store, t, "imu_link" + "_" * (k % 3), w[k]),
                                                "sensor_msgs/msg/Imu"))
    s = reader.read_series(path, "/imu", ["angular_velocity.x", "angular_velocity.z"])
    assert s.storage == "ros1"
    assert np.array_equal(s.values["angular_velocity.x"], w[:, 0])
    assert np.array_equal(s.values["angular_velocity.z"], w[:, 2])
    assert np.array_equal(s.t_ns, 5 * 10**9 + np.arange(40) * 5_000_000)


def test_missing_bag_and_topic_and_field(comag_bags, tmp_path):
    bags, _ = comag_bags
    with pytest.raises(BagNotFoundError, match="does not exist"):
        reader.read_series(tmp_path / "nope", "/comag/raw", ["rate_x"])
    with pytest.raises(TopicNotFoundError, match=r"topic '/imu' not found; topics in the bag: /comag/raw"):
        reader.read_series(bags["mcap"], "/imu", ["rate_x"])
    with pytest.raises(MessageTypeError, match="no numeric field 'rate_z'"):
        reader.read_series(bags["mcap"], "/comag/raw", ["rate_z"])
    with pytest.raises(MessageTypeError, match="has message type space_stable_ins/msg/ComagnetometerSample; "
                                               "expected sensor_msgs/msg/Imu"):
        reader.read_series(bags["mcap"], "/comag/raw", ["rate_x"], expected_types={"sensor_msgs/msg/Imu"})
    with pytest.raises(MessageTypeError, match="no default rate channel"):
        reader.resolve_field("std_msgs/msg/String")


def test_truncated_mcap(comag_bags, tmp_path):
    bags, _ = comag_bags
    src = next(Path(bags["mcap"]).glob("*.mcap"))
    # a truncated single .mcap file ...
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    with pytest.raises(BagFormatError, match=r"cut\.mcap"):
        reader.read_series(bad, "/comag/raw", ["rate_x"])
    # ... and a rosbag2 directory whose storage file was truncated
    d = tmp_path / "cutdir"
    shutil.copytree(bags["mcap"], d)
    f = next(d.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[:-2000])
    with pytest.raises(BagFormatError) as exc:
        reader.read_series(d, "/comag/raw", ["rate_x"])
    assert str(d) in str(exc.value)


def test_corrupt_chunk_detected_by_crc(comag_bags, tmp_path):
    bags, _ = comag_bags
    d = tmp_path / "flip"
    shutil.copytree(bags["mcap"], d)
    f = next(d.glob("*.mcap"))
    raw = bytearray(f.read_bytes())
    raw[len(raw) // 3] ^= 0xFF                     # flip a byte in the middle of a chunk
    f.write_bytes(bytes(raw))
    with pytest.raises(BagFormatError, match=r"CRC mismatch|corrupt"):
        reader.read_series(d, "/comag/raw", ["rate_x"])


def test_garbage_sqlite3(comag_bags, tmp_path):
    bags, _ = comag_bags
    d = tmp_path / "garbage"
    shutil.copytree(bags["sqlite3"], d)
    f = next(d.glob("*.db3"))
    f.write_bytes(b"this is not an sqlite database " * 100)
    with pytest.raises(BagFormatError, match="garbage"):
        reader.read_series(d, "/comag/raw", ["rate_x"])
    junk = tmp_path / "junk.db3"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(BagFormatError):
        reader.bag_topics(junk)


def test_not_a_bag(tmp_path):
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagFormatError):
        reader.read_series(tmp_path / "empty_dir", "/t", ["x"])
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    with pytest.raises(BagError):
        reader.read_series(txt, "/t", ["x"])


def test_writer_refuses_existing_and_cleans_up(tmp_path):
    p = tmp_path / "b"
    with BagWriter(p) as w:
        w.add_topic("/a", tsm.VECTOR3_STAMPED)
    with pytest.raises(BagWriteError, match="exists already"):
        BagWriter(p)
    q = tmp_path / "c"
    with pytest.raises(RuntimeError), BagWriter(q) as w:
        w.add_topic("/a", tsm.VECTOR3_STAMPED)
        raise RuntimeError("boom")
    assert not q.exists()
    with pytest.raises(BagWriteError, match="unknown storage"):
        BagWriter(tmp_path / "d", storage="zip")


def test_cli_reports_bag_errors_without_traceback(comag_bags, tmp_path, capsys):
    from space_stable_ins import cli
    bags, _ = comag_bags
    assert cli.main(["allan", str(bags["mcap"]), "--topic", "/missing", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "topic '/missing' not found" in err and "Traceback" not in err
    bad = tmp_path / "cut.mcap"
    src = next(Path(bags["mcap"]).glob("*.mcap"))
    bad.write_bytes(src.read_bytes()[:1000])
    assert cli.main(["allan", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cut.mcap" in err and "Traceback" not in err
