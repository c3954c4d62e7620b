"""The four graph nodes as real processes (issue 3), each test on a ROS_DOMAIN_ID of its own.

The test process plays the other side of the graph with an rclpy node on
its own Context (fixtures in conftest.py): a fake flow-control consumer for
the sensor simulator, an IMU source for the mechanization and the gimbal
controller, fix sources for the error monitor.
"""

import json
import math

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Vector3Stamped  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, NavSatFix  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402

from space_stable_ins.core import batch, scenario, units  # noqa: E402
from space_stable_ins.core.covariance import FixCovariance  # noqa: E402
from space_stable_ins.core.servo import ServoController, ServoGains  # noqa: E402
from space_stable_ins.core.simulator import NavComputerCore, SensorSimulatorCore  # noqa: E402
from space_stable_ins.nodes import adapters as ad  # noqa: E402
from space_stable_ins.nodes import contract as tc  # noqa: E402
from space_stable_ins.nodes.lockstep import FlowAcker  # noqa: E402
from space_stable_ins.nodes.params import default_scenario_file  # noqa: E402
from space_stable_ins.nodes.spinner import Spinner  # noqa: E402

IMU_DT = 1.0 / 200.0


def default_scenario(**changes):
    scn = scenario.load(default_scenario_file())
    return scn.with_changes(**changes) if changes else scn


def stamp_of(t):
    from builtin_interfaces.msg import Time
    return ad.sec_to_stamp(t, Time())


def imu_msg(t, f_p, omega):
    m = Imu()
    m.header.stamp = stamp_of(t)
    m.header.frame_id = tc.FRAME_STABLE_ELEMENT
    ad.set_vec(m.linear_acceleration, f_p)
    ad.set_vec(m.angular_velocity, omega)
    return m


def vec_msg(t, v):
    m = Vector3Stamped()
    m.header.stamp = stamp_of(t)
    m.header.frame_id = tc.FRAME_STABLE_ELEMENT
    ad.set_vec(m.vector, v)
    return m


def fix_msg(t, lat_deg, lon_deg, alt):
    m = NavSatFix()
    m.header.stamp = stamp_of(t)
    m.header.frame_id = tc.FRAME_STABLE_ELEMENT
    m.latitude, m.longitude, m.altitude = lat_deg, lon_deg, alt
    return m


def kv(status):
    return {v.key: v.value for v in status.values}


class Collector:
    """Subscriptions in the test node that store every message per topic."""

    def __init__(self, node):
        self.node = node
        self.msgs = {}

    def add(self, msg_type, topic, qos=tc.DATA_QOS, callback=None):
        self.msgs[topic] = store = []

        def on_msg(msg):
            store.append(msg)
            if callback is not None:
                callback(msg)
        return self.node.create_subscription(msg_type, topic, on_msg, qos)

    def __getitem__(self, topic):
        return self.msgs[topic]


def wait_ready(spin_until, spinner, col, node_name, pubs, proc, timeout=20.0):
    """Wait for the node's hello ack and for our publishers to be matched."""
    ok = spin_until(spinner, lambda: any(a.frame_id == node_name for a in col[tc.TOPIC_ACK])
                    and all(p.get_subscription_count() > 0 for p in pubs), timeout, procs=[proc])
    assert ok, f"{node_name} never said hello\n{proc.describe()}"


