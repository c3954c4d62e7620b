"""bag_recorder, started for real as a subprocess, against a publisher node in the test process.

Checks: the start handshake (hello ack once its inputs are matched), acks
every ``ack_every`` IMU messages and for the last one, exact per-topic counts
after SIGINT and after SIGTERM (also with messages still in flight when the
signal comes), bag timestamps = header stamps, the scenario in the bag
(topic and metadata custom_data), readability with rosbags AND with the
independent ``mcap`` + ``mcap_ros2.decoder`` readers, the sqlite3 storage,
clear errors for bad output paths / parameters and for truncated or
garbage bags.
"""

import json
import shutil
import sqlite3
from pathlib import Path

import pytest
import yaml

from space_stable_ins.bags import runbag
from space_stable_ins.bags.errors import BagError
from space_stable_ins.bags.runbag import SCENARIO_KEY as CUSTOM_SCENARIO_KEY
from space_stable_ins.bags.runbag import counts_path

DT = 0.005
SCENARIO_YAML = yaml.safe_dump({"name": "recorder_test", "duration_h": 1.0, "imu_rate_hz": 200.0,
                                "nav_rate_hz": 10.0, "output_interval_s": 0.1}, sort_keys=False)
SHORT_YAML = SCENARIO_YAML.replace("duration_h: 1.0", "duration_h: 0.0001")
N_SHORT = 80             # 0.0001 h at 200 Hz in whole navigation steps (4 x 20 samples), as the simulator
TOPICS = ["/ssins/imu", "/ssins/gimbal/angles", "/ssins/nav/fix", "/clock", "/ssins/scenario",
          "/diagnostics"]


def stamp_ns(k):
    return round((k + 1) * DT * 1e9)


class Publisher:
    """The graph side for the recorder: publishes on several topics, listens to the acks."""

    def __init__(self, ctx):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Vector3Stamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu, NavSatFix
        from std_msgs.msg import Header, String

        from space_stable_ins.nodes import contract as tc
        self.node = rclpy.create_node("test_publisher", context=ctx)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        q = tc.DATA_QOS
        self.pubs = {"/ssins/imu": self.node.create_publisher(Imu, "/ssins/imu", q),
                     "/ssins/gimbal/angles": self.node.create_publisher(Vector3Stamped, "/ssins/gimbal/angles", q),
                     "/ssins/nav/fix": self.node.create_publisher(NavSatFix, "/ssins/nav/fix", q),
                     "/clock": self.node.create_publisher(Clock, "/clock", q),
                     "/diagnostics": self.node.create_publisher(DiagnosticArray, "/diagnostics", q),
                     "/ssins/scenario": self.node.create_publisher(String, "/ssins/scenario", tc.LATCHED_QOS)}
        self.types = {"imu": Imu, "v3": Vector3Stamped, "fix": NavSatFix, "clock": Clock,
                      "diag": DiagnosticArray, "str": String}
        self.acks = []
        self.node.create_subscription(Header, "/ssins/flow/ack", self._on_ack, q)
        self.sent = {t: 0 for t in self.pubs}

    def _on_ack(self, msg):
        if msg.frame_id == "bag_recorder":
            self.acks.append(msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec)

    def spin_until(self, spin_until, pred, timeout, procs):
        return spin_until(self.executor, pred, timeout, procs=procs)

    def publish_scenario(self, text=SCENARIO_YAML):
        self.pubs["/ssins/scenario"].publish(self.types["str"](data=text))
        self.sent["/ssins/scenario"] += 1

    def publish_sample(self, k, nav_every=20):
        imu = self.types["imu"]()
        imu.header.stamp.sec, imu.header.stamp.nanosec = divmod(stamp_ns(k), 1_000_000_000)
        imu.header.frame_id = "stable_element"
        imu.angular_velocity.x = float(k)
        imu.linear_acceleration.z = 9.8
        self.pubs["/ssins/imu"].publish(imu)
        ang = self.types["v3"]()
        ang.header.stamp = imu.header.stamp
        ang.header.frame_id = "stable_element"
        ang.vector.z = float(k)
        self.pubs["/ssins/gimbal/angles"].publish(ang)
        self.sent["/ssins/imu"] += 1
        self.sent["/ssins/gimbal/angles"] += 1
        if (k + 1) % nav_every == 0:
            fix = self.types["fix"]()
            fix.header.stamp = imu.header.stamp
            fix.header.frame_id = "stable_element"
            fix.latitude = 40.0 + k * 1e-9
            self.pubs["/ssins/nav/fix"].publish(fix)
            clk = self.types["clock"]()
            clk.clock = imu.header.stamp
            self.pubs["/clock"].publish(clk)
            self.sent["/ssins/nav/fix"] += 1
            self.sent["/clock"] += 1

    def publish_diagnostics(self, k):
        arr = self.types["diag"]()
        arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(stamp_ns(k), 1_000_000_000)
        self.pubs["/diagnostics"].publish(arr)
        self.sent["/diagnostics"] += 1


