"""bag play: the ``ros2 bag play`` options (docs/bag_play.md), the subscriber wait, signals inside a
long gap, the end-of-stream message and the drop / gap report.

The rclpy-free rules (filter, window, play clock, read-ahead, report) are tested without DDS; the
rest runs ``ssins bag play`` (or the node) as a process on small bags written here and listens with
a node of the test's own context.  Every test stays within a few seconds.
"""

import os
import pty
import signal
import subprocess
import time

import numpy as np
import pytest
import rclpy
import yaml

from space_stable_ins.bags import play as bp
from space_stable_ins.bags.typestore import get_typestore
from space_stable_ins.bags.writer import BagWriter
from space_stable_ins.nodes import contract as tc
from space_stable_ins.nodes.adapters import cdr_stamp_ns, stamp_ns
from space_stable_ins.nodes.spinner import Spinner
from space_stable_ins.testing import NodeProcess, executable, spin_until

SCENARIO_YAML = yaml.safe_dump({"name": "play_test", "duration_h": 1.0, "imu_rate_hz": 200.0,
                                "nav_rate_hz": 10.0, "output_interval_s": 0.1}, sort_keys=False)
DT_NS = 5_000_000           # 200 Hz
IMU, ANGLES, FIX, DIAG = tc.TOPIC_IMU, tc.TOPIC_GIMBAL_ANGLES, tc.TOPIC_TRUTH_FIX, tc.TOPIC_DIAGNOSTICS


def write_bag(path, n=40, gap_after=None, gap_ns=0, diagnostics=(), extra=(), log_offset_ns=0):
    """A closed bag: the scenario at 0, n IMU samples and gimbal angles stamped (k+1) dt (a gap of
    ``gap_ns`` more after sample ``gap_after``), a truth fix every 20 samples, /diagnostics at the bag
    times ``diagnostics``, ``extra`` std_msgs/String topics with one message per IMU sample.  Log times =
    stamps + ``log_offset_ns``."""
    store = get_typestore()
    T = store.types
    cov = np.zeros(9)

    def cdr(msg):
        return bytes(store.serialize_cdr(msg, msg.__msgtype__))
    stamps = []
    with BagWriter(path, "mcap") as w:
        c = {topic: w.add_topic(topic, msgtype) for topic, msgtype in (
            (tc.TOPIC_SCENARIO, "std_msgs/msg/String"), (IMU, "sensor_msgs/msg/Imu"),
            (ANGLES, "geometry_msgs/msg/Vector3Stamped"), (FIX, "sensor_msgs/msg/NavSatFix"),
            (DIAG, "diagnostic_msgs/msg/DiagnosticArray"))}
        for x in extra:
            c[x] = w.add_topic(x, "std_msgs/msg/String")
        w.write(c[tc.TOPIC_SCENARIO], log_offset_ns, cdr(T["std_msgs/msg/String"](data=SCENARIO_YAML)))
        for k in range(n):
            ns = (k + 1) * DT_NS + (gap_ns if gap_after is not None and k > gap_after else 0)
            stamps.append(ns)
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            h = T["std_msgs/msg/Header"](stamp=stamp, frame_id="stable_element")
            v = T["geometry_msgs/msg/Vector3"](x=float(k), y=0.0, z=0.0)
            q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
            log = ns + log_offset_ns
            w.write(c[IMU], log, cdr(T["sensor_msgs/msg/Imu"](
                header=h, orientation=q, orientation_covariance=cov, angular_velocity=v,
                angular_velocity_covariance=cov, linear_acceleration=v, linear_acceleration_covariance=cov)))
            w.write(c[ANGLES], log, cdr(T["geometry_msgs/msg/Vector3Stamped"](header=h, vector=v)))
            for x in extra:
                w.write(c[x], log, cdr(T["std_msgs/msg/String"](data=f"{x} {k}")))
            if k % 20 == 19:
                status = T["sensor_msgs/msg/NavSatStatus"](status=0, service=0)
                w.write(c[FIX], log, cdr(T["sensor_msgs/msg/NavSatFix"](
                    header=h, status=status, latitude=40.0, longitude=116.3, altitude=float(k),
                    position_covariance=cov, position_covariance_type=2)))
        for ns in diagnostics:
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            w.write(c[DIAG], ns, cdr(T["diagnostic_msgs/msg/DiagnosticArray"](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""), status=[])))
    return stamps


# --------------------------------------------------------------------------- without DDS

