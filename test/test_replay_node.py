"""The ``bag_replay`` node (semi-physical simulation, Sect. 5.2) in the node graph.

(a) sensor_simulator (use_replay), mechanization and bag_replay as real
    processes on a short synthesised raw-data bag: the drift samples on
    /ssins/replay/gyro equal ``core.replay.make_extra_gyro_noise`` (what
    ``batch.run`` adds) bit for bit, and the navigation errors of
    /ssins/nav/fix equal ``core.batch.run`` on the same scenario to
    TOLERANCE_NMI = 1e-6 nmile at every navigation step (measured 1.1e-7
    nmile: the graph steps per IMU sample, the batch engine applies each
    navigation step's summed drift at mid-step; that residual is
    proportional to the drift, here the replay scaled to 100 deg/h so that it
    moves the 18-s fix by 2.7e-4 nmile; at the paper's 0.01 deg/h it is
    about 1e-11 nmile), and the per-sample core stepper fed with the same drift
    samples to rounding;
(b) a missing bag, a missing topic, a wrong message type, no replay at all:
    exit status 2 with a message naming the problem, no traceback.
"""

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import Imu, NavSatFix  # noqa: E402

from space_stable_ins.bags import rawdata as rawbag  # noqa: E402
from space_stable_ins.bags import replay as replay_bag  # noqa: E402
from space_stable_ins.bags.writer import BagWriter  # noqa: E402
from space_stable_ins.core import batch, replay, scenario, units  # noqa: E402
from space_stable_ins.core.noise import CHUNK_S  # noqa: E402
from space_stable_ins.core.simulator import NavComputerCore, SensorSimulatorCore  # noqa: E402
from space_stable_ins.nodes import adapters as ad  # noqa: E402
from space_stable_ins.nodes import contract as tc  # noqa: E402
from space_stable_ins.nodes.params import default_scenario_file  # noqa: E402
from space_stable_ins.nodes.spinner import Spinner  # noqa: E402

RATE = 100.0                 # Hz, raw data and IMU
RAW_H = 0.02                 # 7200 raw samples
DURATION_H = 0.005           # 1800 IMU samples, 180 navigation steps at 10 Hz
LEVEL = 100.0                # deg/h: big enough that the replay moves the 18-s fix by ~1e-4 nmile
TOLERANCE_NMI = 1e-6


@pytest.fixture(scope="module")
def raw_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "raw"
    rawbag.write_bag(path, None, RATE, RAW_H, seed=7)
    return path