# --------------------------------------------------------------------------- (a)
def test_sensor_simulator_with_fake_consumer(ros_context, ssins_node, spin_until):
    duration_h, window = 0.002, 40
    scn = default_scenario(duration_h=duration_h)
    n = scn.n_samples
    assert n == 1440
    node = rclpy.create_node("fake_consumer", context=ros_context)
    col = Collector(node)
    acker_box = []
    ahead = []

    def on_imu(msg):
        k = ad.sample_index(msg.header.stamp, IMU_DT)
        acker = acker_box[0]
        last_ack = ad.sample_index(type(msg.header.stamp)(sec=acker._acked[0], nanosec=acker._acked[1]),
                                  IMU_DT) if acker._acked else -1
        if k > last_ack + window:
            ahead.append((k, last_ack))
        acker.done(msg.header.stamp)

    sub_imu = col.add(Imu, tc.TOPIC_IMU, callback=on_imu)
    acker_box.append(FlowAcker(node, inputs=[sub_imu], ack_every=10))
    col.add(Vector3Stamped, tc.TOPIC_GIMBAL_ANGLES)
    col.add(NavSatFix, tc.TOPIC_TRUTH_FIX)
    col.add(Vector3Stamped, tc.TOPIC_TRUTH_VELOCITY)
    col.add(Vector3Stamped, tc.TOPIC_TRUTH_ATTITUDE)
    col.add(Clock, "/clock")
    col.add(String, tc.TOPIC_SCENARIO, qos=tc.LATCHED_QOS)
    col.add(DiagnosticArray, tc.TOPIC_DIAGNOSTICS)
    spinner = Spinner(node)
    sim = ssins_node("sensor_simulator", params={"gimbal_angles_every_samples": 1,
        "duration_h": duration_h, "consumers": ["fake_consumer"], "window_samples": window,
        "servo": "ideal", "pacing": "lockstep", "start_timeout_s": 20.0, "diagnostics_period_s": 1.0})
    assert spin_until(spinner, lambda: sim.returncode is not None, 40.0), sim.describe()
    assert sim.returncode == 0, sim.describe()
    spin_until(spinner, lambda: False, 0.3)          # the last messages in flight
    log = sim.log()
    assert "finished" in log and "Traceback" not in log, log

    # exact message counts, no drops, the credit window held
    imus = col[tc.TOPIC_IMU]
    assert len(imus) == n, log
    assert [ad.sample_index(m.header.stamp, IMU_DT) for m in imus] == list(range(n))
    assert not ahead, f"samples beyond the credit window: {ahead[:5]}"
    assert len(col[tc.TOPIC_GIMBAL_ANGLES]) == n
    n_nav = scn.n_nav
    for topic in (tc.TOPIC_TRUTH_FIX, tc.TOPIC_TRUTH_VELOCITY, tc.TOPIC_TRUTH_ATTITUDE, "/clock"):
        assert len(col[topic]) == n_nav, topic

    # Imu: frame, REP-145 covariances, values = the core stepper's (open loop)
    gyro_var, accel_var = scn.errors.sample_variances(IMU_DT)
    assert gyro_var[0] == pytest.approx((1e-5 * units.DEG_PER_SQRT_HOUR) ** 2 / IMU_DT)
    core = SensorSimulatorCore(scn)
    for k, (m, a) in enumerate(zip(imus, col[tc.TOPIC_GIMBAL_ANGLES], strict=True)):
        s = core.step(ideal_servo=True)
        if k % 97 == 0 or k == n - 1:
            assert m.header.frame_id == "stable_element"
            assert m.orientation_covariance[0] == -1.0 and not np.any(m.orientation_covariance[1:])
            np.testing.assert_array_equal(np.asarray(m.angular_velocity_covariance).reshape(3, 3),
                                          np.diag(gyro_var))
            np.testing.assert_array_equal(np.asarray(m.linear_acceleration_covariance).reshape(3, 3),
                                          np.diag(accel_var))
            assert ad.stamp_to_sec(m.header.stamp) == pytest.approx((k + 1) * IMU_DT, abs=1e-9)
            np.testing.assert_array_equal(ad.vec(m.angular_velocity), s.omega_ind)
            np.testing.assert_array_equal(ad.vec(m.linear_acceleration), s.f_p)
            np.testing.assert_array_equal(ad.vec(a.vector), s.gimbal_angles)
            assert a.header.stamp == m.header.stamp
    f = imus[0].linear_acceleration
    assert 9.7 < math.sqrt(f.x ** 2 + f.y ** 2 + f.z ** 2) < 9.9          # m/s^2, at rest

    # truth: degrees, the scenario start, zero covariance; NED velocity; /clock per nav step
    for fix in col[tc.TOPIC_TRUTH_FIX]:
        assert fix.latitude == pytest.approx(40.0, abs=1e-12)
        assert fix.longitude == pytest.approx(116.3, abs=1e-12)
        assert fix.altitude == pytest.approx(-100.0, abs=1e-9)
        assert fix.position_covariance_type == NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
        assert not np.any(fix.position_covariance)
    assert np.allclose([ad.vec(v.vector) for v in col[tc.TOPIC_TRUTH_VELOCITY]], 0.0, atol=1e-12)
    assert col[tc.TOPIC_TRUTH_VELOCITY][0].header.frame_id == "ned"
    clocks = [ad.stamp_to_sec(m.clock) for m in col["/clock"]]
    np.testing.assert_allclose(clocks, (np.arange(n_nav) + 1) / scn.nav_rate, atol=1e-9)
    assert [ad.stamp_to_sec(m.header.stamp) for m in col[tc.TOPIC_TRUTH_FIX]] == clocks

    # the scenario (latched) with the override applied; final diagnostics
    (text,) = [m.data for m in col[tc.TOPIC_SCENARIO]]
    assert yaml.safe_load(text)["duration_h"] == duration_h
    assert scenario.loads(text).n_nav == n_nav
    sim_diag = [s for d in col[tc.TOPIC_DIAGNOSTICS] for s in d.status if s.name == "ssins: sensor simulator"]
    assert sim_diag, log
    last = kv(sim_diag[-1])
    assert last["samples_published"] == str(n) and last["dropped"] == "0", last
    assert sim_diag[-1].level == DiagnosticStatus.OK and sim_diag[-1].hardware_id == "ssins"
    node.destroy_node()