def start_recorder(ssins_node, bag, **params):
    p = {"output": str(bag), "topics": [*TOPICS, "/ssins/flow/ack"], "ack_every": 20,
         "wait_for": ["/ssins/imu", "/ssins/gimbal/angles", "/ssins/nav/fix", "/clock", "/diagnostics"]}
    p.update(params)
    return ssins_node("bag_recorder", params=p)


def handshake(pub, proc, spin_until):
    """Wait for the recorder's hello (ack stamp 0): it is subscribed and matched to our publishers."""
    ok = pub.spin_until(spin_until, lambda: 0 in pub.acks, 30.0, [proc])
    assert ok, f"no hello ack from bag_recorder\n{proc.describe()}"


def read_rosbags(bag):
    """{topic: [(bag timestamp, decoded message)]} and custom_data, with rosbags."""
    from rosbags.rosbag2 import Reader

    from space_stable_ins.bags.typestore import get_typestore
    store = get_typestore()
    out = {}
    with Reader(bag) as reader:
        custom = dict(reader.storage.metadata.custom or {})
        for conn, t, data in reader.messages():
            out.setdefault(conn.topic, []).append((t, store.deserialize_cdr(data, conn.msgtype)))
    return out, custom


def read_mcap(bag):
    """{topic: [(log_time, decoded message)]} with the independent mcap + mcap_ros2 readers."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    files = sorted(Path(bag).glob("*.mcap"))
    assert len(files) == 1, files
    out = {}
    with open(files[0], "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def counts_of(messages):
    return {t: len(v) for t, v in messages.items()}


def nonzero(d):
    return {k: v for k, v in d.items() if v}


# --------------------------------------------------------------------------------------------


def test_records_exact_counts_acks_and_scenario(ros_context, ssins_node, spin_until, tmp_path):
    bag = tmp_path / "run.mcap"
    pub = Publisher(ros_context)
    pub.publish_scenario()
    proc = start_recorder(ssins_node, bag, idle_ack_s=60.0)      # only the every-20 acks
    handshake(pub, proc, spin_until)
    n = 1000
    for k in range(n):
        pub.publish_sample(k)
        if k % 250 == 0:
            pub.publish_diagnostics(k)
        if k % 50 == 0:
            pub.executor.spin_once(timeout_sec=0)
    last = stamp_ns(n - 1)
    assert pub.spin_until(spin_until, lambda: last in pub.acks, 30.0, [proc]), proc.describe()
    data_acks = sorted(a for a in pub.acks if a)
    # every ack_every (20) IMU messages; 1000 = 50 x 20, so the last one is a regular ack
    assert data_acks == [stamp_ns(k) for k in range(19, n, 20)], data_acks[:5]
    assert proc.stop() == 130, proc.describe()

    expected = nonzero(pub.sent)
    counts = json.loads(counts_path(bag).read_text())
    assert nonzero(counts["counts"]) == {**expected, "/ssins/flow/ack": counts["counts"]["/ssins/flow/ack"]}
    log = proc.log()
    assert "closed" in log and "/ssins/imu" in log

    msgs, custom = read_rosbags(bag)
    got = counts_of(msgs)
    acks_in_bag = got.pop("/ssins/flow/ack")
    assert acks_in_bag == counts["counts"]["/ssins/flow/ack"] >= len(data_acks)
    assert got == expected
    # bag timestamps: header stamps (sim time); IMU in order, values intact
    imu = msgs["/ssins/imu"]
    assert [t for t, _ in imu] == [stamp_ns(k) for k in range(n)]
    assert [m.angular_velocity.x for _, m in imu] == [float(k) for k in range(n)]
    assert [t for t, _ in msgs["/clock"]] == [stamp_ns(k) for k in range(19, n, 20)]
    # the scenario: as a message and in the metadata
    assert msgs["/ssins/scenario"][0][1].data == SCENARIO_YAML
    assert custom[CUSTOM_SCENARIO_KEY] == SCENARIO_YAML
    assert runbag.scenario_text(bag) == SCENARIO_YAML
    from space_stable_ins.core import scenario
    assert scenario.loads(custom[CUSTOM_SCENARIO_KEY]).name == "recorder_test"

    mc = read_mcap(bag)
    assert counts_of(mc) == {**expected, "/ssins/flow/ack": acks_in_bag}
    assert sorted(m.angular_velocity.x for _, m in mc["/ssins/imu"]) == [float(k) for k in range(n)]
    assert sorted(t for t, _ in mc["/ssins/nav/fix"]) == [stamp_ns(k) for k in range(19, n, 20)]
    assert mc["/ssins/scenario"][0][1].data == SCENARIO_YAML


def test_last_sample_is_acked_once_its_stamped_outputs_are_recorded(ros_context, ssins_node, spin_until,
                                                                    tmp_path):
    """80 samples (the scenario's n): acks at 20, 40, 60, and at 80 (the last sample; idle flush
    disabled) - but only once the ``complete_topics`` (here the gimbal angles) are recorded up to
    the last sample's stamp."""
    bag = tmp_path / "last.mcap"
    pub = Publisher(ros_context)
    pub.publish_scenario(SHORT_YAML)
    proc = start_recorder(ssins_node, bag, idle_ack_s=60.0, complete_topics=["/ssins/gimbal/angles"])
    handshake(pub, proc, spin_until)
    assert pub.spin_until(spin_until, lambda: False, 0.3, [proc]) is False    # let the scenario arrive
    for k in range(N_SHORT - 1):
        pub.publish_sample(k)
    imu = pub.types["imu"]()                     # the last IMU sample, without its gimbal angles
    imu.header.stamp.sec, imu.header.stamp.nanosec = divmod(stamp_ns(N_SHORT - 1), 1_000_000_000)
    imu.header.frame_id = "stable_element"
    pub.pubs["/ssins/imu"].publish(imu)
    last = stamp_ns(N_SHORT - 1)
    assert pub.spin_until(spin_until, lambda: last in pub.acks, 1.5, [proc]) is False, "acked too early"
    assert sorted(a for a in pub.acks if a) == [stamp_ns(19), stamp_ns(39), stamp_ns(59)]
    ang = pub.types["v3"]()
    ang.header.stamp = imu.header.stamp
    ang.header.frame_id = "stable_element"
    pub.pubs["/ssins/gimbal/angles"].publish(ang)
    assert pub.spin_until(spin_until, lambda: last in pub.acks, 10.0, [proc]), proc.describe()
    assert sorted(a for a in pub.acks if a) == [stamp_ns(19), stamp_ns(39), stamp_ns(59), last]
    assert proc.stop() == 130


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_signal_with_messages_in_flight_loses_nothing(ros_context, ssins_node, spin_until, tmp_path, sig):
    """A burst published without waiting for acks, then the signal at once: every message is in the
    closed bag (the recorder drains what is in flight before closing), readable by both readers."""
    import signal
    bag = tmp_path / f"{sig}.mcap"
    pub = Publisher(ros_context)
    pub.publish_scenario()
    proc = start_recorder(ssins_node, bag)
    handshake(pub, proc, spin_until)
    n = 3000                      # < DATA_QOS depth 5000: nothing overwritten in the queues
    for k in range(n):
        pub.publish_sample(k)
    proc.popen.send_signal(getattr(signal, sig))
    assert proc.wait(30.0) == 128 + getattr(signal, sig), proc.describe()
    assert f"{sig}: closing the bag" in proc.log()
    msgs, custom = read_rosbags(bag)
    got = counts_of(msgs)
    got.pop("/ssins/flow/ack", None)
    assert got == nonzero(pub.sent)
    assert custom[CUSTOM_SCENARIO_KEY] == SCENARIO_YAML
    mc = counts_of(read_mcap(bag))
    mc.pop("/ssins/flow/ack", None)
    assert mc == nonzero(pub.sent)
    assert json.loads(counts_path(bag).read_text())["counts"]["/ssins/imu"] == n


