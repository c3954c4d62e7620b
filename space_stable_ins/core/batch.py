"""Batch engine: a whole scenario through the same core the nodes use.

Per 600-s chunk: random errors at the IMU rate (noise.NoiseStream), summed to
navigation-step increments; true platform attitude and velocity increments
(sensors.platform_increments); the navigation computer (mechanization.propagate).
Only the position/velocity and the true stable-element attitude at the output
interval are kept (the attitude gives the Eq. (8) attitude the graph publishes).

Servo on (a scenario with ``platform:``, core/platform.py): per chunk a numba
kernel steps the four-gimbal platform, its comagnetometer read-out and the
servo controller sample by sample at the servo rate (= IMU rate) with the
command delay, turns the true stable element by drift + residual, and sums the
true velocity increments and the indicated rotation increments per navigation
step for the navigation computer, as ``simulator.PlatformSensorSimulatorCore``
with ``servo.PlatformController`` does.  Without ``platform:`` the servo is
ideal (the comagnetometers indicate no residual) and nothing of this runs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from . import analytic, comagnetometer, earth, mechanization, platform, sensors, servo, units
from .noise import CHUNK_S, NoiseStream
from .trajectory import hull_cache, hull_grid_step, hull_sample, hull_state, integrated_specific_force_i
from .transform import matmul3_into, rotvec_into, rotvec_to_matrix

if TYPE_CHECKING:
    from .scenario import Scenario
    from .trajectory import Trajectory

LON_CONVENTION = "east distance (R_N + h) cos(L) d_lambda"


@dataclass
class BatchResult:
    t: np.ndarray            # s, output times
    nav_llh: np.ndarray      # (n, 3) rad, rad, m
    true_llh: np.ndarray     # (n, 3)
    nav_v_n: np.ndarray      # (n, 3) m/s NED
    true_v_n: np.ndarray
    lat_err_nmi: np.ndarray
    lon_err_nmi: np.ndarray  # east-distance convention
    analytic_lat_nmi: np.ndarray
    analytic_lon_nmi: np.ndarray
    scenario: Scenario
    nav_euler: np.ndarray | None = None    # (n, 3) rad: Eq. (8) roll, pitch, heading of the navigation computer
    true_euler: np.ndarray | None = None   # (n, 3) rad: the vehicle's roll, pitch, heading
    platform: PlatformRunStats | None = None  # with the servo on

    def summary(self) -> dict[str, float]:
        """Max |error| figures and the '1 nmile per N hours' accuracy figure."""
        radial = np.hypot(self.lat_err_nmi, self.lon_err_nmi)
        hours = self.t / units.HOUR
        return {"duration_h": float(hours[-1]) if len(hours) else 0.0,
                "max_lat_nmi": float(np.max(np.abs(self.lat_err_nmi))),
                "max_lon_nmi": float(np.max(np.abs(self.lon_err_nmi))),
                "max_radial_nmi": float(np.max(radial)),
                "final_radial_nmi": float(radial[-1]),
                "hours_per_nmile": hours_per_nmile(hours, radial)}


def hours_per_nmile(hours: np.ndarray, radial_nmi: np.ndarray) -> float:
    """Accuracy in the paper's terms, "1 nmile per N hours": N = duration / max radial error."""
    worst = float(np.max(radial_nmi)) if len(radial_nmi) else 0.0
    return float(hours[-1] / worst) if worst > 0 else float("inf")


