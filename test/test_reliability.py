"""Runs that cannot corrupt each other, and bad input that never reaches a result unnoticed (issue 10).

* domains: a second graph on a domain in use is refused, naming what occupies it (another ssins
  process's lock, or the nodes a probe finds);
* foreign publishers on /ssins/imu and /ssins/flow/ack, at start and during a run: the run fails
  naming the foreign node; the bag holds only the run's own samples (NaN, zero-stamp, duplicate
  and off-grid messages refused, counted by reason); the navigation is unchanged;
* no traceback reaches a user: every case is one clear line and a non-zero exit; exit statuses
  130 for SIGINT and 143 for SIGTERM; the FAILED line once.
"""

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import terminal
import yaml

from space_stable_ins import cli
from space_stable_ins.bags import runbag
from space_stable_ins.core import batch, scenario
from space_stable_ins.nodes import contract as tc
from space_stable_ins.resources import config_path
from space_stable_ins.testing import GraphTestError

SSINS = [str(Path(sys.executable).parent / "ssins")]
SHORT = {"duration_h": 0.01, "imu_rate_hz": 100.0, "output_interval_s": 0.1,
         "errors": {"gyro": {"bias_deg_h": [0.01, -0.02, 0.01]}, "accel": {"bias_ug": [50.0, 0.0, 0.0]}}}


def _graph_cmd(tmp_path, name, *extra):
    return [*SSINS, "graph", "--scenario", str(config_path("default.yaml")), "--hours", "0.05",
            "--record", str(tmp_path / f"{name}.mcap"), *extra]


