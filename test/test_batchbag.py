"""Batch runs as bags (bags/batchbag.py, ``ssins run --record``): the graph's result topics with the same
names, types, frames, units and QoS; the NavSatFix bulk encoder; read back by rosbags and by mcap_ros2."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from space_stable_ins import cli
from space_stable_ins.bags import batchbag, runbag
from space_stable_ins.bags import rawdata as rawbag
from space_stable_ins.bags import replay as replay_bag
from space_stable_ins.bags.cdr import StampedEncoder
from space_stable_ins.bags.typestore import get_typestore
from space_stable_ins.core import batch, scenario, units
from space_stable_ins.studies import covariance

SCENARIO = {
    "name": "batchbag",
    "start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": -100.0},
    "motion": {"speed_mps": 5.0, "course_deg": 30.0, "roll_amp_deg": 2.0, "pitch_amp_deg": 1.0,
               "yaw_amp_deg": 0.5, "wave_period_s": 8.0},
    "duration_h": 0.05, "imu_rate_hz": 100.0, "nav_rate_hz": 10.0, "output_interval_s": 5.0, "seed": 3,
    "errors": {"initial_attitude_arcsec": [10.0, -10.0, 30.0],
               "gyro": {"bias_deg_h": [0.01, -0.02, 0.01], "arw_deg_sqrt_h": 0.0001},
               "accel": {"bias_ug": [30.0, -20.0, 10.0], "vrw_ug_sqrt_hz": 5.0}},
}


def test_batch_bags_use_the_node_contract():
    """Batch bags declare the topics' types and QoS as the nodes do (bags/ holds a QoS copy without rclpy)."""
    from space_stable_ins.nodes import contract as c
    for topic, (msgtype, _frame) in runbag.RESULT_TOPICS.items():
        assert c.TOPIC_TYPES[topic] == msgtype, topic
    assert c.TOPIC_TYPES[runbag.TOPIC_SCENARIO] == runbag.STRING
    for ours, theirs in ((runbag.DATA_QOS, c.DATA_QOS), (runbag.LATCHED_QOS, c.LATCHED_QOS)):
        assert ours == {"history": theirs.history.name, "depth": theirs.depth,
                        "reliability": theirs.reliability.name, "durability": theirs.durability.name}
    assert c.qos_for(c.TOPIC_NAV_FIX) is c.DATA_QOS and c.qos_for(c.TOPIC_SCENARIO) is c.LATCHED_QOS


def test_fix_covariance_is_the_error_models():
    """The batch bag's fix covariance is core.covariance.FixCovariance of the run's scenario (as the
    mechanization node publishes it, test_nodes.py), the vehicle's motion left out: the model at rest."""
    res = batch.run(scenario.from_mapping(dict(SCENARIO, duration_h=0.02, output_interval_s=1.0)))
    fix = batchbag.result_messages(res)[runbag.TOPIC_NAV_FIX]
    at_rest = scenario.from_mapping(dict(SCENARIO, duration_h=0.02, motion={}))
    cov = covariance.propagate(at_rest, res.t)                      # the covariance analysis, 1-s steps
    np.testing.assert_allclose(np.sqrt(fix["position_covariance[4]"]), cov["lat_sigma"] * units.NMILE, rtol=1e-9)
    np.testing.assert_allclose(np.sqrt(fix["position_covariance[0]"]), cov["lon_sigma"] * units.NMILE, rtol=1e-9)
    assert np.all(fix["position_covariance[8]"] == 1.0) and fix["position_covariance_type"] == 2