# --------------------------------------------------------------------------- (b)
def test_mechanization_matches_core_and_survives_bad_input(ros_context, ssins_node, spin_until):
    scn = default_scenario(duration_h=0.01)
    core = SensorSimulatorCore(scn)
    samples = [core.step() for _ in range(220)]
    node = rclpy.create_node("imu_source", context=ros_context)
    col = Collector(node)
    col.add(Header, tc.TOPIC_ACK)
    col.add(NavSatFix, tc.TOPIC_NAV_FIX)
    col.add(Vector3Stamped, tc.TOPIC_NAV_VELOCITY)
    col.add(Vector3Stamped, tc.TOPIC_NAV_ATTITUDE)
    pub_imu = node.create_publisher(Imu, tc.TOPIC_IMU, tc.DATA_QOS)
    pub_ang = node.create_publisher(Vector3Stamped, tc.TOPIC_GIMBAL_ANGLES, tc.DATA_QOS)
    spinner = Spinner(node)
    mech = ssins_node("mechanization", params={"duration_h": 0.01, "scenario_file": default_scenario_file()})
    wait_ready(spin_until, spinner, col, "mechanization", [pub_imu, pub_ang], mech)

    def send(s, f_p=None):
        pub_imu.publish(imu_msg(s.t_end, s.f_p if f_p is None else f_p, s.omega_ind))
        pub_ang.publish(vec_msg(s.t_end, s.gimbal_angles))

    for s in samples[:100]:
        send(s)
    bad = samples[100]
    pub_imu.publish(imu_msg(bad.t_end, [np.nan, 0.0, 9.8], bad.omega_ind))    # NaN: dropped
    pub_imu.publish(imu_msg(samples[50].t_end, samples[50].f_p, samples[50].omega_ind))   # out of order
    for s in samples[100:200]:
        send(s)
    for s in samples[201:220]:                                          # sample 200 missing: a gap
        send(s)
    n_steps = 11
    assert spin_until(spinner, lambda: len(col[tc.TOPIC_NAV_ATTITUDE]) >= n_steps, 20.0, procs=[mech]), \
        mech.describe()
    spin_until(spinner, lambda: False, 0.3)

    # the same samples through the core (the gap filled by holding sample 199)
    nav = NavComputerCore(scn)
    expected = []
    for k in range(220):
        s = samples[k] if k != 200 else samples[199]
        out = nav.add_sample(s.f_p, s.omega_ind, IMU_DT)
        if out is not None:
            expected.append((out, nav.attitude(out.t, samples[k].gimbal_angles)))
    assert len(expected) == n_steps
    fixes, vels, atts = col[tc.TOPIC_NAV_FIX], col[tc.TOPIC_NAV_VELOCITY], col[tc.TOPIC_NAV_ATTITUDE]
    assert len(fixes) == len(vels) == len(atts) == n_steps, mech.describe()
    # the fix covariance: core.covariance.FixCovariance of the scenario at the same times (the whole table
    # computed ahead here; the node's grows on demand: the same values, test_covariance.py)
    fix_cov = FixCovariance(scn)
    for fix, vel, att, (out, euler) in zip(fixes, vels, atts, expected, strict=True):
        assert ad.stamp_to_sec(fix.header.stamp) == pytest.approx(out.t, abs=1e-9)
        assert fix.latitude == pytest.approx(math.degrees(out.llh[0]), abs=1e-9)
        assert fix.longitude == pytest.approx(math.degrees(out.llh[1]), abs=1e-9)
        assert fix.altitude == pytest.approx(out.llh[2], abs=1e-6)
        assert fix.header.frame_id == "stable_element"
        assert fix.position_covariance_type == NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
        np.testing.assert_array_equal(np.asarray(fix.position_covariance)[[0, 4, 8]], fix_cov.variances(out.t))
        assert fix.position_covariance[0] > 0 and fix.position_covariance[8] == 1.0
        assert not np.any(np.asarray(fix.position_covariance)[[1, 2, 3, 5, 6, 7]])
        np.testing.assert_allclose(ad.vec(vel.vector), out.v_n, atol=1e-12)
        assert vel.header.frame_id == "ned"
        np.testing.assert_allclose(ad.vec(att.vector), euler, atol=1e-9)
    assert abs(fixes[-1].latitude - 40.0) < 1e-6                 # sane: still at the start

    assert mech.alive(), mech.describe()
    log = mech.log()
    assert "/ssins/imu: dropped message: non-finite value (NaN/inf)" in log, log
    # the old stamp of the publisher's next message: refused as not the stream's (provenance) or as out of order
    assert "/ssins/imu: dropped message: out-of-order stamp" in log or \
        "/ssins/imu: dropped message: not from the run's publisher" in log, log
    assert "gap in the sample stamps" in log, log
    assert "fix covariance: the error model's 1-sigma" in log, log
    acks = [a for a in col[tc.TOPIC_ACK] if a.frame_id == "mechanization"]
    assert ad.sample_index(acks[-1].stamp, IMU_DT) == 219
    node.destroy_node()


