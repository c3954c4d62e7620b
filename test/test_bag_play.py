"""bag play: the ``ros2 bag play`` options (docs/bag_play.md), the subscriber wait, signals inside a
long gap, the end-of-stream message and the drop / gap report.

The rclpy-free rules (filter, window, play clock, read-ahead, report) are tested without DDS; the
rest runs ``ssins bag play`` (or the node) as a process on small bags written here and listens with
a node of the test's own context.  Every test stays within a few seconds.
"""

import itertools
import os
import pty
import re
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


def write_bag(path, n=40, gap_after=None, gap_ns=0, diagnostics=(), extra=(), log_offset_ns=0, velocity=False):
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
        if velocity:
            c[tc.TOPIC_TRUTH_VELOCITY] = w.add_topic(tc.TOPIC_TRUTH_VELOCITY, "geometry_msgs/msg/Vector3Stamped")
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
                if velocity:
                    w.write(c[tc.TOPIC_TRUTH_VELOCITY], log, cdr(T["geometry_msgs/msg/Vector3Stamped"](
                        header=h, vector=v)))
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
    c.hold(10)
    now[0] += 1.0
    assert c.now_ns() == 10                       # held (the delay before a pass)
    c.jump(10)
    now[0] += 1.0
    assert c.now_ns() == 10 + 10**9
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
    assert len(ra) == 3                           # at most the queue size ahead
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
        if ra._done.is_set() and not len(ra):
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


def test_nodes_yaml_documents_every_bag_play_parameter_with_its_default():
    from pathlib import Path

    from space_stable_ins.nodes.bag_play import OWN_PARAMS
    doc = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "nodes.yaml").read_text())
    documented = doc["bag_play"]["ros__parameters"]
    declared = {p.name: p.default for p in OWN_PARAMS if p.name != "bag"}
    assert set(documented) == set(declared)
    for name, default in declared.items():
        assert type(documented[name]) is type(default) and documented[name] == default, name


# --------------------------------------------------------------------------- with DDS

class Listener:
    """A node of the test's context that records what bag play publishes: (topic, stamp ns, wall time)."""

    def __init__(self, ctx, topics, name="listener", more=None):
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Header
        self.node = rclpy.create_node(name, context=ctx)
        self.got = []
        self.end = []
        self.subs = []
        for topic, cls in topics.items():
            self.add(topic, cls)
        self.clock = []
        self.subs.append(self.node.create_subscription(
            Clock, tc.TOPIC_CLOCK, lambda m: self.clock.append((stamp_ns(m.clock), time.monotonic())), tc.DATA_QOS))
        self.end_at = []
        self.subs.append(self.node.create_subscription(
            Header, tc.TOPIC_END, lambda m: (self.end.append(m), self.end_at.append(time.monotonic())),
            tc.qos_for(tc.TOPIC_END)))
        if more is not None:              # the test's own subscriptions, before the executor takes the node
            more(self)
        self.spinner = Spinner(self.node)

    def add(self, topic, cls, qos=tc.DATA_QOS):
        def cb(data):
            self.got.append((topic, cdr_stamp_ns(data), time.monotonic()))
        self.subs.append(self.node.create_subscription(cls, topic, cb, qos, raw=True))

    def stamps(self, topic):
        return [s for x, s, _ in self.got if x == topic]

    def until(self, predicate, timeout, procs=()):
        return spin_until(self.spinner, predicate, timeout, procs)


@pytest.fixture
def play(ros_env, tmp_path):
    """``play(bag, *argv, stdin=None, name="play")``: ``ssins bag play BAG ARGV...`` as a process (its output
    in tmp_path; with ``stdin``, a terminal for the keys: (Popen, log path)); all stopped at teardown."""
    procs = []

    def start(bag, *argv, stdin=None, name="play"):
        log = tmp_path / f"{name}.log"
        if stdin is None:
            proc = NodeProcess.console("ssins", ["bag", "play", str(bag), *argv], ros_env, log, name=name)
            procs.append(proc)
            return proc
        with open(log, "wb") as out:
            popen = subprocess.Popen([executable("ssins"), "bag", "play", str(bag), *argv], env=ros_env,
                                     stdin=stdin, stdout=out, stderr=subprocess.STDOUT)
        procs.append(popen)
        return popen, log

    yield start
    for proc in procs:
        if isinstance(proc, NodeProcess):
            proc.stop()
        elif proc.poll() is None:
            proc.kill()
            proc.wait(5.0)