def _wait_until(condition, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        time.sleep(0.1)
    return condition()


def _wait_for(proc, path, needle, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and needle in path.read_text(errors="replace"):
            return True
        time.sleep(0.1)
    return False


def _failed_on_another_run(out):
    """The FAILED line names a node of another run: seen by the launcher's roster, or first by a node,
    which then stops and the launcher reports its death."""
    line = next((x for x in out.splitlines() if "FAILED:" in x), "")
    return "foreign data source in this run: node '" in line and "of another run" in line


def test_a_second_graph_on_a_busy_domain_is_refused(tmp_path, ros_env, ros_domain):
    """Graph A runs on domain D.  Graph B on D is refused: from this machine's lock (another ssins
    process), or, with its own lock directory (another user), from the probe that finds A's nodes."""
    env = dict(ros_env, SSINS_DOMAIN_LOCK_DIR=str(tmp_path / "locks_a"))
    a_log = tmp_path / "a.out"
    with open(a_log, "w") as out:
        # 1 h: still running when C starts on a loaded machine (0.05 h could end first); interrupted below
        a = subprocess.Popen(_graph_cmd(tmp_path, "a", "--domain-id", str(ros_domain), "--hours", "1"), env=env,
                             stdout=out, stderr=subprocess.STDOUT)
    try:
        assert _wait_for(a, a_log, "sim 0.0"), a_log.read_text()
        same = subprocess.run(_graph_cmd(tmp_path, "b", "--domain-id", str(ros_domain)), env=env,
                              capture_output=True, text=True, timeout=60)
        assert same.returncode == 2, same.stdout + same.stderr
        assert f"ROS_DOMAIN_ID {ros_domain} is in use by another ssins process" in same.stderr
        other = subprocess.run(_graph_cmd(tmp_path, "c"), env=dict(env, SSINS_DOMAIN_LOCK_DIR=str(tmp_path / "b"),
                                                                   ROS_DOMAIN_ID=str(ros_domain)),
                               capture_output=True, text=True, timeout=60)
        assert a.poll() is None, "graph A ended before C was tried: " + a_log.read_text()
        # refused at start (the probe sees A's nodes), or, if discovery is slower than the probe on a
        # loaded machine, failed as soon as A's announcements arrive: never run on A's domain unnoticed
        refused = other.returncode == 2 and f"ROS_DOMAIN_ID {ros_domain} is in use: nodes /" in other.stderr
        failed = other.returncode == 1 and _failed_on_another_run(other.stdout)
        assert refused or failed, other.stdout + other.stderr
        assert "Traceback" not in same.stderr + other.stderr
        assert not (tmp_path / "b.mcap").exists()
    finally:
        a.send_signal(signal.SIGINT)
        a.wait(60)
    a_out = a_log.read_text()
    # A is interrupted, or, when C's nodes did start on A's domain, A has already failed on them
    a_interrupted = a.returncode == 130 and "FAILED: interrupted (SIGINT)" in a_out
    a_saw_c = failed and a.returncode == 1 and _failed_on_another_run(a_out)
    assert a_interrupted or a_saw_c, a_out


def test_a_foreign_publisher_at_start_is_refused(ssins_graph, ros_context):
    from sensor_msgs.msg import Imu
    node = rclpy.create_node("intruder", context=ros_context)
    node.create_publisher(Imu, tc.TOPIC_IMU, tc.DATA_QOS)
    with pytest.raises(GraphTestError, match=r"foreign data source.*publishers on /ssins/imu.*intruder"):
        ssins_graph(SHORT, hours=0.01, startup_timeout=60.0)
    node.destroy_node()


def test_foreign_messages_during_a_run_fail_it_and_stay_out_of_the_bag(ssins_graph, ros_context, tmp_path):
    """An intruder publishes NaN, zero-stamp, duplicate and off-grid Imu messages and acks far ahead
    (named like a consumer) while the graph runs: the run fails naming it; every IMU message in
    the bag is the simulator's; the refused ones are counted by reason; the navigation error
    recorded up to the failure equals the batch engine's."""
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Header
    node = rclpy.create_node("intruder", context=ros_context)
    box = {}

    def hook(state):                       # once per supervision loop (0.1 s), from 3 s of sim time on
        if state.sim_s < 3.0:
            return
        if "imu" not in box:
            box["imu"] = node.create_publisher(Imu, tc.TOPIC_IMU, tc.DATA_QOS)
            box["ack"] = node.create_publisher(Header, tc.TOPIC_ACK, tc.DATA_QOS)
        for kind in ("nan", "zero", "duplicate", "offgrid"):
            m = Imu()
            t = {"nan": 1.0, "zero": 0.0, "duplicate": 0.5, "offgrid": 1.0023}[kind]
            m.header.stamp.sec, m.header.stamp.nanosec = int(t), round((t % 1) * 1e9)
            m.header.frame_id = "stable_element"
            m.angular_velocity.x = math.nan if kind == "nan" else 0.0
            for _ in range(5):
                box["imu"].publish(m)
        ack = Header(frame_id="mechanization")
        ack.stamp.sec = 30
        for _ in range(5):
            box["ack"].publish(ack)

    # 0.05 h (about 10 s of wall time): a foreign publisher is reported once it has persisted 2 s; a
    # run that ends sooner (0.01 h took 2.2 s on an idle machine) ends "OK with warnings", its drops listed
    with pytest.raises(GraphTestError, match=r"foreign data source.*intruder") as info:
        ssins_graph(SHORT, hours=0.05, hook=hook)
    node.destroy_node()
    run_dir = tmp_path / "graph1"
    report = json.loads(runbag.counts_path(run_dir / "run").read_text())
    refused = report["rejected"]["/ssins/imu"]
    # whose message first (the intruder's sequence is not the simulator's), then what is wrong with it
    reasons = {"not from the run's publisher (publication sequence)", "non-finite value (NaN/inf)",
               "stamp not on the sample grid", "stamp not after t = 0", "duplicate stamp", "out-of-order stamp"}
    assert set(refused) <= reasons and sum(refused.values()) >= 20, refused
    assert refused.get("not from the run's publisher (publication sequence)", 0) >= 5, refused
    summary = json.loads(runbag.summary_path(run_dir / "run").read_text())["graph"]
    assert summary["status"].startswith("FAILED") and any("intruder" in f for f in summary["foreign"]), summary
    from space_stable_ins.testing import BagData
    bag = BagData(run_dir / "run")
    imu = bag.topic("/ssins/imu", ["angular_velocity.x"])
    k = np.rint(imu.t * 100.0).astype(int)
    assert np.array_equal(k, np.arange(1, len(k) + 1)) and np.all(np.isfinite(imu["angular_velocity.x"]))
    err = bag.topic("/ssins/error/position", ["vector.x", "vector.y"])
    ref = batch.run(scenario.loads(yaml.safe_dump(bag.scenario.raw)))
    j = np.searchsorted(np.round(ref.t, 6), np.round(err.t, 6))
    from space_stable_ins.core import units
    assert np.max(np.abs(units.to_nmile(err["vector.x"]) - ref.lat_err_nmi[j])) < 1e-6
    assert "node 'sensor_simulator'" in str(info.value) or "foreign" in str(info.value)


# signalled while recording (the bag is open), and while the nodes are still starting (one case each, so
# that xdist spreads the three launches)
@pytest.mark.parametrize("sig, code, when", [(signal.SIGTERM, 143, "recording"), (signal.SIGINT, 130, "recording"),
                                             (signal.SIGTERM, 143, "starting")], ids=lambda v: getattr(v, "name", v))
def test_sigterm_and_sigint_exit_143_and_130_with_one_failed_line(tmp_path, ros_env, sig, code, when):
    env = {k: v for k, v in ros_env.items() if k != "ROS_DOMAIN_ID"}       # the launcher finds a free domain
    name = f"{sig.name}-{when}"
    log, bag = tmp_path / f"{name}.out", tmp_path / f"{name}.mcap"
    with open(log, "w") as out:
        p = subprocess.Popen(_graph_cmd(tmp_path, name), env=env, stdout=out, stderr=subprocess.STDOUT)
    if when == "recording":     # "sim 0.0" comes 3 s after the start, and a loaded machine may not record yet
        assert _wait_for(p, log, "sim 0.0") and _wait_until(lambda bag=bag: (bag / "metadata.yaml").exists()
                                                            or any(bag.glob("*.mcap"))), log.read_text()
    else:
        assert _wait_for(p, log, "ssins graph: scenario"), log.read_text()
    p.send_signal(sig)
    assert p.wait(60) == code, log.read_text()
    text = log.read_text()
    assert text.count("FAILED") == 1 and f"FAILED: interrupted ({sig.name})" in text, text
    assert "Traceback" not in text
    if when == "recording":
        assert (bag / "metadata.yaml").exists(), text       # the bag was closed
    else:       # closed, or never opened, and the report says which
        assert (bag / "metadata.yaml").exists() or ("none recorded" in text and not list(bag.glob("*.mcap"))), text


@pytest.mark.parametrize("argv, needle", [
    (["run", str(config_path("default.yaml")), "--hours", "0.0025"], "shorter than output_interval_s"),
    (["graph", "--scenario", str(config_path("default.yaml")), "--record", "{tmp}/afile/x.mcap"],
     "is a file, not a directory"),
    (["graph", "--scenario", str(config_path("default.yaml")), "--record", "{tmp}/s.mcap", "--stall-timeout", "0"],
     "--stall-timeout must be > 0"),
    (["graph", "--scenario", "{tmp}/replay.yaml", "--record", "{tmp}/r.mcap"], "the scenario's raw-data replay"),
    (["graph", "--scenario", "{tmp}/seed.yaml", "--record", "{tmp}/q.mcap"], "seed: expected a whole number"),
    (["run", "~0"], "cannot read scenario file ~0: no such file"),        # a ~user that names nobody
    (["raw", "import", "{tmp}/nan", "--out", "{tmp}/nan_bag"], "nan: no such file"),   # no "importing" line first
])
def test_bad_command_input_is_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    (tmp_path / "afile").write_text("a file")
    raw = scenario.load(config_path("default.yaml")).raw
    (tmp_path / "replay.yaml").write_text(yaml.safe_dump(dict(raw, replay={"file": str(tmp_path / "nope")})))
    (tmp_path / "seed.yaml").write_text(yaml.safe_dump(dict(raw, seed=1.5)))
    rc = cli.main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not any(tmp_path.glob("*/logs")), "nothing may start before the options are checked"


@pytest.mark.parametrize("args, needle, code", [
    (["--ros-args", "--params-file", "{tmp}/missing.yaml"], "bad ROS arguments", 2),
    (["--ros-args", "--params-file", "{tmp}/broken.yaml"], "bad ROS arguments", 2),
    (["--ros-args", "-p", "bogus:=1"], "unknown parameter ['bogus']", 2),
    (["--ros-args", "-p", "duration_h:=-1.0"], "parameter 'duration_h'", 2),
])
def test_bad_node_arguments_are_one_line_and_exit_2(tmp_path, ros_env, args, needle, code):
    (tmp_path / "broken.yaml").write_text("mechanization: {ros__parameters: [unclosed")
    exe = str(Path(sys.executable).parent / "mechanization")
    r = subprocess.run([exe] + [a.replace("{tmp}", str(tmp_path)) for a in args], env=ros_env,
                       capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == code and needle in out and "Traceback" not in out, out


def test_ctrl_c_in_a_long_command_is_one_line_and_exit_130(tmp_path):
    """A 168-h batch run interrupted: 'ssins run: interrupted', status 130, no traceback."""
    p = subprocess.Popen([*SSINS, "run", str(config_path("paper_168h.yaml")), "--out", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=terminal.foreground)
    first = p.stdout.readline()             # 'scenario paper_168h: 168 h, ...' as the batch run starts
    p.send_signal(signal.SIGINT)
    out = first + p.communicate(timeout=60)[0]
    assert first.startswith("scenario paper_168h"), out
    assert p.returncode == 130 and out.strip().endswith("ssins run: interrupted") and "Traceback" not in out, out


def _wait_for_sigterm_handler(p: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Until the process catches SIGTERM: the entry point's first line has run.  Python itself never
    catches SIGTERM, so before that bit is set the interpreter is still in its own start-up (site
    import), where a Ctrl-C is CPython's fatal error for every Python program, ``ros2 run`` included."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and p.poll() is None:
        with contextlib.suppress(FileNotFoundError):
            for line in Path(f"/proc/{p.pid}/status").read_text().splitlines():
                if line.startswith("SigCgt:") and int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)):
                    return
        time.sleep(0.005)
    raise AssertionError(f"the node never installed its SIGTERM handler in {timeout_s} s")


@pytest.mark.parametrize("delay_s", [0.0, 0.2, 0.5, 2.0])
def test_ctrl_c_during_start_up_is_quiet(ros_env, delay_s):
    """From the entry point's first line on (before it Python's own site import is running), a Ctrl-C
    ends a node with 130 and no traceback, whatever the node is importing or starting then."""
    exe = str(Path(sys.executable).parent / "sensor_simulator")
    p = subprocess.Popen([exe], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _wait_for_sigterm_handler(p)
    time.sleep(delay_s)
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 130 and "Traceback" not in out and "KeyboardInterrupt" not in out, out


def test_domain_probe_sees_a_node_and_the_environment_is_honoured(ros_context, ros_domain, tmp_path):
    from space_stable_ins.graph import domain
    node = rclpy.create_node("occupant", context=ros_context)
    assert "/occupant" in domain.probe(ros_domain, 2.0).nodes
    assert domain.explicit_domain(None, {"ROS_DOMAIN_ID": "42"}) == 42
    assert domain.explicit_domain(7, {"ROS_DOMAIN_ID": "42"}) == 7
    with pytest.raises(domain.DomainError, match="not a number"):
        domain.explicit_domain(None, {"ROS_DOMAIN_ID": "x"})
    node.destroy_node()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_a_foreign_copy_of_the_stream_never_takes_the_run_s_place_in_the_bag(ssins_graph, ros_context, tmp_path):
    """A foreign /ssins/imu publisher copying the stream's rate and stamps (the next samples' stamps,
    plausible values) from mid-run: the run fails, and every IMU message in its bag is byte for byte
    the one a clean run of the same seed recorded at that stamp (the recorder tells whose message is
    whose by the publisher's sequence, not by the stamp); the bag says it saw foreign messages."""
    from sensor_msgs.msg import Imu

    from space_stable_ins.bags import reader
    from space_stable_ins.bags.runbag import TAINTED_KEY
    clean = ssins_graph(SHORT, hours=0.02)
    node = rclpy.create_node("copycat", context=ros_context)
    box = {}
    dt_ns = int(1e9 / SHORT["imu_rate_hz"])

    def hook(state):
        if state.sim_s < 2.0:
            return
        if "imu" not in box:
            box["imu"] = node.create_publisher(Imu, tc.TOPIC_IMU, tc.DATA_QOS)
        k = round(state.sim_s * SHORT["imu_rate_hz"])
        for j in range(k + 1, k + 21):          # the next samples' stamps, as the simulator will send them
            m = Imu()
            m.header.frame_id = "stable_element"
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(j * dt_ns, 1_000_000_000)
            m.linear_acceleration.z = 9.8
            box["imu"].publish(m)

    with pytest.raises(GraphTestError, match=r"foreign"):
        ssins_graph(SHORT, hours=0.02, hook=hook)
    node.destroy_node()
    bag = tmp_path / "graph2" / "run"
    ours = {ns: bytes(d) for _t, ns, d in reader.iter_raw(clean.bag, {tc.TOPIC_IMU})}
    got = [(ns, bytes(d)) for _t, ns, d in reader.iter_raw(bag, {tc.TOPIC_IMU})]
    assert len(got) > 2 * SHORT["imu_rate_hz"], len(got)            # it recorded past the intrusion's start
    different = [ns for ns, d in got if ours.get(ns) != d]
    assert different == [], f"{len(different)} IMU messages not the run's own, first at {different[:3]}"
    _, custom = reader.bag_info(bag)
    tainted = yaml.safe_load(custom[TAINTED_KEY])
    assert runbag.tainted(bag)["topics"] == [tc.TOPIC_IMU]
    assert tainted["topics"] == [tc.TOPIC_IMU] and tainted["refused"][tc.TOPIC_IMU] > 0, tainted
