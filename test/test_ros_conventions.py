"""The graph as ROS 2 users run it (issue: one time base, replays that never lie, users' own nodes
welcome): every message in sim time, ``--help`` of every node, a consumer on the stream's scenario,
the end of stream, a paused consumer re-synchronising, a user's plain nodes beside the graph."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml

from space_stable_ins.bags import reader, runbag
from space_stable_ins.graph import domain
from space_stable_ins.graph.options import GraphError, GraphOptions, prepare
from space_stable_ins.nodes import contract as tc
from space_stable_ins.nodes.adapters import stamp_ns
from space_stable_ins.nodes.spinner import Spinner
from space_stable_ins.resources import config_path

NODES = ("sensor_simulator", "gimbal_controller", "mechanization", "error_monitor", "bag_recorder", "bag_replay",
         "bag_play")
SHORT = {"duration_h": 0.003, "imu_rate_hz": 100.0, "output_interval_s": 0.1}


@pytest.mark.parametrize("name", NODES)
def test_help_prints_the_parameters_and_starts_nothing(name):
    exe = str(Path(sys.executable).parent / name)
    r = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ROS_DOMAIN_ID="231"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: ros2 run space_stable_ins {name}") and "parameters (default):" in r.stdout
    assert "run_id" in r.stdout and "[INFO]" not in r.stdout + r.stderr         # no node was started


def test_a_graph_bag_spans_the_sim_duration_only(ssins_graph):
    """Every message, /diagnostics and the latched topics included, is stamped in the run's sim time."""
    run = ssins_graph(SHORT)
    s = runbag.summary(run.bag)
    duration_s = run.scenario.duration
    assert s.first_ns >= 0 and s.last_ns <= duration_s * 1e9 + 1, (s.first_ns, s.last_ns)
    diag = [ns for topic, ns, _ in reader.iter_raw(run.bag, {tc.TOPIC_DIAGNOSTICS})]
    assert diag and max(diag) <= duration_s * 1e9 + 1 and max(diag) >= 0.9 * duration_s * 1e9, diag
    # the consumers finished at the end of stream by themselves (exit 0), the summary says OK
    assert run.result.status == "OK" and run.result.exit_status == 0
    assert run.result.exit_codes["mechanization"] == run.result.exit_codes["error_monitor"] == 0