def test_a_copy_in_before_the_run_s_first_message_is_refused_and_the_run_recorded(ros_context, ssins_node,
                                                                                   spin_until, tmp_path):
    """A second /ssins/imu publisher whose messages (its own counter from 1, stamps from sample 200 on)
    reach the recorder before the run's first one, as on a loaded machine: the recorder holds them until
    the run's stream shows, then records the run's 400 samples and refuses the copy's 20."""
    import time

    import rclpy

    from space_stable_ins.nodes import contract as tc
    bag = tmp_path / "copy.mcap"
    pub = Publisher(ros_context)
    copycat = rclpy.create_node("copycat", context=ros_context)
    copy = copycat.create_publisher(pub.types["imu"], "/ssins/imu", tc.DATA_QOS)
    pub.publish_scenario()
    proc = start_recorder(ssins_node, bag, idle_ack_s=60.0)
    handshake(pub, proc, spin_until)
    for k in range(200, 220):
        imu = pub.types["imu"]()
        imu.header.stamp.sec, imu.header.stamp.nanosec = divmod(stamp_ns(k), 1_000_000_000)
        imu.header.frame_id = "stable_element"
        imu.angular_velocity.x = -1.0
        copy.publish(imu)
    time.sleep(0.5)                             # the copy's messages are in first
    n = 400
    for k in range(n):
        pub.publish_sample(k)
    assert pub.spin_until(spin_until, lambda: stamp_ns(n - 1) in pub.acks, 30.0, [proc]), proc.describe()
    assert proc.stop() == 130, proc.describe()
    copycat.destroy_node()
    imu = read_rosbags(bag)[0]["/ssins/imu"]
    assert [t for t, _ in imu] == [stamp_ns(k) for k in range(n)]
    assert [m.angular_velocity.x for _, m in imu] == [float(k) for k in range(n)]
    counts = json.loads(counts_path(bag).read_text())
    assert counts["rejected"]["/ssins/imu"] == {"not from the run's publisher (publication sequence)": 20}, counts


