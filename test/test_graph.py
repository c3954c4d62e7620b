"""The node graph as separate processes through the code path of ``ssins graph`` (graph.runner).

* all four nodes + bag_recorder on a short scenario (0.01 h, IMU 100 Hz, nav 10 Hz, with motion,
  gyro/accel biases and noise): the navigation errors recorded in the bag
  (/ssins/error/position) equal ``core.batch.run`` on the same scenario (same seed) to
  TOLERANCE_NMI = 1e-6 nmile at every navigation step (measured: about 1e-9 nmile); the bag
  holds every published message (IMU = n_samples, fixes = n_nav, ...) and is readable by
  rosbags, by the project's reader and by mcap + mcap_ros2;
* a node killed with SIGKILL mid-run is reported by the supervisor with its name and exit
  code, the others are stopped, and the bag is closed and readable;
* a node failing at start-up (parameter error, exit 2) is reported the same way;
* bad command-line options are errors before anything starts;
* a scenario with a ``replay:`` mapping also runs bag_replay (raw-data replay, Sect. 5.2) and
  still matches the batch engine to TOLERANCE_NMI (measured about 1e-7 nmile).
"""

import io
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

from space_stable_ins import cli
from space_stable_ins.bags import rawdata as rawbag
from space_stable_ins.bags import replay as replay_bag
from space_stable_ins.bags import runbag
from space_stable_ins.commands import graph as graph_cmd
from space_stable_ins.core import batch, scenario
from space_stable_ins.graph.runner import GraphOptions, run_graph

TOLERANCE_NMI = 1e-6

SCENARIO = {
    "name": "graph_vs_batch",
    "start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": -100.0},
    "motion": {"speed_mps": 5.0, "course_deg": 30.0, "roll_amp_deg": 2.0, "pitch_amp_deg": 1.0,
               "yaw_amp_deg": 0.5, "wave_period_s": 8.0},
    "duration_h": 0.01, "imu_rate_hz": 100.0, "nav_rate_hz": 10.0, "output_interval_s": 0.1, "seed": 7,
    "damping": {"vertical": True, "vertical_tau_s": 100.0, "horizontal": False},
    "errors": {"input_model": "paper",
               "gyro": {"bias_deg_h": [0.01, -0.02, 0.01], "scale_factor_ppm": [1.0, 1.0, 1.0],
                        "misalignment_arcsec": {"xz": 2.0, "yz": 2.0}, "arw_deg_sqrt_h": 0.0001},
               "accel": {"bias_ug": [300.0, -200.0, 100.0], "vrw_ug_sqrt_hz": 5.0}},
}

PER_SAMPLE = ("/ssins/imu", "/ssins/gimbal/command")
PER_STEP = ("/ssins/gimbal/angles", "/ssins/truth/fix", "/ssins/truth/velocity", "/ssins/truth/attitude",
            "/ssins/nav/fix", "/ssins/nav/velocity", "/ssins/nav/attitude", "/ssins/error/position",
            "/ssins/error/analytic", "/clock")


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "graph_vs_batch.yaml"
    path.write_text(yaml.safe_dump(SCENARIO, sort_keys=False))
    return path


def options(scenario_file, tmp_path, ros_domain, **kw):
    kw.setdefault("record", str(tmp_path / "run.mcap"))
    return GraphOptions(scenario_file=str(scenario_file), domain_id=ros_domain,
                        plot=str(tmp_path / "errors.png"), summary=str(tmp_path / "summary.json"),
                        progress_every=2.0, stall_timeout=30.0, **kw)