def write_scenario(path, replay_cfg):
    raw = scenario.load(default_scenario_file()).raw
    raw.update(name="replay_graph", duration_h=DURATION_H, imu_rate_hz=RATE, nav_rate_hz=10.0,
               output_interval_s=0.1)
    if replay_cfg is None:
        raw.pop("replay", None)
    else:
        raw["replay"] = replay_cfg
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def test_graph_with_replay_matches_batch(raw_bag, tmp_path, ros_context, ssins_node, spin_until):
    scn_file = write_scenario(tmp_path / "scn.yaml", {"file": str(raw_bag), "level_deg_h": LEVEL})
    scn = scenario.load(scn_file)
    n = scn.n_samples
    assert n == 1800

    node = rclpy.create_node("replay_test", context=ros_context)
    fixes, drifts, diags = [], [], []
    sub_fix = node.create_subscription(NavSatFix, tc.TOPIC_NAV_FIX, fixes.append, tc.DATA_QOS)
    sub_rep = node.create_subscription(Imu, tc.TOPIC_REPLAY_GYRO, drifts.append, tc.DATA_QOS)
    node.create_subscription(DiagnosticArray, tc.TOPIC_DIAGNOSTICS, diags.append, tc.DATA_QOS)
    spinner = Spinner(node)
    common = {"scenario_file": str(scn_file)}
    rep = ssins_node("bag_replay", params=dict(common, window_samples=50))
    mech = ssins_node("mechanization", params=common)
    # our subscriptions matched before the data flows (the simulator starts last)
    assert spin_until(spinner, lambda: sub_rep.get_publisher_count() > 0 and sub_fix.get_publisher_count() > 0,
                      20.0, procs=[rep, mech]), rep.describe() + mech.describe()
    spin_until(spinner, lambda: False, 0.5)
    sim = ssins_node("sensor_simulator", params=dict(
        common, use_replay=True, servo="ideal", pacing="lockstep", consumers=["mechanization"], start_timeout_s=20.0))
    procs = (rep, mech, sim)
    done = spin_until(spinner, lambda: sim.returncode is not None and rep.returncode is not None, 120.0)
    assert done, "\n".join(p.describe() for p in procs)
    spin_until(spinner, lambda: len(fixes) >= scn.n_nav, 5.0)
    assert sim.returncode == 0 and rep.returncode == 0, "\n".join(p.describe() for p in procs)
    for p in procs:
        assert "Traceback" not in p.log(), p.describe()
    assert "finished" in rep.log() and "finished" in sim.log()

    # the drift samples: exactly the batch engine's extra_gyro_noise rows, in order, none missing
    noise = replay_bag.make_extra_gyro_noise(scn.replay, scn.imu_rate, scn.duration)
    n_chunk = round(CHUNK_S * scn.imu_rate)
    expected = noise(0, n_chunk)[:n]                 # the batch engine's chunk 0 (the whole run)
    assert len(drifts) == n, rep.describe()
    assert [ad.sample_index(m.header.stamp, 1 / RATE) for m in drifts] == list(range(n))
    got = np.array([ad.vec(m.angular_velocity) for m in drifts])
    np.testing.assert_array_equal(got, expected)
    assert np.array_equal(expected, -np.stack([noise.series[a][0][replay.mirror_index(
        np.arange(n) + noise.series[a][1], noise.series[a][0].shape[0])] for a in "xyz"], -1))  # drift = -e
    rms_deg_h = np.sqrt(np.mean(got ** 2, axis=0)) / units.DEG_PER_HOUR
    assert np.all(rms_deg_h > 0.3 * LEVEL) and np.all(rms_deg_h < 3 * LEVEL)
    m0 = drifts[0]
    assert m0.header.frame_id == "stable_element"
    assert m0.orientation_covariance[0] == -1.0 and m0.linear_acceleration_covariance[0] == -1.0
    assert ad.vec(m0.linear_acceleration).tolist() == [0.0, 0.0, 0.0]
    assert ad.stamp_to_sec(drifts[-1].header.stamp) == pytest.approx(n / RATE, abs=1e-9)
    # the replay report in the log and on /diagnostics
    status = [s for d in diags for s in d.status if s.name == "ssins: bag replay"]
    assert status, rep.log()
    values = {v.key: v.value for v in status[-1].values}
    assert values["report"] == noise.report.format()
    assert values["samples_published"] == str(n) and values["topic"] == "/comag/raw"
    assert values["max_lead_samples"] == "50"          # never more than window_samples ahead of the simulator
    assert values["scenario_checked"] == "True"        # the simulator's latched scenario was compared
    assert noise.report.format().splitlines()[0] in rep.log()
    sim_diag = [{v.key: v.value for v in s.values} for d in diags for s in d.status
                if s.name == "ssins: sensor simulator"]
    assert sim_diag and sim_diag[-1]["replay_missing"] == "0" and sim_diag[-1]["dropped"] == "0", sim_diag[-1:]

    # navigation errors: graph vs batch engine, same scenario and seed, every navigation step
    assert len(fixes) == scn.n_nav, mech.describe()
    t = np.array([ad.stamp_to_sec(f.header.stamp) for f in fixes])
    nav = (np.radians([f.latitude for f in fixes]), np.radians([f.longitude for f in fixes]),
           np.array([f.altitude for f in fixes]))
    north, east, _ = batch.position_errors_m(nav, scn.trajectory.geodetic(t))
    lat, lon = units.to_nmile(north), units.to_nmile(east)
    ref = batch.run(scn, extra_gyro_noise=replay_bag.scenario_noise(scn))
    np.testing.assert_allclose(t, ref.t, rtol=0, atol=1e-9)
    d_lat, d_lon = np.max(np.abs(lat - ref.lat_err_nmi)), np.max(np.abs(lon - ref.lon_err_nmi))
    no_replay = batch.run(scn.with_changes(replay=None))
    effect = max(np.max(np.abs(ref.lat_err_nmi - no_replay.lat_err_nmi)),
                 np.max(np.abs(ref.lon_err_nmi - no_replay.lon_err_nmi)))
    print(f"graph vs batch: max |d lat| {d_lat:.3g} nmile, max |d lon| {d_lon:.3g} nmile; "
          f"effect of the replay {effect:.3g} nmile")
    assert d_lat < TOLERANCE_NMI and d_lon < TOLERANCE_NMI
    assert effect > 100 * TOLERANCE_NMI                 # the comparison means something
    # the graph is the per-sample stepper fed with these drift samples, to rounding
    sim_core, nav_core = SensorSimulatorCore(scn), NavComputerCore(scn)
    outs = [o for o in (nav_core.add_sample(s.f_p, s.omega_ind, 1 / RATE)
                        for s in (sim_core.step(extra_drift=d, ideal_servo=True) for d in expected)) if o is not None]
    assert len(outs) == len(fixes)
    np.testing.assert_allclose(nav[0], [o.llh[0] for o in outs], rtol=0, atol=1e-15)
    np.testing.assert_allclose(nav[1], [o.llh[1] for o in outs], rtol=0, atol=1e-15)
    node.destroy_node()