@pytest.mark.parametrize("frame", ["", "a", "ned", "stable_element", "x" * 8, "frame_of_nine"])
def test_fixed_encoder_equals_serialize_cdr(frame):
    """Every alignment case of the frame id: the bulk NavSatFix bytes equal rosbags' serializer."""
    store = get_typestore()
    T = store.types
    rng = np.random.default_rng(len(frame))
    enc = StampedEncoder(store, runbag.NAVSATFIX, frame)
    n = 5
    stamps = rng.integers(0, 10**12, n)
    vals = {"status.status": rng.integers(-2, 3, n), "status.service": rng.integers(0, 9, n),
            "latitude": rng.normal(size=n), "longitude": rng.normal(size=n), "altitude": rng.normal(size=n),
            "position_covariance_type": 2}
    for i in range(9):
        vals[f"position_covariance[{i}]"] = rng.normal(size=n)
    M = enc.encode(stamps, vals)
    for i in range(n):
        sec, nsec = divmod(int(stamps[i]), 10**9)
        msg = T[runbag.NAVSATFIX](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                            frame_id=frame),
            status=T["sensor_msgs/msg/NavSatStatus"](status=int(vals["status.status"][i]),
                                                     service=int(vals["status.service"][i])),
            latitude=vals["latitude"][i], longitude=vals["longitude"][i], altitude=vals["altitude"][i],
            position_covariance=np.array([vals[f"position_covariance[{j}]"][i] for j in range(9)]),
            position_covariance_type=2)
        assert bytes(M[i]) == bytes(store.serialize_cdr(msg, runbag.NAVSATFIX))
    with pytest.raises(runbag.MessageTypeError, match="no field"):
        enc.encode(stamps, {"lattitude": 1.0})


@pytest.fixture(scope="module")
def result():
    return batch.run(scenario.from_mapping(SCENARIO))


def _messages(bag):
    out = {}
    with AnyReader([Path(bag)]) as r:
        conns = {c.topic: c for c in r.connections}
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
    return conns, out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_batch_bag_has_the_graph_topics(result, tmp_path, storage):
    res = result
    bag = tmp_path / "run"
    info = batchbag.write_batch_bag(bag, res, storage)
    n = len(res.t)
    assert n == 36
    expected = {t: n for t in runbag.RESULT_TOPICS} | {runbag.TOPIC_SCENARIO: 1}
    assert info["counts"] == expected == runbag.metadata_counts(bag)
    assert json.loads(runbag.counts_path(bag).read_text())["counts"] == expected
    assert info["bytes"] > 0 and info["write_s"] > 0
    conns, msgs = _messages(bag)
    for topic, (msgtype, frame) in runbag.RESULT_TOPICS.items():
        assert conns[topic].msgtype == msgtype
        qos = conns[topic].ext.offered_qos_profiles[0]
        assert (qos.depth, qos.reliability.name, qos.durability.name) == (5000, "RELIABLE", "VOLATILE")
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs[topic]]
        assert stamps == [t for t, _ in msgs[topic]]                          # bag time = header stamp
        assert stamps == [round(t * 1e9) for t in res.t]                  # = the output times
        assert {m.header.frame_id for _, m in msgs[topic]} == {frame}
    assert conns[runbag.TOPIC_SCENARIO].ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
    # the scenario, as in graph bags (topic and custom_data), loads back to the same run
    text = msgs[runbag.TOPIC_SCENARIO][0][1].data
    assert text == runbag.scenario_text(bag) == yaml.safe_dump(res.scenario.raw, sort_keys=False)
    assert scenario.loads(text).raw == res.scenario.raw
    # values and units: degrees, metres, m/s, rad
    fixes = msgs[runbag.TOPIC_NAV_FIX]
    np.testing.assert_array_equal([m.latitude for _, m in fixes], np.degrees(res.nav_llh[:, 0]))
    np.testing.assert_array_equal([m.altitude for _, m in fixes], res.nav_llh[:, 2])
    assert {(m.status.status, m.status.service, m.position_covariance_type) for _, m in fixes} == {(0, 0, 2)}
    assert fixes[-1][1].position_covariance[0] > fixes[0][1].position_covariance[0] > 0
    truth = msgs[runbag.TOPIC_TRUTH_FIX]
    np.testing.assert_array_equal([m.longitude for _, m in truth], np.degrees(res.true_llh[:, 1]))
    assert not np.any([m.position_covariance for _, m in truth])
    vel = np.array([[m.vector.x, m.vector.y, m.vector.z] for _, m in msgs[runbag.TOPIC_NAV_VELOCITY]])
    np.testing.assert_array_equal(vel, res.nav_v_n)
    att = np.array([[m.vector.x, m.vector.y, m.vector.z] for _, m in msgs[runbag.TOPIC_NAV_ATTITUDE]])
    np.testing.assert_array_equal(att, res.nav_euler)
    s = runbag.error_series(bag)
    np.testing.assert_allclose(s["lat"], res.lat_err_nmi, rtol=0, atol=1e-15)
    np.testing.assert_allclose(s["lon"], res.lon_err_nmi, rtol=0, atol=1e-15)
    np.testing.assert_allclose(s["analytic_lon"], res.analytic_lon_nmi, rtol=1e-15, atol=0)
    up = np.array([m.vector.z for _, m in msgs[runbag.TOPIC_ERROR_POSITION]])
    np.testing.assert_allclose(up, res.nav_llh[:, 2] - res.true_llh[:, 2], rtol=0, atol=1e-12)
    summary = runbag.error_summary(s)
    assert summary["max_radial_nmi"] == pytest.approx(res.summary()["max_radial_nmi"], rel=1e-12)
    _, custom = runbag.reader.bag_info(bag)
    assert custom[runbag.ENGINE_KEY] == "batch"