def mcap_messages(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (data,) = sorted(Path(bag).glob("*.mcap"))
    out = {}
    with open(data, "rb") as fh:
        for _s, ch, msg, dec in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            out.setdefault(ch.topic, []).append((msg.log_time, dec))
    return out


def test_graph_matches_batch_and_records_every_message(scenario_file, tmp_path, ros_env, ros_domain):
    out = io.StringIO()
    res = run_graph(options(scenario_file, tmp_path, ros_domain), out=out)
    text = out.getvalue()
    assert res.ok, f"{res.failure}\n{text}\n" + "\n".join(
        (res.log_dir / f"{n}.log").read_text() for n in res.exit_codes)
    assert "sim " in text                                       # progress lines
    assert res.exit_codes["sensor_simulator"] == 0 and res.exit_codes["bag_recorder"] == 130   # SIGINT at the end
    scn = scenario.load(scenario_file)
    n, n_nav = round(scn.duration * scn.imu_rate), scn.n_nav
    assert (res.n_samples, res.n_nav) == (n, n_nav) == (3600, 360)

    # every published message is in the bag: rosbags, reading every message
    bag = res.record
    counts = runbag.topic_counts(bag)
    for topic in PER_SAMPLE:
        assert counts[topic] == n, (topic, counts)
    for topic in PER_STEP:
        assert counts[topic] == n_nav, (topic, counts)
    assert counts["/ssins/scenario"] == 1
    assert res.recorder_counts == counts == runbag.metadata_counts(bag)

    # ... and with the independent mcap + mcap_ros2 readers
    mc = mcap_messages(bag)
    assert {t: len(v) for t, v in mc.items()} == {t: c for t, c in counts.items() if c}
    imu_stamps = sorted(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in mc["/ssins/imu"])
    assert imu_stamps == [round((k + 1) / scn.imu_rate * 1e9) for k in range(n)]
    assert sorted(t for t, _ in mc["/ssins/imu"]) == imu_stamps          # bag time = header stamp
    # the final diagnostics of the simulator (all samples published) and of the error monitor
    diag = {st.name: {kv.key: kv.value for kv in st.values} for _, arr in mc["/diagnostics"] for st in arr.status}
    assert diag["ssins: sensor simulator"]["samples_published"] == str(n)
    assert diag["ssins: navigation error"]["finished"] == "True"

    # the run can be reproduced from the bag alone
    scn_bag = scenario.loads(runbag.scenario_text(bag))
    assert (scn_bag.seed, scn_bag.duration, scn_bag.imu_rate, scn_bag.nav_rate) == \
        (scn.seed, scn.duration, scn.imu_rate, scn.nav_rate)

    # navigation errors: graph (bag) vs batch engine, same scenario and seed, every navigation step
    ref = batch.run(scn)
    s = runbag.error_series(bag)
    assert len(s["t"]) == len(ref.t) == n_nav
    np.testing.assert_allclose(s["t"], ref.t, rtol=0, atol=1e-9)
    d_lat = np.max(np.abs(s["lat"] - ref.lat_err_nmi))
    d_lon = np.max(np.abs(s["lon"] - ref.lon_err_nmi))
    print(f"graph vs batch: max |d lat| {d_lat:.3g} nmile, max |d lon| {d_lon:.3g} nmile "
          f"(errors up to {np.max(np.abs(ref.lat_err_nmi)):.3g} / {np.max(np.abs(ref.lon_err_nmi)):.3g} nmile)")
    assert d_lat < TOLERANCE_NMI and d_lon < TOLERANCE_NMI
    assert np.max(np.abs(ref.lon_err_nmi)) > 100 * TOLERANCE_NMI       # the comparison means something
    # ... the project's reader agrees
    from space_stable_ins.bags.reader import read_series
    pos = read_series(bag, "/ssins/error/position", ["vector.x"])
    np.testing.assert_allclose(np.sort(pos.values["vector.x"]), np.sort(s["lat"] * 1852.0), rtol=1e-12, atol=0)

    # outputs: plot, summary (error monitor's + graph section), printed report
    assert Path(tmp_path / "errors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summ = json.loads(Path(tmp_path / "summary.json").read_text())
    assert summ["finished"] is True and summ["n_fixes"] == n_nav
    assert summ["graph"]["ok"] is True and summ["graph"]["bag_counts"]["/ssins/imu"] == n
    assert abs(summ["max_lat_nmi"] - res.errors["max_lat_nmi"]) < 1e-12
    from space_stable_ins.graph.runner import format_report
    report = format_report(res)
    for needle in ("max latitude error", "max longitude error", "max radial error", "1 nmile per",
                   "graph vs analytic"):
        assert needle in report


def test_the_inprocess_graph_matches_batch(ssins_graph, scenario_file):
    """The plugin's path: the project's nodes in one process on one executor (graph/inprocess.py) record every
    message and navigate as the batch engine does, as the separate processes above."""
    run = ssins_graph(str(scenario_file))
    res, scn = run.result, scenario.load(scenario_file)
    assert res.ok and res.status == "OK" and set(res.exit_codes.values()) == {0}, (res.status, res.exit_codes)
    for topic in PER_SAMPLE:
        assert run.counts[topic] == res.n_samples == 3600, (topic, run.counts)
    for topic in PER_STEP:
        assert run.counts[topic] == res.n_nav == 360, (topic, run.counts)
    assert run.counts == runbag.topic_counts(run.bag)                  # the recorder's counts are the bag's
    ref = batch.run(scn)
    err = run.errors
    np.testing.assert_allclose(err.stamps, ref.t, rtol=0, atol=1e-9)
    d = max(np.max(np.abs(err.vector.x / 1852.0 - ref.lat_err_nmi)), np.max(np.abs(err.vector.y / 1852.0 -
                                                                                ref.lon_err_nmi)))
    print(f"in-process graph vs batch: {d:.3g} nmile")
    assert d < TOLERANCE_NMI
    assert res.errors["max_lat_nmi"] == pytest.approx(float(np.max(np.abs(ref.lat_err_nmi))), abs=TOLERANCE_NMI)


def test_killed_node_is_reported_and_the_bag_still_closes(scenario_file, tmp_path, ros_env, ros_domain):
    killed = []

    def hook(state):
        mech = state.sup.procs["mechanization"]
        if not killed and state.sim_s >= 5.0 and mech.returncode is None:
            os.kill(mech.pid, signal.SIGKILL)
            killed.append(state.sim_s)

    out = io.StringIO()
    rc = graph_cmd.execute(options(scenario_file, tmp_path, ros_domain, hook=hook), out=out)
    text = out.getvalue()
    assert killed, text
    assert rc == 1, text
    assert isinstance(json.loads(Path(tmp_path / "summary.json").read_text())["graph"]["shm_removed"], list)
    assert "node 'mechanization' died (killed by SIGKILL (exit code -9))" in text, text
    summ = json.loads(Path(tmp_path / "summary.json").read_text())["graph"]
    assert summ["ok"] is False and "mechanization" in summ["failure"]
    codes = summ["exit_codes"]
    assert codes["mechanization"] == -9
    assert all(c is not None for c in codes.values()), codes          # everything was stopped
    assert codes["bag_recorder"] == 130                                # closed its bag on SIGINT
    bag = tmp_path / "run.mcap"
    counts = runbag.topic_counts(bag)
    recorded = json.loads(runbag.counts_path(bag).read_text())["counts"]
    assert counts == recorded                                          # nothing recorded was lost
    assert 0 < counts["/ssins/imu"] < 3600
    mc = mcap_messages(bag)
    assert len(mc["/ssins/imu"]) == counts["/ssins/imu"]


def test_node_failing_at_start_is_reported(scenario_file, tmp_path, ros_env, ros_domain):
    out = io.StringIO()
    opts = options(scenario_file, tmp_path, ros_domain,
                   node_params={"gimbal_controller": {"servo_zeta": -1.0}})
    rc = graph_cmd.execute(opts, out=out)
    text = out.getvalue()
    assert rc == 1, text
    assert "node 'gimbal_controller' died (exit code 2)" in text, text
    assert "parameter error" in text          # the tail of the node's log is shown
    assert runbag.metadata_counts(tmp_path / "run.mcap")["/ssins/imu"] == 0


def test_bad_options_are_errors_before_starting(scenario_file, tmp_path, capsys):
    (tmp_path / "exists").mkdir()
    (tmp_path / "exists" / "keep.txt").write_text("x")
    rc = cli.main(["graph", "--scenario", str(scenario_file), "--record", str(tmp_path / "exists"), "--force"])
    assert rc == 2 and "is not a bag; not removing it" in capsys.readouterr().err
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x")
    rc = cli.main(["graph", "--scenario", str(scenario_file), "--record", str(bag)])
    assert rc == 2 and "exists already (use --force" in capsys.readouterr().err
    rc = cli.main(["graph", "--scenario", str(tmp_path / "nope.yaml"), "--record", str(tmp_path / "b2")])
    assert rc == 2 and "nope.yaml" in capsys.readouterr().err
    rc = cli.main(["graph", "--scenario", str(scenario_file), "--record", str(tmp_path / "b3"), "--hours", "-1"])
    assert rc == 2 and "--hours must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "b2").exists() and not (tmp_path / "b3").exists()


def test_graph_with_raw_data_replay_matches_batch(scenario_file, tmp_path, ros_env, ros_domain):
    """A scenario with a replay: mapping starts bag_replay too (use_replay on the simulator); the
    errors equal the batch engine's with the same replay, and /ssins/replay/gyro is recorded."""
    raw_bag = tmp_path / "raw"
    rawbag.write_bag(raw_bag, None, 100.0, 0.02, seed=7)
    rep_file = tmp_path / "replay.yaml"
    rep_file.write_text(yaml.safe_dump(dict(SCENARIO, duration_h=0.005,
                                            replay={"file": str(raw_bag), "level_deg_h": 100.0}), sort_keys=False))
    out = io.StringIO()
    res = run_graph(options(rep_file, tmp_path, ros_domain), out=out)
    assert res.ok, f"{res.failure}\n{out.getvalue()}"
    assert "raw-data replay (bag_replay)" in out.getvalue()
    assert res.exit_codes["bag_replay"] == 0
    counts = runbag.topic_counts(res.record)
    assert counts["/ssins/replay/gyro"] == counts["/ssins/imu"] == res.n_samples == 1800
    scn = scenario.load(rep_file)
    ref, s = batch.run(scn, extra_gyro_noise=replay_bag.scenario_noise(scn)), runbag.error_series(res.record)
    d = max(np.max(np.abs(s["lat"] - ref.lat_err_nmi)), np.max(np.abs(s["lon"] - ref.lon_err_nmi)))
    print(f"replay graph vs batch: {d:.3g} nmile")
    assert d < TOLERANCE_NMI
    # without the replay the errors differ by far more than the tolerance: the replay is in
    plain = batch.run(scn.with_changes(replay=None))
    assert np.max(np.abs(s["lon"] - plain.lon_err_nmi)) > 10 * TOLERANCE_NMI


def test_bag_play_reruns_mechanization_on_the_recorded_stream(ssins_graph, scenario_file):
    """Record once, then play /ssins/imu, the gimbal angles and the truth into a fresh mechanization,
    error_monitor and recorder (lockstep): the navigation equals the original run's."""
    from space_stable_ins.testing import assert_nav_matches
    first = ssins_graph(str(scenario_file))
    again = ssins_graph(str(scenario_file), play=str(first.bag))
    assert again.counts["/ssins/imu"] == first.counts["/ssins/imu"] == first.result.n_samples
    assert "bag_play" in again.result.exit_codes and "sensor_simulator" not in again.result.exit_codes
    assert assert_nav_matches(again, first, tol_nmi=1e-9) == 0.0          # the same bytes in: the same fixes
    assert np.array_equal(again.errors["vector.y"], first.errors["vector.y"])


def test_realtime_graph_run(ssins_graph):
    """The whole graph with the simulator on the wall-clock schedule: nothing waits, nothing is lost."""
    run = ssins_graph("default", hours=0.003, pacing="realtime")
    res = run.result
    assert res.ok and run.counts["/ssins/imu"] == res.n_samples == 2160
    assert run.counts["/ssins/nav/fix"] == res.n_nav
    sim = res.diagnostics["ssins: sensor simulator"]
    assert sim["pacing"] == "realtime" and 0.0 <= float(sim["lateness_share_within_1ms"]) <= 1.0
    assert int(sim["lateness_samples"]) == res.n_samples                 # every sample's lateness is counted
    assert res.sim_wall_s >= 0.99 * res.n_samples / 200.0                # never ahead of the wall clock
    assert int(sim["command_latency_samples"]) > 1000                      # closed loop on the controller


def test_a_recorder_without_the_imu_topic_still_paces_the_lockstep_graph(ssins_graph, scenario_file, tmp_path,
                                                                         capsys):
    """A small bag for a long run: the recorder still takes /ssins/imu (its acks follow it) and
    /ssins/scenario (its checks, the final ack), but records only the topics asked for."""
    topics = ["/ssins/nav/fix", "/ssins/error/position", "/diagnostics", "/ssins/run"]
    run = ssins_graph("default", hours=0.003, params={"bag_recorder": {"topics": topics}})
    assert set(run.counts) == set(topics) and run.counts["/ssins/nav/fix"] == run.result.n_nav
    assert run.result.ok and run.scenario.name == "default" and len(run.errors.t) == run.result.n_nav
    rc = cli.main(["graph", "--scenario", str(scenario_file), "--record", str(tmp_path / "x.mcap"),
                   "--param", "bag_recorder.topics=[/ssins/nav/fix]"])
    err = capsys.readouterr().err
    assert rc == 2 and "must include ['/ssins/error/position', '/diagnostics']" in err, err