def _string_bag(path):
    """A bag whose /comag/raw carries std_msgs/String: not a rate."""
    with BagWriter(path) as bag:
        store = bag.typestore
        conn = bag.add_topic("/comag/raw", "std_msgs/msg/String")
        for k in range(20):
            bag.write(conn, 10**9 + k * 10**7, store.serialize_cdr(store.types["std_msgs/msg/String"](data="x"),
                                                                   "std_msgs/msg/String"))
    return path


def test_bad_bag_topic_or_type_exit_2_without_traceback(raw_bag, tmp_path, ssins_node):
    missing = tmp_path / "no_such_bag"
    cases = [
        ({"scenario_file": str(write_scenario(tmp_path / "a.yaml", {"file": str(missing)}))},
         [f"bag {missing} does not exist", "parameter error: raw-data replay"]),
        ({"scenario_file": str(write_scenario(tmp_path / "b.yaml", {"file": str(raw_bag)})), "topic": "/nope"},
         ["topic '/nope' not found; topics in the bag: /comag/raw", "topic from parameter 'topic'"]),
        ({"scenario_file": str(write_scenario(tmp_path / "c.yaml", None)), "bag": str(_string_bag(tmp_path / "s"))},
         ["message type std_msgs/msg/String has no default rate channel", "file from parameter 'bag'"]),
        ({"scenario_file": str(write_scenario(tmp_path / "d.yaml", None))},
         ["nothing to replay", "parameter 'bag' is empty"]),
        ({"scenario_file": str(write_scenario(tmp_path / "e.yaml", {"file": str(raw_bag), "levle_deg_h": 1}))},
         ["replay: unknown key(s) ['levle_deg_h']"]),
    ]
    procs = [(ssins_node("bag_replay", params=p), needles) for p, needles in cases]
    for proc, needles in procs:
        rc = proc.wait(timeout=30)
        log = proc.log()
        assert rc == 2, proc.describe()
        assert "Traceback" not in log, proc.describe()
        for needle in needles:
            assert needle in log, proc.describe()