# --------------------------------------------------------------------------- (c)
def test_gimbal_controller_torque_equals_servo_with_params_file(ros_context, ssins_node, spin_until, tmp_path):
    gains = ServoGains(inertia=0.1, bandwidth_hz=2.0, zeta=0.5, integral_ratio=0.2)
    params = tmp_path / "gimbal.yaml"
    params.write_text(yaml.safe_dump({"gimbal_controller": {"ros__parameters": {
        "servo_inertia": gains.inertia, "servo_bandwidth_hz": gains.bandwidth_hz,
        "servo_zeta": gains.zeta, "servo_integral_ratio": gains.integral_ratio, "ack_every": 7,
        "scenario_file": default_scenario_file()}}}))
    node = rclpy.create_node("servo_test", context=ros_context)
    col = Collector(node)
    col.add(Header, tc.TOPIC_ACK)
    col.add(Vector3Stamped, tc.TOPIC_GIMBAL_COMMAND)
    col.add(DiagnosticArray, tc.TOPIC_DIAGNOSTICS)
    pub_imu = node.create_publisher(Imu, tc.TOPIC_IMU, tc.DATA_QOS)
    pub_ang = node.create_publisher(Vector3Stamped, tc.TOPIC_GIMBAL_ANGLES, tc.DATA_QOS)
    spinner = Spinner(node)
    gim = ssins_node("gimbal_controller", params_file=params)
    wait_ready(spin_until, spinner, col, "gimbal_controller", [pub_imu, pub_ang], gim)

    rng = np.random.default_rng(3)
    omegas = rng.normal(scale=1e-5, size=(100, 3))
    for k, w in enumerate(omegas):
        pub_imu.publish(imu_msg((k + 1) * IMU_DT, [0.0, 0.0, 9.8], w))
    pub_ang.publish(vec_msg(100 * IMU_DT, [0.1, math.radians(85.0), 0.2]))    # near gimbal lock
    assert spin_until(spinner, lambda: len(col[tc.TOPIC_GIMBAL_COMMAND]) >= 100 and any(
        s.level == DiagnosticStatus.WARN for d in col[tc.TOPIC_DIAGNOSTICS] for s in d.status), 15.0,
        procs=[gim]), gim.describe()
    spin_until(spinner, lambda: False, 0.3)

    servo = ServoController(gains)
    expected = np.array([servo.update(w, IMU_DT) for w in omegas])
    cmds = col[tc.TOPIC_GIMBAL_COMMAND]
    assert len(cmds) == 100
    np.testing.assert_allclose([ad.vec(m.vector) for m in cmds], expected, rtol=1e-12, atol=0)
    assert [ad.sample_index(m.header.stamp, IMU_DT) for m in cmds] == list(range(100))
    assert cmds[0].header.frame_id == "stable_element"
    # the default gains give a different torque: the params file was applied
    assert not np.allclose(ServoController().update(omegas[0], IMU_DT), expected[0])
    acks = [a for a in col[tc.TOPIC_ACK] if a.frame_id == "gimbal_controller"]
    assert ad.sample_index(acks[-1].stamp, IMU_DT) == 99          # flushed, 100 is not a multiple of 7
    (warn,) = [s for d in col[tc.TOPIC_DIAGNOSTICS] for s in d.status if s.level == DiagnosticStatus.WARN]
    assert "gimbal-lock" in warn.message and float(kv(warn)["middle_gimbal_deg"]) == pytest.approx(85.0)
    assert "gimbal-lock proximity: middle gimbal angle 85.00 deg" in gim.log()
    assert gim.stop() == 130, gim.describe()           # SIGINT: 128 + 2
    assert "Traceback" not in gim.log()
    node.destroy_node()