def test_sqlite3_storage(ros_context, ssins_node, spin_until, tmp_path):
    bag = tmp_path / "run.db3"
    pub = Publisher(ros_context)
    pub.publish_scenario()
    proc = start_recorder(ssins_node, bag, storage="sqlite3")
    handshake(pub, proc, spin_until)
    n = 400
    for k in range(n):
        pub.publish_sample(k)
    assert pub.spin_until(spin_until, lambda: stamp_ns(n - 1) in pub.acks, 30.0, [proc]), proc.describe()
    assert proc.stop() == 130, proc.describe()
    msgs, custom = read_rosbags(bag)
    got = counts_of(msgs)
    got.pop("/ssins/flow/ack")
    assert got == nonzero(pub.sent)
    assert custom[CUSTOM_SCENARIO_KEY] == SCENARIO_YAML
    db = list(bag.glob("*.db3"))
    assert len(db) == 1
    with sqlite3.connect(db[0]) as con:
        (n_imu,) = con.execute("SELECT COUNT(*) FROM messages JOIN topics ON topics.id = messages.topic_id "
                               "WHERE topics.name = '/ssins/imu'").fetchone()
    assert n_imu == n
    # the project's reader (space_stable_ins.bags) reads it too
    from space_stable_ins.bags.reader import read_series
    s = read_series(bag, "/ssins/imu", ["angular_velocity.x"])
    assert s.values["angular_velocity.x"].tolist() == [float(k) for k in range(n)]


