"""Crash-safe recording and ``ssins bag repair``.

* a real ``bag_recorder`` process is SIGKILLed mid-recording (mcap and sqlite3) while the test
  publishes at a steady wall rate; after ``repair`` every message published more than the flush
  period (LOSS_BOUND_S) before the kill is back (count- and value-checked against what was sent), the
  repaired bag reads with rosbags and with the independent ``mcap`` + ``mcap_ros2`` readers,
  and the scenario and run id are restored from the recorded messages;
* an MCAP bag cut at random byte offsets: repair never raises anything but a BagError, and
  recovers exactly the messages of the chunks that end before the cut;
* repair never destroys data: the original is kept (or untouched when the repair fails);
* the readers say "not closed ... ssins bag repair" for unclosed mcap and sqlite3 bags;
* the ``ssins bag`` command lines.
"""

import os
import random
import re
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_recorder import SCENARIO_YAML, TOPICS, Publisher, handshake, read_mcap, read_rosbags, stamp_ns, start_recorder

from space_stable_ins.bags import mcapfile, reader, repair, runbag
from space_stable_ins.bags.errors import BagError, BagTruncatedError
from space_stable_ins.cli import main as ssins

RATE_HZ = 400.0          # wall-clock publish rate of the test's IMU samples
#: the recorder checks its flush deadline after every poll of its drain loop (poll_s = 5 ms) and
#: flushes once flush_s - poll_s = 0.995 s has passed: what a SIGKILL loses came after the last
#: flush, so everything published more than 1 s before the kill must be back (the issue's bound)
LOSS_BOUND_S = 1.0