def test_no_subscriber_one_line_and_exit_1_within_the_timeout(play, tmp_path):
    """Default: at least one subscriber per played data topic; --wait-for names nodes instead."""
    bag = tmp_path / "bag"
    write_bag(bag)
    by_topic = play(bag, "--wait-timeout", "1.5", name="default")
    by_name = play(bag, "--topics", IMU, "--wait-for", "ghost", "--min-subscribers", "0",
                   "--wait-timeout", "1.5", name="named")
    for proc in (by_topic, by_name):
        assert proc.wait_for_log("waiting for"), proc.describe()
        t0 = time.monotonic()
        assert proc.wait(20.0) == 1, proc.describe()
        assert time.monotonic() - t0 < 1.5 + 3.0, proc.describe()
    errors = [x for x in by_topic.log().splitlines() if "ERROR" in x]
    assert len(errors) == 1 and "Traceback" not in by_topic.log(), by_topic.describe()
    assert f"nobody subscribed to {ANGLES}, {IMU}, {FIX} within 1.5 s" in errors[0]
    assert "--min-subscribers 0" in errors[0] and tc.TOPIC_SCENARIO not in errors[0]   # latched: not waited for
    assert "no subscription of ghost on the played topics" in by_name.log(), by_name.describe()
    assert "play report" not in by_topic.log()      # nothing was played


def test_a_late_subscriber_loses_nothing(play, ros_context, tmp_path):
    """The first samples of a rate-2 play went out before the subscribers matched and were lost: now the
    play waits for them; with the default topics, for what mechanization and error_monitor take (IMU,
    gimbal angles, truth fix), not for the truth velocity no node of the graph takes."""
    from geometry_msgs.msg import Vector3Stamped
    from sensor_msgs.msg import Imu, NavSatFix
    bag = tmp_path / "bag"
    stamps = write_bag(bag, n=60, velocity=True)
    proc = play(bag, "--rate", "2")
    assert proc.wait_for_log("waiting for"), proc.describe()
    assert tc.TOPIC_TRUTH_VELOCITY in proc.log()                     # played ...
    time.sleep(0.5)
    assert proc.alive() and "play report" not in proc.log()
    lis = Listener(ros_context, {IMU: Imu, ANGLES: Vector3Stamped, FIX: NavSatFix})     # ... not waited for
    assert lis.until(lambda: lis.end, 20.0, [proc]), proc.describe()
    assert lis.stamps(IMU) == stamps and lis.stamps(ANGLES) == stamps   # every sample, in order
    assert lis.stamps(FIX) == stamps[19::20]
    assert stamp_ns(lis.end[0].stamp) == stamps[-1] and lis.end[0].frame_id == "bag_play"
    assert proc.wait(10.0) == 0, proc.describe()
    assert "subscribers matched after" in proc.log()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_inside_a_long_gap_stops_the_play_within_a_second(sig, play, ros_context, tmp_path):
    """A /diagnostics message stamped in wall time 1.8e9 s after the others: the play waits for it, and a
    stop signal ends the wait (130 / 143) within a second (it used to be ignored for minutes)."""
    from diagnostic_msgs.msg import DiagnosticArray
    bag = tmp_path / "bag"
    write_bag(bag, n=10, diagnostics=[10**9, 1_797_435_495_499_000_000])
    lis = Listener(ros_context, {DIAG: DiagnosticArray})
    proc = play(bag, "--topics", DIAG, "--rate", "1")
    # the first /diagnostics (bag time 1 s) arrives (the listener's own one aside), then the gap
    assert lis.until(lambda: 10**9 in lis.stamps(DIAG), 30.0, [proc]), proc.describe()
    time.sleep(0.3)
    t0 = time.monotonic()
    proc.send(sig)
    assert proc.wait(5.0) == 128 + sig, proc.describe()
    assert time.monotonic() - t0 < 1.0, proc.describe()
    assert not lis.until(lambda: lis.end, 0.3)               # a finite play cut short: no end of stream
    assert "stopped before the end" in proc.log() and "Traceback" not in proc.log(), proc.describe()


def call(node, spinner, srv_type, name, request=None, timeout=10.0):
    """Call a service of the play; its response."""
    client = node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=timeout), f"no service {name}"
    future = client.call_async(request if request is not None else srv_type.Request())
    assert spin_until(spinner, future.done, timeout), f"{name}: no response"
    node.destroy_client(client)
    return future.result()


