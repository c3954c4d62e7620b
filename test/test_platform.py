"""Four-gimbal platform (Sect. 3.1/3.2): kinematics, gimbal lock, loop margins, divergence, stepper = batch.

* C_b^p from the four pick-offs equals the scipy composition of the axis rotations; the plant's
  gimbal axes are the derivative of C_b^p;
* a turn that locks three gimbals (north to east at the equator) is refused by the plant with
  three gimbals and run with four (the outer gimbal takes the turn, the inner stays near 0);
* the margins of servo.AxisLoop equal a direct frequency-response measurement on the real
  per-sample plant and controller (|L| at the crossover 1 within 1e-3, phase within 0.05 deg);
* an unstable or marginal loop is refused with its margins (check_loop, scenario load), and a
  loop run anyway (check=False) is stopped by the run-time monitor; the single-inertia 1-Hz PID
  with 10 samples of command delay passes, with 40 it is refused and diverges;
* zero base motion, ideal sensor, no friction or disturbance: the stable element's residual is exactly 0,
  it turns with the configured drift only (to the rounding of its per-sample updates), and the navigation
  equals the ideal-servo batch engine;
* the per-sample stepper (PlatformSensorSimulatorCore + PlatformController + NavComputerCore)
  equals batch.run with the servo on: TOLERANCE_NMI = 1e-9 nmile (measured about 1e-10);
* a base motion beyond the +-5 deg/s range at the sensor is reported as saturation and stops the run.
"""

import math
from collections import deque

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_batch import run_steppers

from space_stable_ins.core import batch, comagnetometer, earth, platform, scenario, servo, simulator, trajectory, units

TOLERANCE_NMI = 1e-9


def _raw(platform_cfg=None, **kw):
    raw = {"start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": -100.0},
           "duration_h": 0.01, "imu_rate_hz": 1000.0, "nav_rate_hz": 10.0, "output_interval_s": 1.0,
           "platform": platform_cfg if platform_cfg is not None else {}}
    raw.update(kw)
    return raw


# ------------------------------------------------------------------------------------ kinematics

def test_C_bp_from_gimbals_equals_scipy_rotations():
    rng = np.random.default_rng(3)
    for _ in range(20):
        se, inner, middle, outer = rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3), rng.uniform(-3, 3)
        ref = (Rotation.from_rotvec(se * np.array([0, 0, 1.0]))
               * Rotation.from_rotvec(inner * np.array([1.0, 0, 0]))
               * Rotation.from_rotvec(middle * np.array([0, 1.0, 0]))
               * Rotation.from_rotvec(outer * np.array([0, 0, 1.0])))
        C = platform.C_bp_from_gimbals(se, inner, middle, outer)
        assert np.allclose(C, ref.as_matrix(), atol=1e-14)
        back = platform.gimbals_from_C_bp(C, outer)
        assert np.allclose(np.angle(np.exp(1j * (np.array(back) - [se, inner, middle]))), 0.0, atol=1e-12)
        # Eq. (8) only needs C_b^p: the legacy ZYX angles rebuild it
        assert np.allclose(simulator.C_bp_from_angles(simulator.euler_zyx(C)), C, atol=1e-13)
        # the axes are the derivative: d C / d angle_k = [a_k] C
        axes = platform.gimbal_axes(se, inner, middle, outer)
        h = 1e-6
        for k in range(4):
            ang = np.array([se, inner, middle, outer])
            ang[k] += h
            dC = (platform.C_bp_from_gimbals(*ang) - C) / h
            w = dC @ C.T
            assert np.allclose([w[2, 1], w[0, 2], w[1, 0]], axes[:, k], atol=1e-5)
    # orthogonal torquing axes at inner = 0, lock at 90 deg
    assert platform.lock_metric(0.3, 0.0, 1.0) == pytest.approx(1.0)
    assert platform.lock_metric(0.3, math.radians(89.0), 1.0) == pytest.approx(math.cos(math.radians(89.0)))


def _turn_at_equator(gimbals, hours=0.015):
    """Equator, heading north, turn 90 deg to east at 2 deg/s: three gimbals reach inner = -90 deg."""
    return scenario.from_mapping(_raw(
        {"gimbals": gimbals, "coulomb_friction_nm": 0.0, "comagnetometer": {"bandwidth_hz": 100.0},
         "servo": {"loop_hz": 10.0}, "settle_s": 0.0},
        start={"latitude_deg": 0.0, "longitude_deg": 10.0, "altitude_m": -50.0},
        motion={"speed_mps": 5.0, "course_deg": 0.0,
                "manoeuvres": [{"at_s": 5.0, "turn_deg": 90.0, "turn_rate_deg_s": 2.0}]},
        duration_h=hours))