# --------------------------------------------------------------------------- (d)
def test_error_monitor_errors_and_summary(ros_context, ssins_node, spin_until, tmp_path):
    duration_h = 0.001                       # 36 navigation steps
    scn = default_scenario(duration_h=duration_h)
    summary_file = tmp_path / "summary.json"
    node = rclpy.create_node("fix_source", context=ros_context)
    col = Collector(node)
    col.add(Header, tc.TOPIC_ACK)
    col.add(Vector3Stamped, tc.TOPIC_ERROR_POSITION)
    col.add(Vector3Stamped, tc.TOPIC_ERROR_ANALYTIC)
    col.add(DiagnosticArray, tc.TOPIC_DIAGNOSTICS)
    pub_nav = node.create_publisher(NavSatFix, tc.TOPIC_NAV_FIX, tc.DATA_QOS)
    pub_truth = node.create_publisher(NavSatFix, tc.TOPIC_TRUTH_FIX, tc.DATA_QOS)
    spinner = Spinner(node)
    mon = ssins_node("error_monitor", params={"duration_h": duration_h, "summary_period_s": 1.0,
                                              "summary_file": str(summary_file),
                                              "scenario_file": default_scenario_file()})
    wait_ready(spin_until, spinner, col, "error_monitor", [pub_nav, pub_truth], mon)

    n = scn.n_nav
    t = (np.arange(n) + 1) / scn.nav_rate
    dlat = 1e-5 * np.sin(t)                  # deg
    dlon = -2e-5 * t / t[-1]
    for i in range(n):
        nav = fix_msg(t[i], 40.0 + dlat[i], 116.3 + dlon[i], -100.0 + 0.5)
        truth = fix_msg(t[i], 40.0, 116.3, -100.0)
        if i % 2:                            # either order: both sides are buffered
            pub_nav.publish(nav)
            pub_truth.publish(truth)
        else:
            pub_truth.publish(truth)
            pub_nav.publish(nav)
        if i == 5:
            pub_nav.publish(fix_msg(t[i] + 0.05, math.nan, 116.3, -100.0))    # dropped
    assert spin_until(spinner, lambda: len(col[tc.TOPIC_ERROR_POSITION]) >= n and summary_file.exists()
                      and json.loads(summary_file.read_text())["finished"], 15.0, procs=[mon]), mon.describe()
    spin_until(spinner, lambda: False, 0.3)

    errs = np.array([ad.vec(m.vector) for m in col[tc.TOPIC_ERROR_POSITION]])
    ana = np.array([ad.vec(m.vector) for m in col[tc.TOPIC_ERROR_ANALYTIC]])
    assert errs.shape == ana.shape == (n, 3)
    truth_llh = (math.radians(40.0), math.radians(116.3), -100.0)
    north, east, _up = batch.position_errors_m((np.radians(40.0 + dlat), np.radians(116.3 + dlon), -99.5 + 0 * t),
                                               truth_llh)
    np.testing.assert_allclose(errs[:, 0], north, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(errs[:, 1], east, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(errs[:, 2], 0.5, atol=1e-9)
    assert errs[-1, 1] == pytest.approx(-2e-5 * units.DEG * 6.387e6 * math.cos(math.radians(40.0)), rel=1e-2)
    a_lat, a_east = batch.analytic_prediction(scn, t)
    np.testing.assert_allclose(ana[:, 0], a_lat * units.NMILE, rtol=1e-12)
    np.testing.assert_allclose(ana[:, 1], a_east * units.NMILE, rtol=1e-12)
    assert not np.any(ana[:, 2])
    assert col[tc.TOPIC_ERROR_POSITION][0].header.stamp == stamp_of(t[0])

    acks = [a for a in col[tc.TOPIC_ACK] if a.frame_id == "error_monitor" and a.stamp.sec + a.stamp.nanosec]
    assert len(acks) == n and acks[-1].stamp == stamp_of(t[-1])
    summaries = [s for d in col[tc.TOPIC_DIAGNOSTICS] for s in d.status if s.name == "ssins: navigation error"]
    assert len(summaries) >= int(t[-1])                  # every sim second and at the end
    last = kv(summaries[-1])
    radial = np.hypot(north, east) / units.NMILE
    assert summaries[-1].hardware_id == "ssins" and summaries[-1].level == DiagnosticStatus.OK
    assert float(last["max_lat_nmi"]) == pytest.approx(np.max(np.abs(north)) / units.NMILE, rel=1e-9)
    assert float(last["max_lon_nmi"]) == pytest.approx(np.max(np.abs(east)) / units.NMILE, rel=1e-9)
    assert float(last["max_radial_nmi"]) == pytest.approx(radial.max(), rel=1e-9)
    assert float(last["hours_per_nmile"]) == pytest.approx(duration_h / radial.max(), rel=1e-9)
    diff = np.hypot(north - a_lat * units.NMILE, east - a_east * units.NMILE).max() / units.NMILE
    assert float(last["max_analytic_diff_nmi"]) == pytest.approx(diff, rel=1e-9)
    assert last["dropped_messages"] == "1" and last["n_fixes"] == str(n) and last["finished"] == "True"
    summary = json.loads(summary_file.read_text())
    assert summary["n_fixes"] == n and summary["max_radial_nmi"] == pytest.approx(radial.max(), rel=1e-9)
    assert "non-finite value" in mon.log()
    node.destroy_node()


# --------------------------------------------------------------------------- (e)
def test_params_file_and_remap_on_sensor_simulator(ros_context, ssins_node, spin_until, tmp_path):
    params = tmp_path / "sim.yaml"
    params.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"duration_h": 0.01}},
        "sensor_simulator": {"ros__parameters": {
            "window_samples": 30, "consumers": ["lazy_consumer"], "servo": "ideal", "pacing": "lockstep"}}}))
    node = rclpy.create_node("lazy_consumer", context=ros_context)
    col = Collector(node)
    sub = col.add(Imu, "/other/imu")
    col.add(Imu, tc.TOPIC_IMU)
    FlowAcker(node, inputs=[sub])               # says hello, never acks a sample
    pub_ack = node.create_publisher(Header, tc.TOPIC_ACK, tc.DATA_QOS)
    spinner = Spinner(node)
    sim = ssins_node("sensor_simulator", params_file=params, remaps={tc.TOPIC_IMU: "/other/imu"})
    assert spin_until(spinner, lambda: len(col["/other/imu"]) >= 30, 20.0, procs=[sim]), sim.describe()
    pub_ack.publish(Header(frame_id="lazy_consumer", stamp=stamp_of(10.0)))   # bogus: ahead of the data
    spin_until(spinner, lambda: False, 1.0)
    # window_samples = 30 from the file: samples 0..29 only, on the remapped topic
    assert [ad.sample_index(m.header.stamp, IMU_DT) for m in col["/other/imu"]] == list(range(30))
    assert col[tc.TOPIC_IMU] == []
    assert sim.alive()
    assert sim.stop() == 130, sim.describe()               # SIGINT while blocked: clean exit, 128 + 2
    log = sim.log()
    assert "window 30" in log and "Traceback" not in log, log
    assert "/ssins/flow/ack: dropped message: ack from 'lazy_consumer' ahead of the published samples" in log
    node.destroy_node()