def _publish_until_kill(pub, proc, spin_until, seconds):
    """Publish samples at RATE_HZ wall rate, SIGKILL the recorder after ``seconds``; returns
    (publish wall times per sample, kill wall time)."""
    t_pub = []
    t0 = time.monotonic()
    k = 0
    while True:
        now = time.monotonic()
        if now - t0 >= seconds:
            break
        due = t0 + k / RATE_HZ
        if now < due:
            time.sleep(due - now)
        t_pub.append(time.monotonic())
        pub.publish_sample(k)
        k += 1
        if k % 40 == 0:
            pub.executor.spin_once(timeout_sec=0)
            assert proc.alive(), proc.describe()
    t_kill = time.monotonic()
    proc.popen.kill()
    proc.popen.wait(10.0)
    return np.array(t_pub), t_kill


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sigkill_of_the_recorder_then_repair_recovers_all_but_the_last_second(
        ros_context, ssins_node, spin_until, tmp_path, storage):
    bag = tmp_path / f"killed_{storage}"
    pub = Publisher(ros_context)
    pub.publish_scenario()
    proc = start_recorder(ssins_node, bag, storage=storage, run_id="test-run-7", idle_ack_s=60.0,
                          topics=[*TOPICS, "/ssins/flow/ack", "/ssins/run"])
    handshake(pub, proc, spin_until)
    seconds = 3.0 + random.uniform(0.0, 1.0)             # the kill falls anywhere in the flush period
    t_pub, t_kill = _publish_until_kill(pub, proc, spin_until, seconds)
    assert proc.returncode == -9

    # what a SIGKILL leaves: storage without an index, no metadata.yaml; readers point at repair
    assert not (bag / "metadata.yaml").exists()
    files = sorted(bag.iterdir())
    if storage == "mcap":
        (f,) = files
        data = f.read_bytes()
        assert data[:8] == mcapfile.MAGIC and data[-8:] != mcapfile.MAGIC
        scan = mcapfile.scan(f)
        assert not scan.complete
        assert scan.chunks and set(scan.channels) and scan.n_messages > 0
    else:
        names = [p.name for p in files]
        assert f"{bag.name}_0.db3" in names and f"{bag.name}_0.db3-wal" in names, names
    with pytest.raises(BagTruncatedError, match=r"not closed.*ssins bag repair"):
        reader.bag_topics(bag)

    rep = repair.repair(bag)
    assert rep.verified and not rep.intact
    assert rep.original == bag.with_name(bag.name + ".orig") and rep.original.is_dir()

    msgs, custom = read_rosbags(bag)
    imu = msgs["/ssins/imu"]
    got = [int(m.angular_velocity.x) for _t, m in imu]
    n_sent = len(t_pub)
    n_got = len(got)
    age = t_kill - t_pub
    must = int(np.sum(age > LOSS_BOUND_S))                # samples published > LOSS_BOUND_S before the kill
    lost_ages = age[n_got:]
    print(f"\n{storage}: published {n_sent} IMU samples in {seconds:.2f} s, recovered {n_got}, lost "
          f"{n_sent - n_got} (published {lost_ages.min() if len(lost_ages) else 0:.3f} .. "
          f"{lost_ages.max() if len(lost_ages) else 0:.3f} s before the kill; "
          f"{int(np.sum(lost_ages > 1.0))} of them more than 1 s before)")
    assert got == list(range(n_got)), "recovered samples are not the prefix 0..n-1"
    assert [t for t, _ in imu] == [stamp_ns(k) for k in range(n_got)]
    assert n_got >= must, f"lost a sample published {age[n_got]:.3f} s before the kill"
    angles = msgs["/ssins/gimbal/angles"]
    assert len(angles) >= must and [int(m.vector.z) for _t, m in angles] == list(range(len(angles)))
    assert len(msgs["/ssins/nav/fix"]) >= must // 20
    assert rep.counts["/ssins/imu"] == n_got
    # the run's identity, restored from the recorded messages
    assert custom[runbag.SCENARIO_KEY] == SCENARIO_YAML
    assert custom[runbag.RUN_ID_KEY] == "test-run-7"
    assert runbag.REPAIR_KEY in custom
    assert runbag.summary(bag).scenario_name == "recorder_test"
    # the package's bulk reader agrees
    s = reader.read_series(bag, "/ssins/imu", ["angular_velocity.x"])
    assert s.values["angular_velocity.x"].tolist() == [float(k) for k in range(n_got)]
    if storage == "mcap":
        independent = read_mcap(bag)
        assert [int(m.angular_velocity.x) for _t, m in independent["/ssins/imu"]] == got
        assert {t: len(v) for t, v in independent.items()} == {t: len(v) for t, v in msgs.items()}
    else:
        assert [p.name for p in sorted(bag.iterdir())] == [f"{bag.name}_0.db3", "metadata.yaml"]
        with sqlite3.connect(bag / f"{bag.name}_0.db3") as con:
            assert con.execute("PRAGMA journal_mode").fetchone() == ("delete",)


# ------------------------------------------------------------------------------ synthetic bags

_KILLED = """
import os, signal, sys
import numpy as np
from space_stable_ins.bags.cdr import StampedEncoder
from space_stable_ins.bags.typestore import get_typestore
from space_stable_ins.bags.writer import BagWriter
path, storage, n, flush_every, scenario = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
enc = StampedEncoder(get_typestore(), "geometry_msgs/msg/Vector3Stamped", "ned")
stamps = (np.arange(n, dtype=np.int64) + 1) * 5_000_000
M = enc.encode(stamps, np.column_stack([np.arange(n) * 1.0, -np.arange(n) * 0.5, np.full(n, 3.25)]))
w = BagWriter(path, storage).open()
sc = w.add_topic("/ssins/scenario", "std_msgs/msg/String")
vc = w.add_topic("/v", "geometry_msgs/msg/Vector3Stamped")
w.write(sc, 0, get_typestore().serialize_cdr(get_typestore().types["std_msgs/msg/String"](data=scenario),
                                             "std_msgs/msg/String"))
for i in range(n):
    w.write(vc, int(stamps[i]), M[i].tobytes())
    if (i + 1) % flush_every == 0:
        w.flush()
os.kill(os.getpid(), signal.SIGKILL)
"""