def nominal_C_pi(lam0: float) -> np.ndarray:
    """Computer's C_p^i: x_p in the initial meridian plane on the equator, z_p the polar axis."""
    c, s = np.cos(lam0), np.sin(lam0)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def position_errors_m(nav_llh: tuple | np.ndarray,
                      true_llh: tuple | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """North (latitude), east and altitude errors (m) of geodetic positions against the truth.

    ``nav_llh``, ``true_llh``: (L, lambda, h) in rad, rad, m (arrays or
    scalars, last axis not stacked).  North: (L - L_t)(R_M + h_t); east:
    (R_N + h_t) cos(L_t) d_lambda (``LON_CONVENTION``), d_lambda wrapped to
    (-pi, pi]; altitude: h - h_t.
    """
    L, lam, h = nav_llh
    Lt, lamt, ht = true_llh
    R_M, R_N = earth.radii(Lt)
    dlam = np.angle(np.exp(1j * (np.asarray(lam) - lamt)))
    return (L - Lt) * (R_M + ht), dlam * np.cos(Lt) * (R_N + ht), h - ht


def errors_vs_truth(t: np.ndarray, nav_r: np.ndarray,
                    traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Latitude and east position errors (nmile) of ECEF positions ``nav_r`` against the truth."""
    L, lam, h = earth.ecef_to_geodetic(nav_r)
    Lt, lamt, ht = traj.geodetic(t)
    north, east, _ = position_errors_m((L, lam, h), (Lt, lamt, ht))
    lat = units.to_nmile(north)
    lon = units.to_nmile(east)
    return lat, lon, np.stack([L, lam, h], -1), np.stack([Lt, lamt, ht], -1)


def analytic_prediction(scn: Scenario, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (12) with Eq. (13) for the scenario's constant errors, in nmile (lat, east)."""
    L = scn.trajectory.L0
    d_omega = sensors.drift_rate(scn.errors)
    dL, dE = analytic.position_error(t, L, psi0=scn.errors.psi0, d_omega=d_omega,
                                     d_f=scn.errors.accel.bias)
    return analytic.to_nmile(dL, dE, L, scn.trajectory.h0)


@dataclass
class NavChunk:
    """One 600-s chunk of navigation steps, with what every engine needs for it."""

    index: int
    count: int               # chunks in the run
    k0: int                  # first navigation step (0-based, of the run)
    steps: int
    t0: float                # s, start of the chunk
    F_i: np.ndarray          # (steps, 3) integrated specific force per step, i-frame
    h_ref: np.ndarray        # (steps,) altitude reference of the vertical damping
    v_ref: np.ndarray        # (steps, 3) e-frame velocity reference of the horizontal damping (zeros without)

    @property
    def progress(self) -> float:
        return (self.index + 1) / self.count


def steps_per_chunk(scn: Scenario) -> int:
    return round(CHUNK_S * scn.nav_rate)


def chunk_count(scn: Scenario) -> int:
    return -(-scn.n_nav // steps_per_chunk(scn))


def nav_chunks(scn: Scenario) -> Iterator[NavChunk]:
    """The run's navigation steps in 600-s chunks (the grid of the noise streams), truth per chunk."""
    traj = scn.trajectory
    T = 1.0 / scn.nav_rate
    per, count = steps_per_chunk(scn), chunk_count(scn)
    for c in range(count):
        k0 = c * per
        steps = min(per, scn.n_nav - k0)
        t0 = k0 * T
        t_start = t0 + np.arange(steps) * T
        v_ref = traj.kinematics(t_start + T)[1].reshape(steps, 3) if scn.damping.horizontal \
            else np.zeros((steps, 3))
        yield NavChunk(c, count, k0, steps, t0, integrated_specific_force_i(traj, t_start, T),
                       np.full(steps, traj.h0), v_ref)


def initial_state(scn: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C_p^i of the navigation computer (nominal), of the true stable element (psi0 off
    it), and the navigation state (Eq. 5) at t = 0."""
    traj = scn.trajectory
    C_comp = nominal_C_pi(traj.lam0)
    C_true = C_comp @ rotvec_to_matrix(np.asarray(scn.errors.psi0, float))
    r0, v0, _ = traj.kinematics(np.zeros(1))
    return C_comp, C_true, mechanization.initial_state(r0[0], v0[0], C_comp)


def run(scn: Scenario, progress: Callable[[float], None] | None = None,
        extra_gyro_noise: Callable[[int, int], np.ndarray] | None = None) -> BatchResult:
    """Run scenario ``scn``; ``progress(fraction)`` is called once per chunk.

    ``extra_gyro_noise(chunk, n_samples)`` may return (n_samples, 3) rad/s of
    additional drift samples: a scenario's raw-data replay (``replay:``, Sect. 5.2) is
    ``bags.replay.scenario_noise(scn)`` (the core reads no files).
    """
    if scn.n_nav < scn.nav_per_output:
        from .scenario import ScenarioError
        raise ScenarioError(f"duration_h ({scn.duration / units.HOUR:g} h = {scn.duration:g} s) is shorter than "
                            f"output_interval_s ({scn.output_interval:g} s): the batch run would have no output")
    if scn.platform is not None:
        return run_platform(scn, progress, extra_gyro_noise)
    err = scn.errors
    T = 1.0 / scn.nav_rate
    dt = 1.0 / scn.imu_rate
    m = scn.samples_per_nav
    n_nav = scn.n_nav
    out_every = scn.nav_per_output
    params = scn.damping.params(T)
    stream = NoiseStream(err, scn.imu_rate, scn.seed)
    C_comp, C_true, x = initial_state(scn)
    D = sensors.drift_rate(err)
    n_out_total = n_nav // out_every
    out_r = np.empty((n_out_total + 1, 3))
    out_v = np.empty((n_out_total + 1, 3))
    out_C = np.empty((n_out_total + 1, 3, 3))        # true C_p^i at the output times
    written = 0
    n_chunks = chunk_count(scn)
    # white noise is the bulk of the work: two worker threads draw chunks ahead
    pool = ThreadPoolExecutor(max_workers=2) if stream.has_white else None
    white = [pool.submit(stream.white_sums, c, m) for c in range(min(3, n_chunks))] if pool else None
    try:
        for ch in nav_chunks(scn):
            steps = ch.steps
            dtheta = np.broadcast_to(D * T, (steps, 3)).copy()
            noise_sum = _noise_sums(stream, white, pool, ch.index, n_chunks, steps, m, extra_gyro_noise)
            noise_sum *= dt
            dtheta += noise_sum[:, :3]
            dv_true = np.empty((steps, 3))
            sensors.platform_increments_sampled(C_true, dtheta, ch.F_i, dv_true, ch.k0, out_every,
                                                out_C[written:])
            dv_meas = sensors.measured_dv(err, dv_true, T, noise_sum[:, 3:])
            dth_ind = np.zeros((steps, 3))            # ideal servo: comagnetometers indicate no residual
            written += mechanization.propagate(x, dv_meas, dth_ind, ch.t0, ch.h_ref, ch.v_ref, params, out_every,
                                               out_r[written:], out_v[written:], ch.k0)
            if progress is not None:
                progress(ch.progress)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    t = (np.arange(written) + 1) * out_every * T
    return _result(scn, t, out_r[:written], out_v[:written], out_C[:written], C_comp)


def _noise_sums(stream, white, pool, c, n_chunks, steps, m, extra_gyro_noise):
    """Random errors of chunk ``c`` summed per navigation step of m samples, (steps, 6)."""
    sums = np.zeros((steps, 6))
    if white is not None:
        sums += white.pop(0).result()[:steps] * stream.white
        if c + len(white) + 1 < n_chunks:        # keep three chunks in flight
            white.append(pool.submit(stream.white_sums, c + len(white) + 1, m))
    slow = stream.next_slow(m)
    if slow is not None:
        sums += slow[:steps]
    if extra_gyro_noise is not None:
        sums[:, :3] += extra_gyro_noise(c, stream.n_chunk)[: steps * m].reshape(steps, m, 3).sum(axis=1)
    return sums


def eq8_attitude(t: np.ndarray, nav_llh: np.ndarray, C_pi_comp: np.ndarray, C_pi_true: np.ndarray,
                 traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (8) roll, pitch, heading (rad, (n, 3)) the navigation computer outputs, and the truth.

    C_b^n = C_e^n(nav position) C_i^e(t) C_p^i(computer) C_b^p, with the gimbal angles
    C_b^p = C_i^p(true stable element) C_b^i(hull): the pick-offs measure the hull against
    the real (drifted) stable element, the computer uses its own C_p^i (the batch engine's
    ideal servo: constant).  Euler angles as the graph's mechanization node (scipy ZYX).
    """
    L, lam, _ = traj.geodetic(t)
    C_ie = earth.C_ie(t)
    C_bi = np.swapaxes(C_ie, -1, -2) @ np.swapaxes(earth.C_en(L, lam), -1, -2) @ traj.C_bn(t)
    C_bp = np.swapaxes(C_pi_true, -1, -2) @ C_bi
    C_bn = earth.C_en(nav_llh[:, 0], nav_llh[:, 1]) @ C_ie @ C_pi_comp @ C_bp
    nav = Rotation.from_matrix(C_bn).as_euler("ZYX")[:, ::-1] if len(t) else np.zeros((0, 3))
    return nav, traj.euler_nb(t).reshape(-1, 3)


def _result(scn, t, nav_r, nav_v, C_pi_true=None, C_pi_comp=None):
    traj = scn.trajectory
    lat, lon, nav_llh, true_llh = errors_vs_truth(t, nav_r, traj)
    nav_v_n = np.einsum("...ij,...j->...i", earth.C_en(nav_llh[:, 0], nav_llh[:, 1]), nav_v)
    a_lat, a_lon = analytic_prediction(scn, t)
    # the servo-on path keeps no per-output attitudes: no Eq. (8) attitude in its result
    nav_euler, true_euler = eq8_attitude(t, nav_llh, C_pi_comp, C_pi_true, traj) if C_pi_true is not None \
        else (None, None)
    return BatchResult(t=t, nav_llh=nav_llh, true_llh=true_llh, nav_v_n=nav_v_n,
                       true_v_n=traj.v_n(t).reshape(-1, 3), lat_err_nmi=lat, lon_err_nmi=lon,
                       analytic_lat_nmi=a_lat, analytic_lon_nmi=a_lon, scenario=scn,
                       nav_euler=nav_euler, true_euler=true_euler)


# ---------------------------------------------------------------------------------------------
# servo on: the four-gimbal platform at the servo rate

# stats layout of _platform_chunk
ST_N, ST_SUM2, ST_MAX, ST_MAXW, ST_MAXY, ST_NSAT, ST_NTSAT, ST_MINLOCK, ST_MAXTAU, ST_STOP, ST_MAXGR = range(11)
ST_SIZE = 11


@dataclass
class PlatformRunStats:
    """What the platform did in a batch run with the servo on (SI unless the name says otherwise)."""

    margins: object                  # servo.LoopMargins at the run's command delay
    isolation_rms_arcsec: float      # |theta_res| of the stable element, after settle_s
    isolation_max_arcsec: float
    max_residual_rate: float         # rad/s
    max_signal: float                # largest |comagnetometer output| (rad/s or rad)
    saturated_samples: int
    torquer_saturated_samples: int
    min_lock_metric: float
    max_gimbal_rate: float           # rad/s, inner/middle/SE bearings
    knowledge_t: np.ndarray          # s, middles of the knowledge_every_s averaging intervals
    knowledge_error: np.ndarray      # (n, 3) rad: small rotation C_nav -> C_true (p-frame), configured
                                     # instrument drift included

    @property
    def drift_deg_h(self) -> float:
        """|least-squares slope| of the attitude knowledge error (deg/h): the platform's effective drift."""
        return knowledge_drift_deg_h(self.knowledge_t, self.knowledge_error)


def knowledge_drift_deg_h(t: np.ndarray, err: np.ndarray) -> float:
    if len(t) < 2:
        return float("nan")
    A = np.column_stack([t, np.ones_like(t)])
    slope = np.linalg.lstsq(A, err, rcond=None)[0][0]
    return float(np.linalg.norm(slope) / units.DEG_PER_HOUR)


@njit(cache=True, nogil=True)
def _platform_chunk(k0, n, m, dt, hh, hc, hp, seg, ps, pp, cs, cp, ring, C_pi, noise, readout, F_step,
                    drift_const, K_phys, lim, settle_k, stats, dv_out, dth_out, C_ind, rec_every, kn_acc, kn_out):
    """Samples k0 .. k0 + n - 1 of the platform loop; returns a platform STATUS_* code (0: all fine).

    ``C_ind``: the navigation computer's C_p^i, composed per navigation step from
    the indicated increments as mechanization.propagate does; the knowledge
    error (vee of the skew part of C_ind^T C_pi, rad) at every navigation step is
    summed in ``kn_acc`` and its mean over each ``rec_every`` steps appended to
    ``kn_out`` (a box average: sea-state oscillations do not alias into it)."""
    d = ring.shape[0]
    C_bi = np.empty((3, 3))
    w_b = np.empty(3)
    hw = np.empty((3, 3, 3))
    wm = np.empty((4, 3, 3))
    wv = np.empty((8, 3))
    tau = np.empty(3)
    f_p = np.empty(3)
    y = np.empty(3)
    R = np.empty((3, 3))
    C_mid = np.empty((3, 3))
    tmp = np.empty((3, 3))
    inv = 1.0 / (m * dt)
    n_rec = 0
    for j in range(n):
        k = k0 + j
        st = j // m
        hull_sample(k, dt, hh, hp, seg, hc, C_bi, w_b, hw)
        slot = k % d
        for i in range(3):
            tau[i] = ring[slot, i]
            f_p[i] = (C_pi[0, i] * F_step[st, 0] + C_pi[1, i] * F_step[st, 1] + C_pi[2, i] * F_step[st, 2]) * inv
        platform.plant_step(ps, pp, C_pi, C_bi, w_b, tau, f_p, readout[j], dt, wm, wv)
        # true rotation of the stable element: drift + residual
        dx = (drift_const[0] + K_phys[0, 0] * ps[0] + K_phys[0, 1] * ps[1] + K_phys[0, 2] * ps[2]
              + noise[j, 0] + ps[0]) * dt
        dy = (drift_const[1] + K_phys[1, 0] * ps[0] + K_phys[1, 1] * ps[1] + K_phys[1, 2] * ps[2]
              + noise[j, 1] + ps[1]) * dt
        dz = (drift_const[2] + K_phys[2, 0] * ps[0] + K_phys[2, 1] * ps[1] + K_phys[2, 2] * ps[2]
              + noise[j, 2] + ps[2]) * dt
        rotvec_into(0.5 * dx, 0.5 * dy, 0.5 * dz, R)
        matmul3_into(C_pi, R, C_mid)
        for i in range(3):
            dv_out[st, i] += (C_mid[0, i] * F_step[st, 0] + C_mid[1, i] * F_step[st, 1]
                              + C_mid[2, i] * F_step[st, 2]) / m
            dth_out[st, i] += ps[32 + i] * dt
            y[i] = ps[14 + i]
        rotvec_into(dx, dy, dz, R)
        matmul3_into(C_pi, R, tmp)
        C_pi[:, :] = tmp
        servo.controller_step(cs, cp, y, tau)
        for i in range(3):
            ring[slot, i] = tau[i]
        # statistics
        if k >= settle_k:
            th2 = ps[3] * ps[3] + ps[4] * ps[4] + ps[5] * ps[5]
            stats[ST_N] += 1.0
            stats[ST_SUM2] += th2
            stats[ST_MAX] = max(stats[ST_MAX], np.sqrt(th2))
        stats[ST_MAXW] = max(stats[ST_MAXW], np.sqrt(ps[0] * ps[0] + ps[1] * ps[1] + ps[2] * ps[2]))
        stats[ST_MAXY] = max(stats[ST_MAXY], abs(y[0]), abs(y[1]), abs(y[2]))
        stats[ST_NSAT] += ps[28] > 0
        stats[ST_NTSAT] += ps[29] > 0
        stats[ST_MINLOCK] = min(stats[ST_MINLOCK], ps[26])
        stats[ST_MAXTAU] = max(stats[ST_MAXTAU], np.sqrt(tau[0] * tau[0] + tau[1] * tau[1] + tau[2] * tau[2]))
        stats[ST_MAXGR] = max(stats[ST_MAXGR], abs(ps[20]), abs(ps[21]), abs(ps[22]))
        if (j + 1) % m == 0:
            rotvec_into(dth_out[st, 0], dth_out[st, 1], dth_out[st, 2], R)
            matmul3_into(C_ind, R, tmp)
            C_ind[:, :] = tmp
            for i in range(3):
                for j2 in range(3):
                    tmp[i, j2] = C_ind[0, i] * C_pi[0, j2] + C_ind[1, i] * C_pi[1, j2] + C_ind[2, i] * C_pi[2, j2]
            kn_acc[0] += 0.5 * (tmp[2, 1] - tmp[1, 2])
            kn_acc[1] += 0.5 * (tmp[0, 2] - tmp[2, 0])
            kn_acc[2] += 0.5 * (tmp[1, 0] - tmp[0, 1])
            if ((k + 1) // m) % rec_every == 0:
                for i in range(3):
                    kn_out[n_rec, i] = kn_acc[i] / rec_every
                    kn_acc[i] = 0.0
                n_rec += 1
        code = platform.status_code(ps, lim, cs[0:3])
        if code != 0:
            stats[ST_STOP] = k
            return code
    return 0


def run_platform(scn: Scenario, progress: Callable[[float], None] | None = None,
                 extra_gyro_noise: Callable[[int, int], np.ndarray] | None = None, check: bool = True,
                 knowledge_every_s: float = 10.0) -> BatchResult:
    """:func:`run` with the servo on (``scn.platform``); raises platform.LoopStabilityError for a loop
    that is unstable or without margin (``check``), platform.PlatformDivergence when it diverges.

    The attitude knowledge error (navigation computer vs true stable element), averaged over every
    ``knowledge_every_s`` (a whole number of navigation steps), is in ``result.platform``."""
    cfg = scn.platform
    if cfg is None:
        raise ValueError("run_platform: the scenario has no platform: section")
    traj, err = scn.trajectory, scn.errors
    T = 1.0 / scn.nav_rate
    dt = 1.0 / scn.imu_rate
    if abs(cfg.sample_rate_hz - scn.imu_rate) > 1e-9:
        raise platform.PlatformError(f"platform sample rate {cfg.sample_rate_hz:g} Hz is not the IMU rate "
                                     f"{scn.imu_rate:g} Hz")
    delay = cfg.command_delay_samples
    margins = platform.check_loop(cfg, delay * dt) if check else platform.loop_margins(cfg)
    m = scn.samples_per_nav
    n_nav = scn.n_nav
    out_every = scn.nav_per_output
    params = scn.damping.params(T)
    stream = NoiseStream(err, scn.imu_rate, scn.seed)
    readout = comagnetometer.ReadoutNoise(cfg.sensor.noise_std(dt), stream.n_chunk, scn.seed)
    C_comp, C_true, x = initial_state(scn)
    physical = err.input_model != "paper"
    drift_const = err.gyro.bias.copy() if physical else sensors.drift_rate(err)
    K_phys = err.gyro.dS_plus_M.copy() if physical else np.zeros((3, 3))
    hp, seg = traj.hull_params(), traj.segments
    hh, hc = hull_grid_step(scn.imu_rate), hull_cache()
    C_bi0, w0 = np.empty((3, 3)), np.empty(3)
    hull_state(0.0, hp, seg, C_bi0, w0, np.empty((3, 3, 3)))
    ps = platform.initial_state(cfg, C_true.T @ C_bi0)
    pp = platform.plant_params(cfg)
    cs = np.zeros(servo.CS_SIZE)
    cp = servo.controller_params(cfg.servo, cfg.sensor.mode_code, cfg.plant.inertia, dt)
    lim = platform.monitor_limits(cfg)
    ring = np.zeros((delay, 3))
    stats = np.zeros(ST_SIZE)
    stats[ST_MINLOCK] = np.inf
    stats[ST_STOP] = -1
    settle_k = round(cfg.settle_s * scn.imu_rate)
    n_out_total = n_nav // out_every
    out_r = np.empty((n_out_total + 1, 3))
    out_v = np.empty((n_out_total + 1, 3))
    written = 0
    rec = max(1, round(knowledge_every_s * scn.nav_rate))
    C_ind = C_comp.copy()
    kn_acc = np.zeros(3)
    k_t, k_err = [], []
    for ch in nav_chunks(scn):
        c, k0, steps = ch.index, ch.k0, ch.steps
        rows = stream.next_chunk() if stream.enabled else np.zeros((stream.n_chunk, 6))
        if extra_gyro_noise is not None:
            rows[:, :3] += extra_gyro_noise(c, stream.n_chunk)
        n = steps * m
        dv_true = np.zeros((steps, 3))
        dth_ind = np.zeros((steps, 3))
        kn = np.zeros((steps // rec + 1, 3))
        code = _platform_chunk(k0 * m, n, m, dt, hh, hc, hp, seg, ps, pp, cs, cp, ring, C_true, rows, readout.chunk(c),
                               ch.F_i, drift_const, K_phys, lim, settle_k, stats, dv_true, dth_ind, C_ind, rec, kn_acc,
                               kn)
        if code:
            t_stop = (stats[ST_STOP] + 1) * dt
            raise platform.PlatformDivergence(platform.divergence_message(code, t_stop, ps, cfg, cs[0:3]),
                                              code, t_stop)
        noise_acc = rows[:n, 3:].reshape(steps, m, 3).sum(axis=1) * dt
        dv_meas = sensors.measured_dv(err, dv_true, T, noise_acc)
        written += mechanization.propagate(x, dv_meas, dth_ind, ch.t0, ch.h_ref, ch.v_ref, params, out_every,
                                           out_r[written:], out_v[written:], k0)
        first = -(-(k0 + 1) // rec) * rec           # first recorded step (1-based) in this chunk
        rec_steps = np.arange(first, k0 + steps + 1, rec)
        k_t.append((rec_steps - 0.5 * (rec - 1)) * T)       # middle of the averaging interval
        k_err.append(kn[:len(rec_steps)])
        if progress is not None:
            progress(ch.progress)
    t = (np.arange(written) + 1) * out_every * T
    res = _result(scn, t, out_r[:written], out_v[:written])
    nst = max(stats[ST_N], 1.0)
    res.platform = PlatformRunStats(
        margins=margins, isolation_rms_arcsec=float(np.sqrt(stats[ST_SUM2] / nst) / units.ARCSEC),
        isolation_max_arcsec=float(stats[ST_MAX] / units.ARCSEC), max_residual_rate=float(stats[ST_MAXW]),
        max_signal=float(stats[ST_MAXY]), saturated_samples=int(stats[ST_NSAT]),
        torquer_saturated_samples=int(stats[ST_NTSAT]), min_lock_metric=float(stats[ST_MINLOCK]),
        max_gimbal_rate=float(stats[ST_MAXGR]), knowledge_t=np.concatenate(k_t),
        knowledge_error=np.concatenate(k_err).reshape(-1, 3))
    return res