# --------------------------------------------------------------------------- (f)
def test_bad_parameters_exit_2_without_traceback(ssins_node, tmp_path):
    bad_scn = tmp_path / "bad.yaml"
    bad_scn.write_text("imu_rate_hz: 200.0\nnav_rate_hz: 7.0\n")
    cases = [
        ("sensor_simulator", {"scenario_file": str(tmp_path / "missing.yaml")}, "scenario_file"),
        ("mechanization", {"scenario_file": str(bad_scn)}, "whole multiple of nav_rate_hz"),
        ("gimbal_controller", {"servo_zeta": -1.0}, "zeta must be > 0"),
        ("error_monitor", {"summary_file": str(tmp_path / "no" / "such" / "dir.json")},
         "parameter 'summary_file'"),
        ("sensor_simulator", {"window_samples": 5}, "parameter 'window_samples'"),
    ]
    procs = [(ssins_node(exe, params=p), needle, 2) for exe, p, needle in cases]
    # a consumer that never comes: exit status 1 after start_timeout_s, naming it
    procs.append((ssins_node("sensor_simulator", params={"consumers": ["nobody"], "start_timeout_s": 1.0,
                                                         "pacing": "lockstep"}),
                  "consumers not ready after start_timeout_s = 1 s: nobody: no publisher on /ssins/flow/ack", 1))
    for proc, needle, status in procs:
        rc = proc.wait(timeout=40)
        log = proc.log()
        assert rc == status, proc.describe()
        assert needle in log and "Traceback" not in log, proc.describe()