def test_topic_filter_follows_rosbag2():
    f = bp.TopicFilter
    assert f().allows("/a")
    assert f(["/a"]).allows("/a") and not f(["/a"]).allows("/b")
    assert f(regex="/ssins/.*").allows("/ssins/imu") and not f(regex="/ssins").allows("/ssins/imu")  # whole name
    both = f(["/clock"], regex="/ssins/truth/.*")
    assert both.allows("/clock") and both.allows("/ssins/truth/fix") and not both.allows("/ssins/imu")
    excl = f(regex="/ssins/.*", exclude=["/ssins/imu"], exclude_regex=".*/fix")
    assert excl.allows("/ssins/gimbal/angles")
    assert not excl.allows("/ssins/imu") and not excl.allows("/ssins/truth/fix")
    assert not f(["/a"], exclude=["/a"]).allows("/a")          # the exclusion wins over the list
    with pytest.raises(ValueError, match="regex"):
        f(regex="(")


def test_play_window_follows_rosbag2():
    w = bp.PlayWindow.of
    assert w(10, 0.0).until_ns is None and w(10, 0.0).start_ns == 10
    assert w(10**9, 2.5).start_ns == 35 * 10**8
    assert w(0, 1.0, 2.0).until_ns == 3 * 10**9                   # duration from the offset start
    assert w(0, 0.0, 2.0, 5 * 10**9).until_ns == 5 * 10**9        # the later of duration and until
    assert w(0, 0.0, 7.0, 5 * 10**9).until_ns == 7 * 10**9
    assert w(0, 0.0, 0.0).empty                                    # duration 0: nothing (rosbag2's special case)
    assert not w(0, 0.0, 0.0, 10).empty
    assert w(0, 3.0, -1.0, 10**9).empty
    assert w(0, 0.0, -1.0, 10**9).stop_ns == 10**9 + 1             # until is inclusive


def test_play_clock_runs_pauses_jumps_and_changes_rate():
    now = [100.0]
    c = bp.PlayClock(5 * 10**9, 2.0, clock=lambda: now[0])
    now[0] += 1.0
    assert c.now_ns() == 7 * 10**9
    assert c.due(9 * 10**9) == pytest.approx(102.0)
    c.pause()
    now[0] += 10.0
    assert c.now_ns() == 7 * 10**9 and c.due(9 * 10**9) is None
    c.resume()
    now[0] += 0.5
    assert c.now_ns() == 8 * 10**9
    assert c.set_rate(1.0) and c.due(9 * 10**9) == pytest.approx(now[0] + 1.0)
    assert not c.set_rate(0.0)
    c.jump(0)
    assert c.now_ns() == 0
    fast = bp.PlayClock(0, 0.0, clock=lambda: now[0])
    assert fast.due(10**12) == now[0] and not fast.set_rate(2.0)


def test_read_ahead_keeps_order_bounds_the_queue_and_passes_errors():
    import threading
    release = threading.Event()

    def source():
        yield from range(5)
        release.wait(2.0)
        yield from range(5, 8)
    ra = bp.ReadAhead(source, 3).start()
    deadline = time.monotonic() + 2.0
    while not ra.filled() and time.monotonic() < deadline:
        time.sleep(0.001)
    assert ra._q.qsize() == 3                     # at most the queue size ahead
    got = []
    while len(got) < 5:
        item = ra.get()
        if item is not bp.EMPTY:
            got.append(item)
    starved = ra.starved                          # (the test may have taken faster than the thread refilled)
    assert ra.get() is bp.EMPTY and ra.starved == starved + 1
    assert ra.get() is bp.EMPTY and ra.starved == starved + 1     # one count per time it ran empty
    release.set()
    while (item := ra.get()) is not None:
        if item is not bp.EMPTY:
            got.append(item)
    assert got == list(range(8))
    ra.close()

    def broken():
        yield 1
        raise OSError("disk gone")
    ra = bp.ReadAhead(broken, 10).start()
    assert _drain(ra) == [1]
    with pytest.raises(OSError, match="disk gone"):
        ra.get()


def _drain(ra):
    out = []
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        try:
            item = ra.get()
        except OSError:
            if not out:
                raise
            return out
        if item is None:
            return out
        if item is not bp.EMPTY:
            out.append(item)
        if ra._done.is_set() and ra._q.empty():
            return out
    return out


def test_report_counts_gaps_against_the_topics_own_period():
    r = bp.PlayReport({"/a": 12, "/b": 3, "/c": 7}, ["/a", "/b"], {"/c": "filtered out"})
    stamps = [k * 10 for k in range(5)] + [k * 10 + 60 for k in range(5, 10)]    # 6 periods missing after 40
    for s in stamps:
        r.played("/a", s)
    for s in (0, 5, 3):
        r.played("/b", s)
    r.pass_done()
    a, b = r.analyse()["/a"], r.topics["/b"]
    assert a.period_s == pytest.approx(1e-8) and a.gaps == 1 and a.missing == 6
    assert a.largest_gap_s == pytest.approx(7e-8) and a.largest_gap_at_s == pytest.approx(4e-8)
    assert a.outside_window == 2 and b.backwards == 1
    text = "\n".join(r.lines())
    assert "/c" in text and "filtered out" in text and "1 whole pass" in text
    assert r.values()["missing /a"] == 6