@pytest.mark.parametrize("case", ["missing", "exists", "under_a_file", "dotdot", "storage", "ack_every"])
def test_bad_output_and_parameters_exit_2_with_a_clear_message(ssins_node, tmp_path, case):
    (tmp_path / "exists").mkdir()
    (tmp_path / "exists" / "metadata.yaml").write_text("")     # a bag (a folder of sidecars only is fine)
    (tmp_path / "afile").write_text("not a directory")
    params = {"missing": {}, "exists": {"output": str(tmp_path / "exists")},
              "under_a_file": {"output": str(tmp_path / "afile" / "bag")},
              "storage": {"output": str(tmp_path / "b"), "storage": "parquet"},
              "dotdot": {"output": str(tmp_path / "b" / "..")},
              "ack_every": {"output": str(tmp_path / "b"), "ack_every": 0}}[case]
    expected = {"missing": "parameter 'output': the bag path is required", "exists": "exists already",
                "under_a_file": "is a file, not a directory", "storage": "parameter 'storage': must be one of",
                "dotdot": "names no bag", "ack_every": "parameter 'ack_every': must be >= 1"}[case]
    proc = ssins_node("bag_recorder", params=params)
    rc = proc.wait(30.0)
    log = proc.log()
    assert rc == 2, log
    line = next((ln for ln in log.splitlines() if "[bag_recorder]: parameter error: " in ln), "")
    assert expected in line, log
    assert "Traceback" not in log, log
    assert not (tmp_path / "b").exists()


def _small_bag(ros_context, ssins_node, spin_until, tmp_path):
    bag = tmp_path / "small.mcap"
    pub = Publisher(ros_context)
    pub.publish_scenario()
    proc = start_recorder(ssins_node, bag)
    handshake(pub, proc, spin_until)
    for k in range(200):
        pub.publish_sample(k)
    assert pub.spin_until(spin_until, lambda: stamp_ns(199) in pub.acks, 30.0, [proc])
    assert proc.stop() == 130
    return bag


def test_truncated_and_garbage_bags_give_clear_errors(ros_context, ssins_node, spin_until, tmp_path):
    bag = _small_bag(ros_context, ssins_node, spin_until, tmp_path)
    assert runbag.topic_counts(bag)["/ssins/imu"] == 200
    # truncated mcap file
    cut = tmp_path / "cut.mcap"
    shutil.copytree(bag, cut)
    data_file = next(cut.glob("*.mcap"))
    data_file.write_bytes(data_file.read_bytes()[: data_file.stat().st_size // 2])
    with pytest.raises(BagError, match=r"cut\.mcap.*not closed.*ssins bag repair"):
        runbag.topic_counts(cut)
    # garbage instead of the mcap
    junk = tmp_path / "junk.mcap"
    shutil.copytree(bag, junk)
    next(junk.glob("*.mcap")).write_bytes(b"this is not an mcap file" * 100)
    with pytest.raises(BagError, match=r"junk\.mcap"):
        runbag.error_series(junk)
    # metadata.yaml garbage, and no bag at all
    meta = tmp_path / "meta.mcap"
    shutil.copytree(bag, meta)
    (meta / "metadata.yaml").write_text("{{{ not yaml")
    with pytest.raises(BagError, match=r"meta\.mcap: cannot read the bag .*metadata\.yaml"):
        runbag.metadata_counts(meta)
    with pytest.raises(BagError, match="does not exist"):
        runbag.topic_counts(tmp_path / "nothing")


def test_leading_stamps_of_the_recorded_types():
    """Which types get their header stamp as bag time (the others: receive time)."""
    import struct

    from space_stable_ins.bags.typestore import leading_stamp
    from space_stable_ins.nodes.adapters import cdr_stamp_ns
    from space_stable_ins.nodes.contract import TOPIC_TYPES
    with_stamp = {t for t in set(TOPIC_TYPES.values()) if leading_stamp(t)}
    assert with_stamp == set(TOPIC_TYPES.values()) - {"std_msgs/msg/String"}
    assert not leading_stamp("std_msgs/msg/String")
    le = bytes([0, 1, 0, 0]) + struct.pack("<iI", 12, 345)
    be = bytes([0, 0, 0, 0]) + struct.pack(">iI", 12, 345)
    assert cdr_stamp_ns(le) == cdr_stamp_ns(be) == 12_000_000_345