# --------------------------------------------------------------------------- (g)
def test_nodes_yaml_documents_every_parameter_with_its_default():
    """config/nodes.yaml: every declared parameter (the nodes' Param specs, which --help prints and the
    launcher checks against), each with the node's default; sim time for all but the simulator."""
    import importlib
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "config" / "nodes.yaml"
    doc = yaml.safe_load(path.read_text())
    for name in ("sensor_simulator", "gimbal_controller", "mechanization", "error_monitor", "bag_recorder",
                 "bag_play", "bag_replay"):
        specs = {p.name: p for p in importlib.import_module(f"space_stable_ins.nodes.{name}").PARAMS}
        own = doc[name]["ros__parameters"]
        documented = dict(doc["/**"]["ros__parameters"], **own)
        full = name in ("sensor_simulator", "gimbal_controller", "mechanization", "error_monitor")
        if full:        # every parameter, scenario_file aside (its default is the install's / the stream's)
            wanted = set(specs) - {"scenario_file"} | {"use_sim_time"}
            assert set(documented) == wanted, (name, set(documented) ^ wanted)
            assert documented["use_sim_time"] is (name != "sensor_simulator"), name
        else:           # what is documented (the required and long ones are comments) is what it declares
            assert set(own) - {"use_sim_time"} <= set(specs), (name, set(own) - set(specs))
        for key, value in (documented if full else own).items():
            if key != "use_sim_time":
                assert type(value) is type(specs[key].default) and value == specs[key].default, (name, key, value)
