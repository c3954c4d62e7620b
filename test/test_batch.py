"""Batch engine: zero-error accuracy, convergence, single errors against Eq. (14)."""

import numpy as np
import pytest

from space_stable_ins import reproduce
from space_stable_ins.core import analytic, batch, scenario, servo, simulator, units

CASES = list(reproduce.CASES)


def _scn(errors=None, hours=168.0, nav_rate=10.0, **kw):
    raw = {"start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": 0.0},
           "duration_h": hours, "nav_rate_hz": nav_rate, "output_interval_s": 60.0, "errors": errors}
    raw.update(kw)
    return scenario.from_mapping(raw)


def test_zero_error_168h_stays_on_truth():
    res = batch.run(_scn())
    radial = np.hypot(res.lat_err_nmi, res.lon_err_nmi)
    assert radial.max() < 1e-4
    assert np.max(np.abs(res.nav_llh[:, 2] - res.true_llh[:, 2])) < 0.01   # depth-damped altitude, m


def test_halving_the_navigation_step_converges():
    a = batch.run(reproduce.case_scenario("alpha_yz", hours=48.0, nav_rate=10.0))     # 2 days: two 24-h periods
    b = batch.run(reproduce.case_scenario("alpha_yz", hours=48.0, nav_rate=20.0))
    assert np.max(np.abs(a.lat_err_nmi - b.lat_err_nmi)) < 1e-6
    assert np.max(np.abs(a.lon_err_nmi - b.lon_err_nmi)) < 1e-6


TABLE2_SERIES = ("lat_err_nmi", "lon_err_nmi", "analytic_lat_nmi", "analytic_lon_nmi")