def test_three_gimbals_lock_in_a_turn_that_four_gimbals_take():
    with pytest.raises(platform.PlatformDivergence, match=r"gimbal lock: inner gimbal at -8[5-9]"):
        batch.run(_turn_at_equator(3))
    scn = _turn_at_equator(4)
    res = batch.run(scn)
    assert res.platform.min_lock_metric > 0.99            # inner gimbal within 8 deg of 0 all the time
    assert res.platform.isolation_max_arcsec < 5.0
    # the outer gimbal took the turn: stepper pick-offs at the end (the per-sample stepper at 500 Hz, half the
    # Python steps: the turn is the same, and 500 Hz still samples the 100-Hz comagnetometer; measured: the
    # outer gimbal turned 90.0 deg, the inner stayed within 1.0 deg)
    stepped = scn.with_changes(imu_rate_hz=500.0)
    sim = simulator.make_sensor_simulator(stepped)
    ctl = servo.PlatformController(stepped.platform)
    tau = None
    inner = []
    for _ in range(sim.n_samples):
        s = sim.step(tau)
        tau = ctl.update(s.comag_signal)
        inner.append(s.pickoffs[0])
    start = platform.outer_for_zero_inner(sim.C_pi.T @ sim.hull_C_bi(0.0)[0])
    assert abs(abs(s.pickoffs[3] - start) - math.pi / 2) < math.radians(2.0)
    assert max(abs(np.array(inner))) < math.radians(8.0)


# ------------------------------------------------------------------------------------ loop margins

def _measure_loop(cfg, f, seconds=8.0, amp=1e-3):
    """L(f) measured on the per-sample plant and controller: torque injection on x, L = -C/U (Hann window)."""
    scn = scenario.from_mapping(_raw({"coulomb_friction_nm": 0.0}))
    dt, d = cfg.dt, cfg.command_delay_samples
    hp, seg = scn.trajectory.hull_params(), scn.trajectory.segments
    C_bi, w_b, work = np.empty((3, 3)), np.empty(3), np.empty((3, 3, 3))
    hh, hc = trajectory.hull_grid_step(cfg.sample_rate_hz), trajectory.hull_cache()
    C_pi = batch.nominal_C_pi(scn.trajectory.lam0)
    trajectory.hull_state(0.0, hp, seg, C_bi, w_b, work)
    plant = platform.PlatformPlant(cfg, C_pi.T @ C_bi)
    ctl = servo.PlatformController(cfg)
    ring = deque([np.zeros(3)] * d)
    n = int(seconds / dt)
    u_x, c_x = np.empty(n), np.empty(n)
    f_p = np.array([0.0, 0.0, 9.8])
    for k in range(n):
        c = ring.popleft()
        u = c.copy()
        u[0] += amp * math.sin(2 * math.pi * f * k * dt)
        trajectory.hull_sample(k, dt, hh, hp, seg, hc, C_bi, w_b, work)
        plant.step(C_pi, C_bi, w_b, u, f_p)
        ring.append(ctl.update(plant.signal))
        u_x[k], c_x[k] = u[0], c[0]
    half = n // 2
    win = np.hanning(n - half)
    e = np.exp(-2j * math.pi * f * dt * np.arange(half, n))
    return -np.sum(win * c_x[half:] * e) / np.sum(win * u_x[half:] * e)


@pytest.mark.parametrize("mode, bandwidth", [("rate", 100.0), ("angle", 30.0)])
def test_margins_equal_a_direct_frequency_response_simulation(mode, bandwidth):
    cfg = scenario.from_mapping(_raw({"coulomb_friction_nm": 0.0,
                                      "comagnetometer": {"mode": mode, "bandwidth_hz": bandwidth},
                                      "servo": {"loop_hz": "auto", "command_delay_samples": 2}})).platform
    m = platform.loop_margins(cfg)
    assert m.stable and 44.9 < m.phase_margin_deg < 60 and m.gain_margin_db > 9.9
    loop = servo.AxisLoop(cfg.plant.inertia[0], cfg.plant.viscous_friction, cfg.sensor, cfg.servo, cfg.dt, 2)
    L_gc = _measure_loop(cfg, m.crossover_hz)
    assert abs(L_gc) == pytest.approx(1.0, abs=1e-3)
    assert 180.0 + math.degrees(np.angle(L_gc)) == pytest.approx(m.phase_margin_deg, abs=0.05)
    L_pc = _measure_loop(cfg, m.phase_crossover_hz)
    assert -20 * math.log10(abs(L_pc)) == pytest.approx(m.gain_margin_db, abs=0.02)
    assert abs(np.angle(L_pc)) == pytest.approx(math.pi, abs=1e-3)
    assert L_pc == pytest.approx(loop.response(m.phase_crossover_hz), rel=1e-3)