def _killed(path, storage="mcap", n=600, flush_every=50, scenario=SCENARIO_YAML):
    """A bag as a SIGKILL of its writer after the last flush leaves it: n Vector3Stamped on /v
    (flushed every ``flush_every``, so n / flush_every chunks) after one /ssins/scenario message.
    Returns the (n, 3) values written."""
    r = subprocess.run([sys.executable, "-c", _KILLED, str(path), storage, str(n), str(flush_every), scenario],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == -9, r.stderr
    return np.column_stack([np.arange(n) * 1.0, -np.arange(n) * 0.5, np.full(n, 3.25)])


def test_repair_of_an_mcap_cut_at_random_offsets_recovers_the_whole_chunks_before_the_cut(tmp_path):
    src = tmp_path / "whole"
    values = _killed(src, n=600, flush_every=50)
    f = next(src.glob("*.mcap"))
    data = f.read_bytes()
    scan = mcapfile.scan(f)
    chunk_ends = [(ch.end, sum(len(p) for c, p in ch.index.items() if scan.channels[c].topic == "/v"))
                  for ch in scan.chunks]
    assert len(chunk_ends) == 12
    rng = np.random.default_rng(7)
    cuts = sorted(set(rng.integers(0, len(data), 40).tolist()) | {0, 8, 20, len(data) - 1, len(data)}
                  | {e for e, _ in chunk_ends[:3]} | {e + 1 for e, _ in chunk_ends[:3]})
    outcomes = {"recovered": 0, "error": 0}
    for cut in cuts:
        bag = tmp_path / f"cut_{cut}"
        bag.mkdir()
        (bag / f"{bag.name}_0.mcap").write_bytes(data[:cut])
        expected = sum(n for end, n in chunk_ends if end <= cut)
        try:
            rep = repair.repair(bag, discard_original=True)
        except BagError as exc:
            assert "\n" not in str(exc)
            assert cut < scan.header_end, f"cut at {cut}: {exc}"
            assert (bag / f"{bag.name}_0.mcap").read_bytes() == data[:cut]        # untouched
            outcomes["error"] += 1
            continue
        outcomes["recovered"] += 1
        n = rep.counts.get("/v", 0)
        assert n == expected, f"cut at {cut}"
        if n:
            s = reader.read_series(bag, "/v", ["vector.x", "vector.y", "vector.z"])
            np.testing.assert_array_equal(np.column_stack([s.values[k] for k in ("vector.x", "vector.y", "vector.z")]),
                                          values[:n])
    assert outcomes["recovered"] > 30 and outcomes["error"] >= 2


def test_repair_keeps_or_leaves_the_original(tmp_path):
    bag = tmp_path / "run"
    _killed(bag, n=200, flush_every=40)
    original = next(bag.glob("*.mcap")).read_bytes()
    out = tmp_path / "fixed"
    rep = repair.repair(bag, out=out)
    assert rep.output == out and rep.original == bag
    assert next(bag.glob("*.mcap")).read_bytes() == original and not (bag / "metadata.yaml").exists()
    assert reader.bag_topics(out)["/v"].count == 200
    assert repair.repair(out).intact                                    # closed: nothing to do
    with pytest.raises(BagError, match="exists already"):
        repair.repair(bag, out=out)
    rep = repair.repair(bag)
    assert rep.original == tmp_path / "run.orig"
    assert next(rep.original.glob("*.mcap")).read_bytes() == original
    # repaired file = original bytes + rebuilt summary
    assert next(bag.glob("*.mcap")).read_bytes()[:len(original) - 1000] == original[:len(original) - 1000]
    assert not (tmp_path / "run.repairing").exists()


def test_repair_that_does_not_verify_leaves_the_bag_untouched(tmp_path, monkeypatch):
    bag = tmp_path / "run"
    _killed(bag, n=100, flush_every=30)
    before = sorted((p.name, p.read_bytes()) for p in bag.iterdir())

    def broken(path, expected, progress=None):
        raise repair.BagFormatError("the repaired bag does not verify: /v: scan 100, rosbags read 99")
    monkeypatch.setattr(repair, "verify", broken)
    with pytest.raises(BagError, match=r"run: repair failed, the original is untouched: .*does not verify"):
        repair.repair(bag)
    assert sorted((p.name, p.read_bytes()) for p in bag.iterdir()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_sqlite3_bag_without_metadata_is_reported_and_repaired(tmp_path):
    bag = tmp_path / "db"
    values = _killed(bag, "sqlite3", n=300, flush_every=100)
    db3 = bag / "db_0.db3"
    assert (bag / "db_0.db3-wal").exists()
    for target in (bag, db3):
        with pytest.raises(BagTruncatedError, match=r"not closed .*ssins bag repair"):
            reader.read_series(target, "/v", ["vector.x"])
    rep = repair.repair(db3, discard_original=True)            # the storage file names its bag directory
    assert rep.bag == bag and rep.counts == {runbag.TOPIC_SCENARIO: 1, "/v": 300}
    assert rep.restored == [f"{runbag.SCENARIO_KEY} (from {runbag.TOPIC_SCENARIO})"]
    s = reader.read_series(bag, "/v", ["vector.x"])
    assert s.values["vector.x"].tolist() == values[:, 0].tolist()
    assert s.custom_data[runbag.SCENARIO_KEY] == SCENARIO_YAML
    with sqlite3.connect(f"file:{db3}?mode=ro", uri=True) as con:
        (meta,) = con.execute("SELECT metadata FROM metadata").fetchone()
    assert yaml.safe_load(meta)["message_count"] == 301
    # a closed sqlite3 bag whose db3 is opened alone is fine; an empty metadata table is not
    assert reader.bag_topics(db3)["/v"].count == 300
    alone = tmp_path / "alone.db3"
    shutil.copy(db3, alone)
    with sqlite3.connect(alone) as con:
        con.execute("DELETE FROM metadata")
    with pytest.raises(BagTruncatedError, match="no metadata row"):
        reader.bag_topics(alone)


def test_repair_drops_a_damaged_chunk_and_keeps_the_others(tmp_path):
    bag = tmp_path / "run"
    _killed(bag, n=300, flush_every=50)
    f = next(bag.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    scan = mcapfile.scan(f)
    third = scan.chunks[2]
    data[third.end - 30] ^= 0xFF                            # inside the third chunk's messages: CRC mismatch
    f.write_bytes(bytes(data))
    rep = repair.repair(bag, discard_original=True)
    assert rep.counts["/v"] == 250
    assert any("damaged chunk" in d and "CRC mismatch" in d for d in rep.dropped), rep.dropped


def test_bag_commands(tmp_path, capsys):
    bag = tmp_path / "cmd"
    _killed(bag, n=120, flush_every=50)         # the last 20 were never flushed
    assert ssins(["bag", "info", str(bag)]) == 2
    out, err = capsys.readouterr()
    assert err.strip().count("\n") == 0 and "not closed" in err and f"ssins bag repair {bag}" in err
    assert "PARTIAL: not closed" in out and re.search(r"/v +geometry_msgs/msg/Vector3Stamped +100 ", out), out
    storage = next(bag.glob("*.mcap"))
    os.utime(storage)                                                   # just written: a live recording?
    assert ssins(["bag", "repair", str(bag), "--quiet"]) == 2
    assert "written to 0." in capsys.readouterr().err and not (bag / "metadata.yaml").exists()
    os.utime(storage, (time.time() - 10, time.time() - 10))
    assert ssins(["bag", "repair", str(bag), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "101 messages recovered" in out and re.search(r"/v +geometry_msgs/msg/Vector3Stamped +100\n", out)
    assert "restored custom_data: ssins.scenario" in out and "original kept at" in out
    assert ssins(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"Messages: +101\n", out) and "scenario: recorder_test" in out and "run id: none stored" in out
    assert "(partial: data was dropped)" in out and "dropped: cmd_0.mcap: the truncated rest of the file" in out
    assert ssins(["bag", "repair", str(bag)]) == 0
    assert "nothing to repair" in capsys.readouterr().out
    assert ssins(["bag", "repair", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def _play_bag(path, n=40):
    """A closed bag with what bag_play plays by default: scenario, IMU, gimbal angles, truth fix."""
    from space_stable_ins.bags.typestore import get_typestore
    from space_stable_ins.bags.writer import BagWriter
    store = get_typestore()
    T = store.types
    cov = np.zeros(9)

    def cdr(msg):
        return bytes(store.serialize_cdr(msg, msg.__msgtype__))
    with BagWriter(path, "mcap") as w:
        c = {topic: w.add_topic(topic, msgtype) for topic, msgtype in (
            (runbag.TOPIC_SCENARIO, "std_msgs/msg/String"), ("/ssins/imu", "sensor_msgs/msg/Imu"),
            ("/ssins/gimbal/angles", "geometry_msgs/msg/Vector3Stamped"),
            ("/ssins/truth/fix", "sensor_msgs/msg/NavSatFix"))}
        w.write(c[runbag.TOPIC_SCENARIO], 0, cdr(T["std_msgs/msg/String"](data=SCENARIO_YAML)))
        for k in range(n):
            ns = stamp_ns(k)
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            h = T["std_msgs/msg/Header"](stamp=stamp, frame_id="stable_element")
            v = T["geometry_msgs/msg/Vector3"](x=float(k), y=0.0, z=0.0)
            q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
            w.write(c["/ssins/imu"], ns, cdr(T["sensor_msgs/msg/Imu"](
                header=h, orientation=q, orientation_covariance=cov, angular_velocity=v,
                angular_velocity_covariance=cov, linear_acceleration=v, linear_acceleration_covariance=cov)))
            w.write(c["/ssins/gimbal/angles"], ns, cdr(T["geometry_msgs/msg/Vector3Stamped"](header=h, vector=v)))
            if k % 20 == 19:
                status = T["sensor_msgs/msg/NavSatStatus"](status=0, service=0)
                w.write(c["/ssins/truth/fix"], ns, cdr(T["sensor_msgs/msg/NavSatFix"](
                    header=h, status=status, latitude=40.0, longitude=116.3, altitude=-100.0,
                    position_covariance=cov, position_covariance_type=2)))


def test_bag_play_command_runs_the_node_with_its_exit_status(ros_env, tmp_path):
    from space_stable_ins.testing import executable as node_executable
    bag = tmp_path / "run"
    _play_bag(bag)
    # nobody listens here: --min-subscribers 0 (by default the play waits for one per data topic)
    r = subprocess.run([node_executable("ssins"), "bag", "play", str(bag), "--rate", "0", "--min-subscribers", "0"],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "finished: 83 messages (40 IMU samples)" in r.stderr + r.stdout, r.stderr
    # a bad request: the node's parameter error, status 2, one clear line, no traceback
    r = subprocess.run([node_executable("ssins"), "bag", "play", str(bag), "--topics", "/nope", "--rate", "0"],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "parameter 'topics'" in r.stderr and "Traceback" not in r.stderr, r.stderr
    # an unclosed bag: the reader's line naming `ssins bag repair`
    killed = tmp_path / "killed"
    _killed(killed, n=50, flush_every=25)
    r = subprocess.run([node_executable("ssins"), "bag", "play", str(killed)], env=ros_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not closed" in r.stderr and "ssins bag repair" in r.stderr, r.stderr


def test_bag_play_arguments():
    from space_stable_ins.cli import build_parser
    from space_stable_ins.commands.bag import play_argv
    args = build_parser().parse_args(["bag", "play", "b", "--lockstep", "--consumers", "mechanization",
                                      "--window-samples", "50", "--topics", "/ssins/imu", "/ssins/scenario"])
    argv = play_argv(args)
    assert argv[:2] == ["bag_play", "--ros-args"]
    assert argv[2::2] == ["-p"] * len(argv[2::2])
    params = {k: yaml.safe_load(v) for k, v in (a.split(":=", 1) for a in argv[3::2])}
    assert params == {"bag": str(Path("b").resolve()), "pacing": "lockstep", "window_samples": 50,
                      "consumers": ["mechanization"], "topics": ["/ssins/imu", "/ssins/scenario"]}
    with pytest.raises(SystemExit):
        build_parser().parse_args(["bag", "play", "b", "--lockstep", "--rate", "2"])