@pytest.fixture(scope="module", params=[False, True], ids=["undamped", "damped"])
def table2_runs(request, tmp_path_factory):
    """The Table-2 runs (13 cases of 168 h, 1-Hz navigation), computed once per session: the first xdist worker to need
    them computes and stores their error series beside the workers' temporary directories, the other
    waits for that file (a lock) and reads it; the run costs about 15 s of CPU."""
    import fcntl
    from types import SimpleNamespace

    from space_stable_ins.pytest_plugin import session_shared_dir
    shared = session_shared_dir(tmp_path_factory)       # this session's only: never an earlier one's file
    path = shared / f"table2_{'damped' if request.param else 'undamped'}.npz"
    with open(shared / f"{path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            # at 1 Hz: Eq. 14's agreement is that of 10 Hz (worst |sim - Eq.14| / tolerance 0.857 and 0.846,
            # undamped and damped, at both rates), at a seventh of the CPU
            _, results = reproduce.run_table2(horizontal_damping=request.param, nav_rate=1.0)
            np.savez(path.with_suffix(".tmp.npz"), **{f"{case}.{k}": getattr(res, k) for case, res in results.items()
                                                      for k in TABLE2_SERIES})
            path.with_suffix(".tmp.npz").rename(path)
    with np.load(path) as z:
        results = {case: SimpleNamespace(**{k: z[f"{case}.{k}"] for k in TABLE2_SERIES}) for case in CASES}
    return request.param, results


@pytest.mark.parametrize("case", CASES)
def test_single_error_follows_eq14(table2_runs, case):
    """Tolerance: Eq. (14) drops Schuler/Foucault terms and omega_ie^2/omega_s^2 (0.35 %) couplings.

    Undamped: |sim - Eq.14| <= 0.5 % of the peak + 0.004 nmile (the undamped
    Schuler oscillation of a 1-ug accelerometer step, R df/g = 0.0034 nmile).
    Damped (zeta = 0.1): the zero-velocity reference lags the 24-h error by
    ~2 zeta omega_ie / omega_s = 1.2 %: 2 % of the peak + 0.004 nmile.
    """
    damped, results = table2_runs
    res = results[case]
    rel = 0.02 if damped else 0.005
    for sim, ana in ((res.lat_err_nmi, res.analytic_lat_nmi), (res.lon_err_nmi, res.analytic_lon_nmi)):
        tol = rel * max(np.max(np.abs(res.analytic_lat_nmi)), np.max(np.abs(res.analytic_lon_nmi))) + 0.004
        assert np.max(np.abs(sim - ana)) < tol


def test_damping_removes_the_schuler_oscillation():
    und = batch.run(_scn({"accel": {"bias_ug": [0, 0, 10.0]}}, hours=24.0))
    dmp = batch.run(_scn({"accel": {"bias_ug": [0, 0, 10.0]}}, hours=24.0, damping={"horizontal": True}))
    late = und.t > 20 * units.HOUR
    def swing(r):
        return np.ptp(r.lat_err_nmi[late] - r.analytic_lat_nmi[late])
    assert swing(dmp) < 0.1 * swing(und)


def test_physical_input_model_ignores_scale_factor_and_misalignment():
    """On a truly space-stable platform the gyros sense no Earth rate: dS, M do nothing, eps still does."""
    cfg = {"input_model": "physical", "gyro": {"scale_factor_ppm": [0, 0, 10], "misalignment_arcsec": {"xz": 20}}}
    res = batch.run(_scn(cfg, hours=48.0))
    assert np.max(np.hypot(res.lat_err_nmi, res.lon_err_nmi)) < 1e-4
    paper = batch.run(_scn(dict(cfg, input_model="paper"), hours=48.0))
    assert np.max(np.abs(paper.lon_err_nmi)) > 0.1
    cfg["gyro"]["bias_deg_h"] = [0, 0, 1e-4]
    assert np.max(np.abs(batch.run(_scn(cfg, hours=48.0)).lon_err_nmi)) > 0.2


def test_eq14_is_eq12_with_eq13():
    t = np.linspace(0, 168 * units.HOUR, 1001)
    L = np.radians(40.0)
    m = scenario.from_mapping({"errors": {"gyro": {"bias_deg_h": [1e-4, 2e-4, 3e-4], "scale_factor_ppm": [0, 0, 1],
                                                   "misalignment_arcsec": {"xz": 2, "yz": 3}}}}).errors
    a = analytic.position_error(t, L, d_omega=m.paper_drift())
    b = analytic.divergent_error(t, L, eps=m.gyro.bias, alpha_xz=m.gyro.misalignment[0, 2],
                                 alpha_yz=m.gyro.misalignment[1, 2], dS_z=m.gyro.scale_factor[2])
    assert np.allclose(a, b, atol=1e-15)


def test_initial_attitude_error_follows_eq12():
    res = batch.run(_scn({"initial_attitude_arcsec": [2.0, 0.0, 2.0]}, hours=48.0,
                         damping={"horizontal": True}))
    late = res.t > 12 * units.HOUR      # after the Schuler transient decayed
    peak = np.max(np.abs(res.analytic_lat_nmi))
    assert peak > 0.01
    assert np.max(np.abs(res.lat_err_nmi - res.analytic_lat_nmi)[late]) < 0.03 * peak + 1e-3
    assert np.max(np.abs(res.lon_err_nmi - res.analytic_lon_nmi)[late]) < 0.03 * peak + 1e-3


def run_steppers(scn, sim, nav, command, delay, on_sample=None):
    """The node graph's per-sample loop in one process: simulator, the servo command ``command(sample)``
    applied ``delay`` samples later, nav computer.  Returns the latitude and east errors (nmile) at the
    navigation outputs and their count."""
    pending, outs = [], []
    for _ in range(sim.n_samples):
        smp = sim.step(pending.pop(0) if len(pending) >= delay else None)
        pending.append(command(smp))
        if on_sample is not None:
            on_sample(smp)
        out = nav.add_sample(smp.f_p, smp.omega_ind, sim.dt)
        if out:
            outs.append(out)
    lat, lon, *_ = batch.errors_vs_truth(np.array([o.t for o in outs]), np.array([o.r_e for o in outs]),
                                         scn.trajectory)
    return lat, lon, len(outs)


def test_steppers_equal_batch_engine():
    """The node graph's per-sample core (simulator + servo + nav computer) equals the batch engine."""
    scn = _scn({"gyro": {"bias_deg_h": [1e-3, 2e-3, 1e-3], "arw_deg_sqrt_h": 1e-3},
                "accel": {"bias_ug": [5, 5, 5], "vrw_ug_sqrt_hz": 10}},
               hours=0.02, nav_rate=10.0, imu_rate_hz=100.0, output_interval_s=0.1)
    ref = batch.run(scn)
    sim, nav, ctl = simulator.SensorSimulatorCore(scn), simulator.NavComputerCore(scn), servo.ServoController()
    lat, lon, n_out = run_steppers(scn, sim, nav, lambda smp: ctl.update(smp.omega_ind, sim.dt), delay=5)
    assert n_out == len(ref.t)
    assert np.max(np.abs(lat - ref.lat_err_nmi)) < 1e-6
    assert np.max(np.abs(lon - ref.lon_err_nmi)) < 1e-6


def test_output_interval_not_dividing_the_chunk_keeps_its_times():
    """Outputs every 7 s (600 s is no multiple of 7): each output is the run's state at its time stamp."""
    errors = {"gyro": {"bias_deg_h": [0.01, 0.01, 0.01]}}
    fine = batch.run(_scn(errors, hours=0.5, output_interval_s=0.1))
    coarse = batch.run(_scn(errors, hours=0.5, output_interval_s=7.0))
    assert len(coarse.t) == (1800 // 7)
    idx = np.rint(coarse.t / 0.1).astype(int) - 1
    np.testing.assert_allclose(fine.t[idx], coarse.t, rtol=0, atol=1e-9)
    assert np.array_equal(fine.lon_err_nmi[idx], coarse.lon_err_nmi)
    assert np.array_equal(fine.lat_err_nmi[idx], coarse.lat_err_nmi)


def test_eq8_attitude_equals_the_steppers():
    """BatchResult.nav_euler (Eq. 8 from the true stable-element attitude at the output times) equals the
    node graph's per-sample core: NavComputerCore.attitude with the simulator's gimbal angles."""
    scn = _scn({"initial_attitude_arcsec": [20.0, -30.0, 60.0],
                "gyro": {"bias_deg_h": [0.5, -0.3, 0.2], "arw_deg_sqrt_h": 1e-3}},
               hours=0.01, nav_rate=10.0, imu_rate_hz=100.0, output_interval_s=1.0,
               motion={"speed_mps": 5.0, "course_deg": 30.0, "roll_amp_deg": 3.0, "pitch_amp_deg": 1.0,
                       "yaw_amp_deg": 2.0, "wave_period_s": 8.0})
    ref = batch.run(scn)
    sim, nav = simulator.SensorSimulatorCore(scn), simulator.NavComputerCore(scn)
    att, truth = [], []
    for _ in range(sim.n_samples):
        smp = sim.step(ideal_servo=True)
        out = nav.add_sample(smp.f_p, smp.omega_ind, sim.dt)
        if out and abs(out.t / scn.output_interval - round(out.t / scn.output_interval)) < 1e-9:
            att.append(nav.attitude(out.t, smp.gimbal_angles))
            truth.append(sim.truth(out.t)[2])
    assert ref.nav_euler.shape == ref.true_euler.shape == (len(ref.t), 3) == (len(att), 3)
    np.testing.assert_allclose(ref.nav_euler, np.array(att), rtol=0, atol=1e-10)     # measured 2.6e-12 rad
    np.testing.assert_allclose(ref.true_euler, np.array(truth), rtol=0, atol=1e-15)
    # the drifting stable element makes the Eq. (8) attitude differ from the truth (the test means something)
    assert np.max(np.abs(ref.nav_euler - ref.true_euler)) > 1e-5