def test_unstable_or_marginal_loop_is_refused_and_divergence_is_stopped():
    # the loop designed for a 100-Hz sensor, run with the 10-Hz prototype
    fast = scenario.from_mapping(_raw({"comagnetometer": {"bandwidth_hz": 100.0},
                                       "servo": {"loop_hz": "auto"}})).platform
    slow = platform.replace_sensor(fast, bandwidth_hz=10.0)
    with pytest.raises(platform.LoopStabilityError, match=r"closed loop unstable.*phase margin -\d+\.\d deg") as exc:
        platform.check_loop(slow, slow.dt)
    assert not exc.value.margins.stable
    with pytest.raises(scenario.ScenarioError, match=r"platform: platform servo loop refused .*phase margin"):
        scenario.from_mapping(_raw({"comagnetometer": {"bandwidth_hz": 10.0},
                                    "servo": {"loop_hz": fast.servo.loop_hz}}))
    scn = scenario.from_mapping(_raw({"comagnetometer": {"bandwidth_hz": 100.0}, "servo": {"loop_hz": 5.0}},
                                     motion={"roll_amp_deg": 3.0, "wave_period_s": 8.0}))
    scn.platform = slow
    with pytest.raises(platform.PlatformDivergence, match="platform loop diverged at t = "):
        batch.run_platform(scn, check=False)
    # the single-inertia PID of the nodes: 10 samples of delay at 200 Hz pass, 40 go unstable
    legacy = platform.PlatformConfig.legacy(servo.ServoGains(), simulator.ServoPlant(), 200.0)
    assert platform.check_loop(legacy, 10 / 200.0).phase_margin_deg == pytest.approx(38.4, abs=0.1)
    with pytest.raises(platform.LoopStabilityError, match="closed loop unstable"):
        platform.check_loop(legacy, 40 / 200.0)
    legacy_scn = scenario.from_mapping({"duration_h": 0.01, "imu_rate_hz": 200.0,
                                        "motion": {"roll_amp_deg": 2.0, "wave_period_s": 8.0}})
    for delay, grows in ((10, False), (40, True)):
        sim, ctl, pending, th = simulator.SensorSimulatorCore(legacy_scn), servo.ServoController(), [], []
        for _ in range(1600):
            s = sim.step(pending.pop(0) if len(pending) >= delay else None)
            pending.append(ctl.update(s.omega_ind, sim.dt))
            th.append(np.linalg.norm(ctl.theta))
        assert (max(th[-200:]) > 10 * max(th[:400])) == grows


def test_zero_base_motion_ideal_sensor_stays_space_stable():
    cfg = {"coulomb_friction_nm": 0.0, "viscous_friction_nms": 0.0,
           "comagnetometer": {"bandwidth_hz": "ideal"}, "servo": {"loop_hz": 10.0}, "settle_s": 0.0}
    raw = _raw(cfg, duration_h=0.05, errors={"gyro": {"bias_deg_h": [0.1, 0, 0.2]}})
    scn = scenario.from_mapping(raw)
    res = batch.run(scn)
    assert res.platform.isolation_max_arcsec == 0.0
    # the knowledge error is the configured drift and nothing else, up to the rounding of 180,000 per-sample
    # attitude updates of a constant 1e-11 rad increment (systematic: 1.5e-6 of the drift: 1e-9 rad here)
    drift = np.outer(res.platform.knowledge_t, scn.errors.paper_drift())
    assert np.max(np.abs(res.platform.knowledge_error - drift)) < 1e-9
    raw.pop("platform")
    ideal = batch.run(scenario.from_mapping(raw))
    assert np.max(np.abs(ideal.lat_err_nmi)) > 1e-6
    assert np.max(np.abs(res.lat_err_nmi - ideal.lat_err_nmi)) < TOLERANCE_NMI      # measured 7e-11
    assert np.max(np.abs(res.lon_err_nmi - ideal.lon_err_nmi)) < TOLERANCE_NMI


# ------------------------------------------------------------------------------------ stepper = batch