def test_selection_remap_qos_override_restamp_and_no_clock(play, ros_context, tmp_path):
    """--regex / --exclude-topics / --exclude-regex pick the topics (rosbag2's rule), --remap renames one,
    the QoS file sets its publisher's QoS, --restamp puts the play clock (the bag time) in its header
    stamps, --clock 0 publishes no /clock; --start-paused and ~/resume start it."""
    from rclpy.qos import DurabilityPolicy
    from sensor_msgs.msg import Imu
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    bag = tmp_path / "bag"
    offset = 1000 * 10**9                     # bag (log) times 1000 s after the header stamps
    stamps = write_bag(bag, extra=("/extra/a", "/extra/b", "/extra/c"), log_offset_ns=offset)
    qos = tmp_path / "qos.yaml"
    qos.write_text("/ssins/imu: {history: keep_all, durability: transient_local}\n")
    lis = Listener(ros_context, {"/replayed/imu": Imu, IMU: Imu, "/extra/a": String, "/extra/b": String,
                                 "/extra/c": String})
    proc = play(bag, "--regex", "/ssins/imu|/extra/.*", "--exclude-topics", "/extra/b", "-x", ".*/c",
                "--remap", "/ssins/imu:=/replayed/imu", "--qos-profile-overrides-path", str(qos), "--restamp",
                "--clock", "0", "--rate", "0", "--start-paused")
    assert proc.wait_for_log("subscribers matched"), proc.describe()
    infos = lis.node.get_publishers_info_by_topic("/replayed/imu")
    assert [i.qos_profile.durability for i in infos] == [DurabilityPolicy.TRANSIENT_LOCAL]
    assert lis.node.get_publishers_info_by_topic(IMU) == []
    time.sleep(0.3)
    assert lis.got == []                                      # paused
    assert call(lis.node, lis.spinner, Trigger, "/bag_play/resume").success
    assert lis.until(lambda: lis.end, 20.0, [proc]), proc.describe()
    assert proc.wait(10.0) == 0, proc.describe()
    assert lis.stamps("/replayed/imu") == [s + offset for s in stamps]
    assert len(lis.stamps("/extra/a")) == len(stamps)
    assert lis.stamps(IMU) == [] and lis.stamps("/extra/b") == lis.stamps("/extra/c") == [] and lis.clock == []
    log = proc.log()
    assert "/ssins/imu -> /replayed/imu" in log and "/extra/b" in log and "filtered out" in log


def test_start_offset_duration_until_and_read_ahead(play, ros_context, tmp_path):
    """The window as rosbag2: start = first message + offset; end = the later of start + duration and
    until (inclusive); a read-ahead queue of 1 still plays everything in order."""
    from sensor_msgs.msg import Imu
    bag = tmp_path / "bag"
    stamps = write_bag(bag)                   # the scenario at 0, IMU at 5, 10, ... 200 ms
    lis = Listener(ros_context, {"/w1": Imu, "/w2": Imu})
    both = play(bag, "--topics", IMU, "--start-offset", "0.05", "--playback-duration", "0.05",
                "--playback-until", "0.08", "--rate", "0", "--read-ahead-queue-size", "1", "-m", "/ssins/imu:=/w1",
                name="window")
    until = play(bag, "--topics", IMU, "--playback-until-nsec", "80000000", "--rate", "4",
                 "-m", "/ssins/imu:=/w2", name="until")
    for proc in (both, until):
        assert lis.until(lambda: not proc.alive(), 40.0), proc.describe()       # noqa: B023
        assert proc.wait(1.0) == 0, proc.describe()
    lis.until(lambda: False, 0.3)
    assert lis.stamps("/w1") == [s for s in stamps if 50_000_000 <= s <= 100_000_000]
    assert lis.stamps("/w2") == [s for s in stamps if s <= 80_000_000]
    assert re.search(r"/ssins/imu +40 +11 +29 ", both.log()), both.log()       # in bag, played, outside