def test_graph_defaults_need_no_arguments(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scn, scenario_file, record, _summary, _log_dir = prepare(GraphOptions())
    assert scn.name == "default" and Path(scenario_file) == config_path("default.yaml").resolve()
    assert record.parent == Path("out") and record.name.startswith("default-")
    with pytest.raises(GraphError, match="--scenario: an empty path"):       # one line, not a TypeError
        prepare(GraphOptions(scenario_file=""))


def test_a_consumer_takes_the_streams_scenario_and_refuses_another(ssins_node, tmp_path):
    scn_path = tmp_path / "short.yaml"
    raw = yaml.safe_load(config_path("default.yaml").read_text())
    raw.update(name="stream_scenario", duration_h=0.002)
    scn_path.write_text(yaml.safe_dump(raw))
    other = dict(raw, name="not_the_stream", duration_h=0.004)
    other_path = tmp_path / "other.yaml"
    other_path.write_text(yaml.safe_dump(other))
    mech = ssins_node("mechanization")                                      # no scenario_file
    wrong = ssins_node("error_monitor", params={"scenario_file": str(other_path)}, name="wrong_monitor")
    sim = ssins_node("sensor_simulator", params={"scenario_file": str(scn_path), "pacing": "realtime",
                                                 "real_time_factor": 4.0, "finish_timeout_s": 5.0})
    assert mech.wait_for_log("scenario 'stream_scenario' from /ssins/scenario"), mech.describe()
    assert wrong.wait(40.0) == 2, wrong.describe()
    line = next(x for x in wrong.log().splitlines() if "parameter error" in x)
    assert "is not the stream's on /ssins/scenario" in line and "duration_h" in line, line
    # (realtime: the simulator waits up to finish_timeout_s for the last acks: the refused monitor's never comes)
    assert sim.wait(90.0) == 0, sim.describe() + mech.describe()
    # the simulator's end of stream ends the consumer that followed it (exit 0, or 3 with samples missed)
    assert mech.wait(30.0) in (0, 3), mech.describe()
    assert "end of stream" in mech.log() and "Traceback" not in mech.log()


def test_the_probe_refuses_only_another_ssins_run(ros_context, ros_domain):
    from std_msgs.msg import String
    user = rclpy.create_node("talker", context=ros_context)
    user.create_publisher(String, "/chatter", 10)
    spinner = Spinner(user)
    answers = [domain.probe(ros_domain, 2.5) for _ in range(2)]          # the same answer every time
    for found in answers:
        assert "/talker" in found.nodes and not found.ssins, found
    pub = user.create_publisher(String, tc.TOPIC_RUN, tc.ROSTER_QOS)
    pub.publish(String(data=json.dumps({"run_id": "other-run", "node": "sensor_simulator", "pid": 1,
                                        "publishes": [tc.TOPIC_IMU]})))
    spinner.spin_for(0.1)
    found = domain.probe(ros_domain, 2.5)
    assert found.runs == {"other-run": ["/sensor_simulator"]} and found.ssins == ["/sensor_simulator"], found
    spinner.shutdown()
    user.destroy_node()


def test_plain_user_nodes_before_and_after_the_start_are_welcome(tmp_path, ros_env, ros_domain):
    """A plain rclpy node (no ssins import) that subscribes to graph topics and publishes its own, started
    before the graph, and one started by the graph (--extra-node): the run is OK, the first is listed
    among the other nodes, the second's topic is recorded."""
    script = tmp_path / "echo_node.py"
    script.write_text(
        "import sys, rclpy\n"
        "from rclpy.node import Node\n"
        "from sensor_msgs.msg import NavSatFix\n"
        "from std_msgs.msg import Float64\n"
        "rclpy.init(args=sys.argv)\n"
        "n = Node(sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith('-') else 'echo')\n"
        "pub = n.create_publisher(Float64, '/user/' + n.get_name() + '/latitude', 10)\n"
        "n.create_subscription(NavSatFix, '/ssins/nav/fix', lambda m: pub.publish(Float64(data=m.latitude)), 10)\n"
        "try:\n    rclpy.spin(n)\nexcept BaseException:\n    pass\n")
    env = dict(ros_env, SSINS_DOMAIN_LOCK_DIR=str(tmp_path / "locks"))      # the user's domain, not the test's lease
    before = subprocess.Popen([sys.executable, str(script), "early_user"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        time.sleep(2.0)
        scn = tmp_path / "short.yaml"
        raw = yaml.safe_load(config_path("default.yaml").read_text())
        raw.update(SHORT)
        scn.write_text(yaml.safe_dump(raw))
        r = subprocess.run([str(Path(sys.executable).parent / "ssins"), "graph", "--scenario", str(scn),
                            "--domain-id", str(ros_domain), "--record", str(tmp_path / "run"),
                            "--extra-node", f"late_user={sys.executable} {script}"],
                           env=env, capture_output=True, text=True, timeout=300)
    finally:
        before.send_signal(signal.SIGINT)
        before.wait(10)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ssins graph: OK" in r.stdout, r.stdout
    summary = json.loads(next((tmp_path).rglob("*summary.json")).read_text())
    assert "/early_user" in summary["graph"]["other_nodes"], summary["graph"]
    info, _ = reader.bag_info(tmp_path / "run")
    assert info["/user/late_user/latitude"].count > 0, sorted(info)


def test_a_paused_realtime_consumer_resumes_and_the_run_says_so(ssins_graph):
    """SIGSTOP of the mechanization for 20 s (8000 samples, past the 5000 the reliable history holds) in a
    45-s realtime run, then SIGCONT: it re-synchronises and navigates on; what it missed is counted, and
    the run is INCOMPLETE (exit 3), never OK.  Then a second pause from 1 s before the stream's end to 4 s
    after it: the simulator waits its finish_timeout_s (10 s) for that last ack, and the launcher's stall
    limit (5 s) does not cut that wait short (it did: the run failed as "stalled")."""
    pause = {}

    def hook(state):
        mech = state.sup.procs["mechanization"]
        now = time.monotonic()
        if "stopped" not in pause and state.sim_s >= 4.0:
            os.kill(mech.pid, signal.SIGSTOP)
            pause["stopped"] = now
        elif "stopped" in pause and "resumed" not in pause and now - pause["stopped"] >= 20.0:
            os.kill(mech.pid, signal.SIGCONT)
            pause["resumed"] = now
        elif "resumed" in pause and "stopped_at_end" not in pause and state.sim_s >= 44.0:
            os.kill(mech.pid, signal.SIGSTOP)
            pause["stopped_at_end"] = now
        elif "stopped_at_end" in pause and "resumed_after_end" not in pause and now - pause["stopped_at_end"] >= 5.0:
            os.kill(mech.pid, signal.SIGCONT)
            pause["resumed_after_end"] = now

    run = ssins_graph({"duration_h": 0.0125, "imu_rate_hz": 400.0, "output_interval_s": 0.1}, pacing="realtime",
                      hook=hook, allow_incomplete=True, stall_timeout=5.0,
                      params={"sensor_simulator": {"finish_timeout_s": 10.0}})
    assert "resumed_after_end" in pause, pause
    g = run.result
    mech = g.diagnostics["ssins: mechanization"]
    n = run.scenario.n_samples
    assert int(mech["samples_processed"]) == n, mech               # it went on to the last sample
    assert len(run.nav) == run.scenario.n_nav, len(run.nav)         # a fix for every navigation step
    filled = int(mech["samples_filled"])
    if filled:
        assert g.status.startswith("INCOMPLETE") and g.exit_status == 3, g.status
        assert any("samples filled" in x for x in g.incomplete), g.incomplete
    else:                                                          # the writer's history held the backlog
        assert g.status.startswith("OK"), g.status


@pytest.mark.parametrize("param, needle", [
    ("mechanization.max_gap_samples=abc", "expected an integer, got a string 'abc'"),
    ("mechanization.bogus=1", "unknown parameter 'bogus'"),
    ("sensor_simulator.pacing=fast", "must be one of ['lockstep', 'realtime']"),
    ("nobody.x=1", "no node 'nobody'"),
])
def test_a_bad_param_is_one_line_before_any_node_starts(tmp_path, param, needle, capsys):
    from space_stable_ins import cli
    t0 = time.monotonic()
    rc = cli.main(["graph", "--hours", "0.001", "--record", str(tmp_path / "run"), "--param", param])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.count("\n") == 1, err
    assert time.monotonic() - t0 < 20 and not (tmp_path / "run").exists()


def test_a_rate_2_play_on_a_busy_machine_gives_the_bags_fixes_or_is_not_ok(ssins_graph, ssins_node, ros_context,
                                                                              ros_env, tmp_path):
    """Standalone mechanization and error_monitor fed by ``ssins bag play BAG --rate 2`` while two busy
    loops load both cores: the fixes they publish equal the bag's own, or the mechanization's exit says
    the run is incomplete (3) and counts what it filled; never exit 0 with different fixes."""
    from sensor_msgs.msg import NavSatFix

    from space_stable_ins.graph.supervisor import NodeProcess

    run = ssins_graph(SHORT)
    node = rclpy.create_node("fix_listener", context=ros_context)
    got = []
    node.create_subscription(NavSatFix, tc.TOPIC_NAV_FIX,
                             lambda m: got.append((stamp_ns(m.header.stamp), m.latitude, m.longitude, m.altitude)),
                             tc.DATA_QOS)
    spinner = Spinner(node)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        mech = ssins_node("mechanization")
        monitor = ssins_node("error_monitor")
        play = NodeProcess.console("ssins", ["bag", "play", str(run.bag), "--rate", "2"], ros_env,
                                   tmp_path / "play.log", name="bag_play")
        try:
            deadline = time.monotonic() + 120.0
            while mech.alive() and time.monotonic() < deadline:
                spinner.spin_for(0.1)
            spinner.spin_for(0.5)                       # the last fixes in flight
            assert play.wait(30.0) == 0, play.describe()
        finally:
            play.stop()
    finally:
        for proc in busy:
            proc.kill()
            proc.wait(5.0)
        spinner.shutdown()
        node.destroy_node()
    mech_exit = mech.wait(5.0)
    assert monitor.wait(30.0) in (0, 3), monitor.describe()
    assert "Traceback" not in mech.log() + monitor.log()
    nav = run.nav
    expected = list(zip(np.round(nav.t * 1e9).astype(np.int64), nav["latitude"], nav["longitude"], nav["altitude"],
                        strict=True))
    if mech_exit == 0:
        assert len(got) == len(expected) == run.scenario.n_nav, (len(got), len(expected))
        worst = max(max(abs(a - b) for a, b in zip(g[1:], e[1:], strict=True))
                    for g, e in zip(got, expected, strict=True))
        assert max(abs(g[0] - int(e[0])) for g, e in zip(got, expected, strict=True)) < 1000      # the same stamps
        assert worst < 1e-9, f"exit 0 with fixes off the bag's by {worst:g}"
    else:
        assert mech_exit == 3, mech.describe()
        assert "filled" in mech.log() or "missing" in mech.log(), mech.describe()


def test_frame_ids_are_parameters(ssins_graph):
    """REP-105 style frame names set on every node: the run is OK and every message carries them."""
    from space_stable_ins.nodes.adapters import cdr_frame_id
    frames = {"sensor_frame_id": "imu_link", "ned_frame_id": "local_ned", "error_frame_id": "nav_error"}
    nodes = ("sensor_simulator", "gimbal_controller", "mechanization", "error_monitor", "bag_recorder")
    run = ssins_graph(SHORT, params={name: frames for name in nodes})
    assert run.result.status == "OK", run.result.status
    wanted = tc.topic_frames("imu_link", "local_ned", "nav_error")
    seen = {}
    for topic, _, data in reader.iter_raw(run.bag, set(wanted)):
        seen.setdefault(topic, set()).add(cdr_frame_id(data).decode())
    assert seen and all(seen[x] == {wanted[x]} for x in seen), seen
    assert {tc.TOPIC_IMU, tc.TOPIC_NAV_FIX, tc.TOPIC_NAV_VELOCITY, tc.TOPIC_ERROR_POSITION} <= set(seen), sorted(seen)