def test_batch_bag_decodes_with_mcap_ros2(result, tmp_path):
    """An independent reader (mcap + mcap_ros2, the schema from the bag) decodes every message."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    bag = tmp_path / "run.mcap"
    batchbag.write_batch_bag(bag, result)
    (data,) = sorted(bag.glob("*.mcap"))
    counts, lat = {}, []
    with open(data, "rb") as fh:
        for _s, ch, msg, dec in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
            if ch.topic == runbag.TOPIC_NAV_FIX:
                assert msg.log_time == dec.header.stamp.sec * 10**9 + dec.header.stamp.nanosec
                lat.append(dec.latitude)
    assert counts == runbag.metadata_counts(bag)
    np.testing.assert_array_equal(lat, np.degrees(result.nav_llh[:, 0]))


def test_ssins_run_record(tmp_path, capsys):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(SCENARIO, sort_keys=False))
    bag = tmp_path / "run.db3"
    rc = cli.main(["run", str(path), "--hours", "0.02", "--out", str(tmp_path / "o"), "--record", str(bag)])
    out = capsys.readouterr().out
    assert rc == 0 and f"wrote bag {bag} (sqlite3)" in out and "MB" in out
    assert list(bag.glob("*.db3"))
    assert runbag.metadata_counts(bag)[runbag.TOPIC_ERROR_POSITION] == 14
    assert yaml.safe_load(runbag.scenario_text(bag))["duration_h"] == 0.02      # the run's own scenario
    # an existing bag is kept unless --force; a path under a file is one clear line
    rc = cli.main(["run", str(path), "--hours", "0.02", "--out", str(tmp_path / "o"), "--record", str(bag)])
    err = capsys.readouterr().err
    assert rc == 2 and "exists already (use --force" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "file").write_text("x")
    rc = cli.main(["run", str(path), "--hours", "0.02", "--out", str(tmp_path / "o"),
                   "--record", str(tmp_path / "file" / "bag")])
    err = capsys.readouterr().err
    assert rc == 2 and "is a file, not a directory" in err and "Traceback" not in err
    assert cli.main(["run", str(path), "--hours", "0.02", "--out", str(tmp_path / "o"), "--record", str(bag),
                     "--force", "--storage", "mcap"]) == 0
    assert list(bag.glob("*.mcap")) and not list(bag.glob("*.db3"))


def test_ssins_run_applies_the_scenario_replay(tmp_path):
    """``ssins run`` passes the scenario's raw-data replay to the batch engine (bags.replay.scenario_noise)."""
    raw = tmp_path / "raw"
    rawbag.write_bag(raw, None, 100.0, 0.01, seed=5)
    raw_scn = dict(SCENARIO, duration_h=0.02, replay={"file": str(raw), "level_deg_h": 10.0})
    path = tmp_path / "replay.yaml"
    path.write_text(yaml.safe_dump(raw_scn, sort_keys=False))
    assert cli.main(["run", str(path), "--out", str(tmp_path), "--record", str(tmp_path / "bag")]) == 0
    s = runbag.error_series(tmp_path / "bag")
    scn = scenario.load(path)
    ref = batch.run(scn, extra_gyro_noise=replay_bag.scenario_noise(scn))
    plain = batch.run(scn.with_changes(replay=None))
    np.testing.assert_allclose(s["lon"], ref.lon_err_nmi, rtol=0, atol=1e-15)
    d = np.max(np.abs(s["lon"] - plain.lon_err_nmi))
    print(f"replay effect {d:.3g} nmile")
    assert d > 1e-7                         # far above the numerical noise (1e-9 nmile): the replay is in