@pytest.mark.parametrize("how", ["signal", "service"])
def test_loop_with_delay_and_clock_rate_ends_the_stream_when_stopped(how, play, ros_context, tmp_path):
    """--loop plays the window again after --delay, /clock at --clock HZ of wall time carries the play
    clock (back to the start at each pass); the end of stream comes only when the loop is stopped."""
    from sensor_msgs.msg import Imu
    from std_srvs.srv import Trigger
    bag = tmp_path / "bag"
    stamps = write_bag(bag)                   # 0.2 s of IMU
    lis = Listener(ros_context, {IMU: Imu})
    proc = play(bag, "--topics", IMU, "--loop", "--delay", "0.4", "--clock", "50")
    n = len(stamps)
    assert lis.until(lambda: len(lis.got) >= 3 * n, 30.0, [proc]), proc.describe()
    assert lis.end == []
    if how == "signal":
        proc.send(signal.SIGINT)
    else:
        assert call(lis.node, lis.spinner, Trigger, "/bag_play/stop").success
    assert lis.until(lambda: lis.end, 10.0), proc.describe()
    assert proc.wait(10.0) == (130 if how == "signal" else 0), proc.describe()
    got = lis.stamps(IMU)
    assert got == (stamps * (len(got) // n + 1))[:len(got)]               # whole passes, in order
    assert stamp_ns(lis.end[0].stamp) == got[-1]
    arrival = [a for _, _, a in lis.got]
    pauses = [arrival[i * n] - arrival[i * n - 1] for i in (1, 2)]
    assert all(p >= 0.4 for p in pauses), pauses                          # --delay before each pass
    span = (stamps[-1] - stamps[0]) * 1e-9
    assert all(span - 0.03 <= arrival[i * n + n - 1] - arrival[i * n] <= span + 0.15 for i in (0, 1))  # rate 1
    values = [v for v, _ in lis.clock]
    assert values and all(0 <= v <= stamps[-1] + 10**8 for v in values)    # the play clock, in bag time
    assert any(b < a for a, b in itertools.pairwise(values))                  # back to the start at a new pass
    t_clock = [a for _, a in lis.clock if arrival[0] <= a <= arrival[2 * n]]
    rate = (len(t_clock) - 1) / (t_clock[-1] - t_clock[0])
    assert 30 <= rate <= 55, rate                                          # 50 Hz of wall time (loaded machine)


def test_pause_step_and_resume_by_service(play, ros_context, tmp_path):
    """--start-paused: nothing until ~/play_next (one message per call, in order), ~/is_paused says so,
    ~/set_paused resumes, ~/pause holds it, ~/toggle_paused goes on; at the end the stream's end is
    announced with the last IMU stamp."""
    from sensor_msgs.msg import Imu
    from std_srvs.srv import SetBool, Trigger
    bag = tmp_path / "bag"
    stamps = write_bag(bag, n=200)            # 1 s at rate 1
    lis = Listener(ros_context, {IMU: Imu})
    proc = play(bag, "--topics", IMU, "--start-paused")
    assert proc.wait_for_log("subscribers matched"), proc.describe()
    lis.until(lambda: False, 0.5)
    assert lis.got == []
    assert call(lis.node, lis.spinner, Trigger, "/bag_play/is_paused").success
    for i in range(3):
        r = call(lis.node, lis.spinner, Trigger, "/bag_play/play_next")
        assert r.success, r.message
        assert lis.until(lambda: len(lis.got) == i + 1, 5.0), lis.got                  # noqa: B023
    assert lis.stamps(IMU) == stamps[:3]
    lis.until(lambda: False, 0.3)
    assert len(lis.got) == 3                                  # still paused
    r = call(lis.node, lis.spinner, SetBool, "/bag_play/set_paused", SetBool.Request(data=False))
    assert r.success and r.message == "playing"
    assert lis.until(lambda: len(lis.got) >= 20, 5.0)
    assert call(lis.node, lis.spinner, Trigger, "/bag_play/pause").message == "paused"
    lis.until(lambda: False, 0.1)
    held = len(lis.got)
    lis.until(lambda: False, 0.4)
    assert len(lis.got) == held < len(stamps)                 # nothing while paused
    assert call(lis.node, lis.spinner, Trigger, "/bag_play/play_next").success
    assert lis.until(lambda: len(lis.got) == held + 1, 5.0)  # a step from the paused point
    assert call(lis.node, lis.spinner, Trigger, "/bag_play/toggle_paused").message == "playing"
    assert lis.until(lambda: lis.end, 20.0, [proc]), proc.describe()
    assert proc.wait(10.0) == 0, proc.describe()
    assert lis.stamps(IMU) == stamps and stamp_ns(lis.end[0].stamp) == stamps[-1]


def test_keys_on_a_terminal_step_and_resume(play, ros_context, tmp_path):
    """The right arrow plays the next message, space resumes (rosbag2's keys); the terminal's settings
    are restored at the end."""
    import termios

    from sensor_msgs.msg import Imu
    bag = tmp_path / "bag"
    stamps = write_bag(bag)
    lis = Listener(ros_context, {IMU: Imu})
    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    try:
        popen, log = play(bag, "--topics", IMU, "--start-paused", stdin=slave)
        deadline = time.monotonic() + 30.0
        while "subscribers matched" not in log.read_text() and time.monotonic() < deadline:
            lis.until(lambda: False, 0.05)
        assert "keys: space" in log.read_text(), log.read_text()
        for i in range(2):
            os.write(master, b"\x1b[C")
            assert lis.until(lambda: len(lis.got) == i + 1, 5.0), log.read_text()   # noqa: B023
        assert lis.stamps(IMU) == stamps[:2]
        os.write(master, b" ")
        assert lis.until(lambda: lis.end, 20.0), log.read_text()
        assert popen.wait(10.0) == 0, log.read_text()
        assert lis.stamps(IMU) == stamps
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_lockstep_announces_the_end_after_the_last_ack(play, ros_context, tmp_path):
    """Lockstep: /ssins/flow/end (latched, stamp = the last IMU stamp, frame_id = the node) comes only
    once the consumer acked the last sample."""
    from sensor_msgs.msg import Imu

    from space_stable_ins.nodes.lockstep import FlowAcker
    bag = tmp_path / "bag"
    stamps = write_bag(bag)
    held = []

    def on_imu(data):
        ns = cdr_stamp_ns(data)
        lis.got.append((IMU, ns, time.monotonic()))
        if ns == stamps[-1]:
            held.append(ns)                   # the last sample: acked later
        else:
            acker.done(ns)
    acker = None

    def consumer(lis):
        nonlocal acker
        sub = lis.node.create_subscription(Imu, IMU, on_imu, tc.DATA_QOS, raw=True)
        acker = FlowAcker(lis.node, inputs=[sub])
    lis = Listener(ros_context, {}, name="tester", more=consumer)
    proc = play(bag, "--lockstep", "--consumers", "tester", "--topics", IMU, tc.TOPIC_SCENARIO,
                "--window-samples", "5")
    assert lis.until(lambda: held, 30.0, [proc]), proc.describe()
    lis.until(lambda: False, 0.5)
    assert lis.end == [] and proc.alive()
    t_ack = time.monotonic()
    acker.done(held[0], force=True)
    assert lis.until(lambda: lis.end, 10.0, [proc]), proc.describe()
    assert proc.wait(10.0) == 0, proc.describe()
    assert lis.stamps(IMU) == stamps
    assert stamp_ns(lis.end[0].stamp) == stamps[-1] and lis.end[0].frame_id == "bag_play"
    assert lis.end_at[0] > t_ack


def test_report_of_drops_and_gaps_on_a_bag_with_a_gap(play, ros_context, tmp_path):
    """The report: per topic the messages in the bag, played, outside the window, the topic's period,
    its gaps and missing messages, the largest interval; the topics not played and why."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Imu
    bag = tmp_path / "bag"
    wall = 1_797_435_495_499_000_000
    write_bag(bag, gap_after=19, gap_ns=10**9, diagnostics=[10**9, 2 * 10**9, 3 * 10**9, wall])
    report = []

    def on_diag(msg):
        report.extend({v.key: v.value for v in s.values} for s in msg.status if s.name == "ssins: bag play")
    lis = Listener(ros_context, {IMU: Imu}, more=lambda lis: lis.subs.append(
        lis.node.create_subscription(DiagnosticArray, DIAG, on_diag, tc.DATA_QOS)))
    # the listener matched before anything is sent (with no wait, on a busy machine the report went out
    # before the listener had discovered its publisher)
    proc = play(bag, "--topics", IMU, DIAG, "--start-offset", "0.01", "--rate", "0")
    assert lis.until(lambda: not proc.alive(), 40.0), proc.describe()
    assert proc.wait(1.0) == 0, proc.describe()
    assert lis.until(lambda: report, 5.0)
    r = report[-1]
    assert (r["gaps /ssins/imu"], r["missing /ssins/imu"], r["outside window /ssins/imu"]) == ("1", "200", "1")
    assert r["gaps /diagnostics"] == "1" and int(r["missing /diagnostics"]) > 10**9
    assert r["not played /ssins/gimbal/angles"] == "40 (filtered out)"
    log = proc.log()
    assert re.search(r"/ssins/imu +40 +39 +1 +0\.005 s +1 +200 +1\.005 s after 0\.1 s", log), log
    assert re.search(r"/diagnostics +4 +4 +0 +1 s +1 +\d+ +1\.79744e\+09 s after 3 s", log), log