@pytest.mark.parametrize("mode", ["rate", "angle"])
def test_stepper_equals_batch_with_servo_on(mode):
    """Tolerance TOLERANCE_NMI: the batch engine splits each navigation step's specific-force integral evenly
    over its samples, the stepper integrates it per sample (only the mass-unbalance torque and the
    within-step rotation of f^p differ)."""
    comag = {"mode": mode, "bandwidth_hz": 50.0, "crosstalk_polar": 1e-3}
    comag.update({"rate_noise_deg_sqrt_h": 1e-3} if mode == "rate" else {"angle_noise_arcsec_sqrt_hz": 0.01})
    raw = _raw({"unbalance_kg_m": [1e-4, 0.0, 2e-4], "comagnetometer": comag,
                "servo": {"loop_hz": 4.0, "command_delay_samples": 2}, "settle_s": 0.0},
               motion={"speed_mps": 5.0, "course_deg": 30.0, "roll_amp_deg": 5.0, "pitch_amp_deg": 2.0,
                       "yaw_amp_deg": 1.0, "wave_period_s": 8.0,
                       "manoeuvres": [{"at_s": 5.0, "turn_deg": 20.0, "turn_rate_deg_s": 2.0}]},
               duration_h=0.004, imu_rate_hz=200.0, output_interval_s=0.1, seed=7,
               errors={"gyro": {"bias_deg_h": [0.01, -0.02, 0.01], "arw_deg_sqrt_h": 1e-4},
                       "accel": {"bias_ug": [300.0, -200.0, 100.0], "vrw_ug_sqrt_hz": 5.0}})
    scn = scenario.from_mapping(raw)
    ref = batch.run(scn)
    sim, nav = simulator.make_sensor_simulator(scn), simulator.NavComputerCore(scn)
    ctl = servo.PlatformController(scn.platform)
    th = []
    lat, lon, n_out = run_steppers(scn, sim, nav, lambda smp: ctl.update(smp.comag_signal), delay=2,
                                   on_sample=lambda smp: th.append(np.linalg.norm(smp.residual)))
    assert n_out == len(ref.t)
    assert np.max(np.abs(lat - ref.lat_err_nmi)) < TOLERANCE_NMI
    assert np.max(np.abs(lon - ref.lon_err_nmi)) < TOLERANCE_NMI
    assert np.max(np.abs(ref.lat_err_nmi)) > 1e-5                   # something to compare
    th = np.array(th) / units.ARCSEC
    assert ref.platform.isolation_max_arcsec == pytest.approx(th.max(), rel=1e-3)
    assert ref.platform.isolation_rms_arcsec == pytest.approx(np.sqrt(np.mean(th ** 2)), rel=1e-3)
    assert ref.platform.isolation_max_arcsec > 1.0


# ------------------------------------------------------------------------------------ saturation, sensor

def test_base_motion_beyond_the_range_saturates_and_stops_the_run():
    # a weak loop and heavy friction: the residual rate at the sensor exceeds +-5 deg/s
    raw = _raw({"coulomb_friction_nm": 0.5, "comagnetometer": {"bandwidth_hz": 10.0},
                "servo": {"loop_hz": 0.3}},
               motion={"roll_amp_deg": 25.0, "pitch_amp_deg": 10.0, "wave_period_s": 6.0}, imu_rate_hz=200.0)
    with pytest.raises(platform.PlatformDivergence, match=r"comagnetometer saturated \(rate mode, range \+-5 deg/s"):
        batch.run(scenario.from_mapping(raw))
    raw["platform"]["monitor"] = {"enabled": False}
    res = batch.run(scenario.from_mapping(raw))
    assert res.platform.saturated_samples > 0
    assert res.platform.max_signal == pytest.approx(5.0 * units.DEG)
    # the controller sees it too
    mon = platform.ControllerMonitor(scenario.from_mapping(_raw()).platform)
    mon.check([0.0, 0.01, 0.0], np.zeros(3), 1.0)
    with pytest.raises(platform.PlatformDivergence, match="saturated"):
        mon.check([0.0, 5.0 * units.DEG, 0.0], np.zeros(3), 1.0)


def test_comagnetometer_eq2_stable_form_bandwidth_and_range():
    s = comagnetometer.Comagnetometer(bandwidth_hz=10.0, zeta=0.7)
    num, den = s.transfer_function()
    assert np.all(np.roots(den).real < 0)
    printed = [1.0, -den[1], den[2]]                        # Eq. (2) as printed: s^2 - 2 zeta w_n s + w_n^2
    assert np.all(np.roots(printed).real > 0)
    w = 2 * math.pi * 10.0
    assert abs(num[0] / (-(w ** 2) + 1j * den[1] * w + den[2])) == pytest.approx(2 ** -0.5, rel=1e-9)
    _, a = s.discrete_tf(1e-3)
    assert np.all(np.abs(np.roots(a)) < 1)
    p = s.params(1e-3)
    x, y = np.zeros(6), np.zeros(3)
    for _ in range(2000):
        n_sat = comagnetometer.sensor_step(p, x, np.array([0.01, 6.0 * units.DEG, -7 * units.DEG]), np.zeros(3), y)
    assert y[0] == pytest.approx(0.01, rel=1e-9)
    assert n_sat == 2 and y[1] == 5 * units.DEG and y[2] == -5 * units.DEG
    k = comagnetometer.crosstalk_from_field(1.76e11, 1000.0, 1e-12)
    K = comagnetometer.Comagnetometer(crosstalk_polar=k).coupling_matrix()
    assert K[0, 1] == -k and K[1, 0] == k