def test_play_options_map_to_node_parameters():
    """Each option of ``ssins bag play`` reaches the node as its parameter (or a ROS remapping rule)."""
    from pathlib import Path

    from space_stable_ins.cli import build_parser
    from space_stable_ins.commands.bag import play_argv

    def params(*argv):
        args = build_parser().parse_args(["bag", "play", "b", *argv])
        out = play_argv(args)
        pairs = [out[i + 1] for i, a in enumerate(out) if a == "-p"]
        return {k: yaml.safe_load(v) for k, v in (a.split(":=", 1) for a in pairs)}, \
            [out[i + 1] for i, a in enumerate(out) if a == "-r"]
    base = {"bag": str(Path("b").resolve()), "pacing": "rate"}
    assert params() == (base, [])
    p, remaps = params("-l", "--start-offset", "1.5", "--playback-duration", "2", "--playback-until", "9",
                       "-d", "0.5", "--clock", "50", "-p", "--disable-keyboard-controls", "--restamp",
                       "--read-ahead-queue-size", "10", "--wait-for", "a", "b", "--min-subscribers", "2",
                       "--wait-timeout", "4", "-r", "2", "-m", "/x:=/y", "/u:=/v")
    assert p == dict(base, loop=True, start_offset_s=1.5, playback_duration_s=2.0, playback_until_s=9.0, delay_s=0.5,
                     clock_hz=50.0, start_paused=True, keyboard_controls=False, restamp=True, read_ahead_queue_size=10,
                     wait_for_subscribers=["a", "b"], min_subscribers=2, start_timeout_s=4.0, rate=2.0)
    assert remaps == ["/x:=/y", "/u:=/v"]
    assert params("--playback-until-nsec", "123")[0]["playback_until_ns"] == 123
    assert params("--clock")[0] == base                         # bare: the default rate (on already)
    assert params("--clock", "0")[0]["clock_hz"] == 0.0
    # selection: ros2's rule (--regex alone selects by it only; --all-topics: every topic)
    assert params("--regex", "/ssins/.*")[0] == dict(base, topics=[""], regex="/ssins/.*")
    assert params("--all-topics", "-x", ".*fix", "--exclude", "/a")[0] == dict(
        base, topics=[""], exclude_regex=".*fix", exclude_topics=["/a"])
    assert params("--topics", "/a", "-e", "/b.*")[0] == dict(base, topics=["/a"], regex="/b.*")


@pytest.mark.parametrize("argv, needle", [
    (["--read-ahead-queue-size", "0"], "--read-ahead-queue-size must be >= 1"),
    (["--remap", "/a"], "expected OLD:=NEW"),
    (["--clock", "-5"], "--clock must be >= 0"),
    (["--start-offset", "-1"], "--start-offset must be >= 0"),
    (["--all-topics", "--topics", "/a"], "give one of them"),
    (["--qos-profile-overrides-path", "/nonexistent.yaml"], "is not a file"),
])
def test_bad_play_options_give_one_line_and_status_2(argv, needle, capsys):
    from space_stable_ins.cli import main as ssins
    assert ssins(["bag", "play", "b", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_qos_overrides_file_in_rosbag2_format(tmp_path):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from space_stable_ins.nodes.params import NodeParameterError
    from space_stable_ins.nodes.qos_file import load_qos_overrides
    f = tmp_path / "qos.yaml"
    f.write_text("/ssins/imu: {history: keep_last, depth: 7, reliability: best_effort, durability: transient_local,"
                 " deadline: {sec: 1, nsec: 5}}\n/b: {history: keep_all}\n")
    q = load_qos_overrides(str(f))
    assert q["/ssins/imu"].depth == 7 and q["/ssins/imu"].reliability == ReliabilityPolicy.BEST_EFFORT
    assert q["/ssins/imu"].durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert q["/ssins/imu"].deadline.nanoseconds == 1_000_000_005
    assert q["/b"].history == HistoryPolicy.KEEP_ALL
    for text, needle in (("/a: {reliability: sometimes, depth: 1}", "not one of"), ("/a: {depth: -1}", "depth"),
                         ("/a: {colour: red}", "unexpected key"), ("/a: {reliability: reliable}", "History"),
                         ("/a: {depth: 1, deadline: {sec: 1}}", "nsec"), ("[1, 2]", "mapping")):
        f.write_text(text)
        with pytest.raises(NodeParameterError, match=needle):
            load_qos_overrides(str(f))