# ------------------------------------------------------------------------------------ trajectory, schema

def test_manoeuvres_keep_truth_and_specific_force_consistent():
    raw = {"start": {"latitude_deg": 30.0, "longitude_deg": 10.0, "altitude_m": -50.0}, "duration_h": 0.1,
           "motion": {"speed_mps": 5.0, "course_deg": 0.0, "roll_amp_deg": 3.0, "roll_period_s": 9.0,
                      "manoeuvres": [{"at_s": 30.0, "turn_deg": 90.0, "turn_rate_deg_s": 1.5},
                                     {"at_s": 60.0, "speed_mps": 10.0, "accel_mps2": 0.1}]}}
    scn = scenario.from_mapping(raw)
    traj = scn.trajectory
    t = np.array([10.0, 45.0, 80.0, 200.0])
    _, v, a = traj.kinematics(t)
    h = 1e-3
    rp, vp, _ = traj.kinematics(t + h)
    rm, vm, _ = traj.kinematics(t - h)
    assert np.allclose((rp - rm) / (2 * h), v, atol=1e-5)
    assert np.allclose((vp - vm) / (2 * h), a, atol=1e-5)
    v_n = traj.v_n(np.array([200.0]))[0]
    assert v_n[1] == pytest.approx(10.0, rel=1e-3) and abs(v_n[0]) < 0.01     # east at the new speed
    assert traj.euler_nb(200.0)[2] == pytest.approx(math.pi / 2)
    # the specific-force integral across a breakpoint (the turn starts at 30 s)
    F = trajectory.integrated_specific_force_i(traj, np.array([29.95]), 0.1)[0]
    ts = 29.95 + (np.arange(20000) + 0.5) * 0.1 / 20000
    f_i = np.einsum("nji,nj->ni", earth.C_ie(ts), traj.specific_force_e(ts))
    assert np.allclose(F, f_i.sum(axis=0) * 0.1 / 20000, atol=1e-9)
    res = batch.run(scn)                         # zero errors: the navigation follows the manoeuvres exactly
    assert np.max(np.hypot(res.lat_err_nmi, res.lon_err_nmi)) < 1e-6


@pytest.mark.parametrize("patch, needle", [
    ({"platform": {"gimbals": 5}}, "platform.gimbals: must be 3 or 4"),
    ({"platform": {"comagnetometer": {"mode": "magic"}}}, "platform.comagnetometer.mode"),
    ({"platform": {"comagnetometer": {"bandwidth_hz": -1}}}, "platform.comagnetometer.bandwidth_hz: must be > 0"),
    ({"platform": {"servo": {"command_delay_samples": 0}}}, "platform.servo.command_delay_samples"),
    ({"platform": {"servo": {"loop_hz": 300.0}}}, "platform: platform servo loop refused"),
    ({"platform": {"frobnicate": 1}}, r"platform: unknown key\(s\) \['frobnicate'\]"),
    ({"platform": {"inertia_kg_m2": [0.1, 0.0, 0.1]}}, "platform.inertia_kg_m2: must be > 0"),
    ({"platform": {"monitor": {"enabled": "yes"}}}, "platform.monitor.enabled: expected true or false"),
    ({"motion": {"manoeuvres": [{"at_s": 0, "turn_deg": 90, "turn_rate_deg_s": 1.0},
                                {"at_s": 30, "turn_deg": 10, "turn_rate_deg_s": 1.0}]}},
     "motion.manoeuvres: turn at 30 s starts before the turn at 0 s ends"),
    ({"motion": {"manoeuvres": [{"at_s": 0, "turn": 90}]}}, r"motion.manoeuvres\[0\]: expected keys"),
    ({"motion": {"roll_period_s": 0}}, "motion.roll_period_s: must be > 0"),
])
def test_bad_platform_and_motion_keys_name_the_problem(patch, needle):
    raw = _raw()
    raw.update(patch)
    with pytest.raises(scenario.ScenarioError, match=needle):
        scenario.from_mapping(raw)
