"""Sample-by-sample steppers for the node graph, on the batch engine's core.

* :class:`SensorSimulatorCore`: vehicle truth, the stable element and its
  servo plant, and the instruments, one IMU sample per call;
* :class:`NavComputerCore`: accumulates IMU samples into navigation-step
  increments and runs :func:`mechanization.propagate` once per step, exactly
  as :func:`batch.run` does.

* :class:`PlatformSensorSimulatorCore`: the same with the four-gimbal
  platform (``scenario.platform``, core/platform.py): hull motion through
  the gimbals, Eq. (2) comagnetometer read-out, the loop closed by the caller
  (``servo.PlatformController``), exactly as ``batch.run`` runs it with the
  servo on; :func:`make_sensor_simulator` picks the class for a scenario.

Servo plant of :class:`SensorSimulatorCore` (the default, single inertia):
each stable-element axis is a rigid inertia J driven by its torque motor and
by viscous bearing friction c_f against the hull, which turns in inertial
space at omega_ib^p (Earth rate plus sea-state motion):
    J d(omega_res)/dt = tau_cmd + c_f (omega_ib^p - omega_res)
omega_res is the rotation of the stable element off its gyro reference; the
comagnetometers indicate exactly omega_res (errors.py), the gimbal
controller nulls it.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from . import comagnetometer, earth, mechanization, platform, sensors
from .batch import nominal_C_pi
from .noise import NoiseStream
from .trajectory import hull_cache, hull_grid_step, hull_sample, hull_state, integrated_specific_force_i
from .transform import rotvec_to_matrix

if TYPE_CHECKING:
    from .scenario import Scenario


@dataclass
class ServoPlant:
    inertia: float = 0.05        # kg m^2 per axis
    friction: float = 1e-3       # N m s / rad


@dataclass
class Sample:
    """One IMU sample: interval [t_end - dt, t_end]."""
    index: int
    t_end: float
    f_p: np.ndarray              # m/s^2, interval-mean specific force (measured)
    omega_ind: np.ndarray        # rad/s, comagnetometer indicated rate
    gimbal_angles: np.ndarray | None  # rad, ZYX Euler angles of C_b^p: (x inner, y middle, z stable-element axis)
    # four-gimbal platform only (PlatformSensorSimulatorCore), else None:
    comag_signal: np.ndarray | None = None   # comagnetometer output: rad/s (rate mode) or rad (angle mode)
    pickoffs: np.ndarray | None = None       # rad, gimbal angles at t_end: inner, middle, stable element, outer
    gimbal_rates: np.ndarray | None = None   # rad/s, bearing rates: inner, middle, stable element, outer
    residual: np.ndarray | None = None       # rad, true theta_res of the stable element off its reference
    lock_metric: float | None = None   # |cos inner|: 1 orthogonal, 0 gimbal lock
    saturated: bool | None = None      # comagnetometer at its range this sample


BLOCK = 200     # samples of truth prepared at once


def euler_zyx(C: np.ndarray) -> np.ndarray:
    """Angles [about x, about y, about z] of C = R_z(c) R_y(b) R_x(a) (the ZYX sequence)."""
    return np.array([np.arctan2(C[2, 1], C[2, 2]), -np.arcsin(np.clip(C[2, 0], -1.0, 1.0)),
                     np.arctan2(C[1, 0], C[0, 0])])


def gimbal_angles(C_bp: np.ndarray) -> np.ndarray:
    """Gimbal pick-off angles of C_b^p: [x inner gimbal, y middle gimbal, z stable-element axis]."""
    return euler_zyx(C_bp)


def C_bp_from_angles(angles: np.ndarray) -> np.ndarray:
    """Inverse of :func:`gimbal_angles`."""
    a = np.asarray(angles, float)
    return Rotation.from_euler("ZYX", a[..., ::-1]).as_matrix()


class SensorSimulatorCore:
    """Truth and instruments, stepped one IMU sample at a time."""

    def __init__(self, scn: Scenario, plant: ServoPlant | None = None,
                 extra_gyro_noise: Callable[[int, int], np.ndarray] | None = None) -> None:
        self.scn = scn
        self.plant = plant or ServoPlant()
        self.dt = 1.0 / scn.imu_rate
        self.index = 0
        self._noise = NoiseStream(scn.errors, scn.imu_rate, scn.seed)
        self._extra = extra_gyro_noise
        self._chunk = None
        self._chunk_no = -1
        self._pool = self._ahead = self._ahead_no = None
        C_comp = nominal_C_pi(scn.trajectory.lam0)
        self.C_pi = C_comp @ rotvec_to_matrix(np.asarray(scn.errors.psi0, float))
        self.omega_res = np.zeros(3)
        # Eq. (13) is constant for the paper's input model: computed once, not per sample
        self._paper_drift = sensors.drift_rate(scn.errors) if scn.errors.input_model == "paper" else None
        self._F = np.empty((1, 3))
        self._dv = np.empty((1, 3))
        self._block: tuple | None = None

    @property
    def n_samples(self) -> int:
        return round(self.scn.duration * self.scn.imu_rate)

    def _noise_row(self, k):
        chunk_no, row = divmod(k, self._noise.n_chunk)
        if chunk_no != self._chunk_no:
            rows = self._noise.next_chunk(self._white_ahead(chunk_no)) if self._noise.enabled \
                else np.zeros((self._noise.n_chunk, 6))
            if self._extra is not None:
                rows[:, :3] += self._extra(chunk_no, self._noise.n_chunk)
            self._chunk, self._chunk_no = rows, chunk_no
        return self._chunk[row]

    def _white_ahead(self, chunk_no):
        """This chunk's white normals, drawn in a thread while the previous chunk was served (so a
        realtime simulator is not late at chunk boundaries); the next chunk's draw starts now."""
        if not self._noise.has_white:
            return None
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="noise")
        ahead = self._ahead.result() if self._ahead is not None and self._ahead_no == chunk_no else None
        self._ahead_no = chunk_no + 1
        self._ahead = self._pool.submit(self._noise.white_normals, chunk_no + 1)
        return ahead

    def hull_C_bi(self, t: np.ndarray) -> np.ndarray:
        """Hull attitude in inertial space C_b^i = C_e^i C_n^e C_b^n at times t, (n, 3, 3)."""
        traj = self.scn.trajectory
        t = np.atleast_1d(np.asarray(t, float))
        L, lam, _ = traj.geodetic(t)
        C_ne = np.swapaxes(earth.C_en(L, lam), -1, -2)
        C_ei = np.swapaxes(earth.C_ie(t), -1, -2)
        return C_ei @ C_ne @ traj.C_bn(t)

    def _prepare_block(self, k0: int) -> tuple:
        """Vectorised truth for the next BLOCK samples: F_i, hull attitude and hull rate."""
        t0 = (k0 + np.arange(BLOCK)) * self.dt
        F = integrated_specific_force_i(self.scn.trajectory, t0, self.dt)
        H_end = self.hull_C_bi(t0 + self.dt)
        h = 1e-3
        tm = t0 + 0.5 * self.dt
        dR = self.hull_C_bi(tm + h) @ np.swapaxes(self.hull_C_bi(tm - h), -1, -2)
        w_ib_i = Rotation.from_matrix(dR).as_rotvec() / (2 * h)     # hull rate, i-frame
        self._block = (k0, F, H_end, w_ib_i)
        return self._block

    def step(self, torque_cmd: np.ndarray | None = None, extra_drift: np.ndarray | None = None,
             ideal_servo: bool = False) -> Sample:
        """Advance one sample.

        ``torque_cmd`` (N m, p-frame) comes from the gimbal controller;
        ``ideal_servo``: the stable element is held on its gyro reference
        exactly (omega_res = 0, as in the batch engine) and ``torque_cmd`` is
        ignored.  ``extra_drift`` (rad/s, p-frame) is an additional random
        drift sample (raw-data replay), added like the configured noise.
        """
        k = self.index
        block = self._block
        if block is None or k - block[0] >= BLOCK:
            block = self._prepare_block(k)
        k0, F, H_end, w_ib_i = block
        j = k - k0
        err = self.scn.errors
        noise = self._noise_row(k)
        tau = np.zeros(3) if torque_cmd is None else np.asarray(torque_cmd, float)
        if ideal_servo:
            self.omega_res = np.zeros(3)
        else:       # servo plant: semi-implicit Euler on the residual rate
            w_ib = self.C_pi.T @ w_ib_i[j]
            J, c_f = self.plant.inertia, self.plant.friction
            self.omega_res = (self.omega_res * J + self.dt * (tau + c_f * w_ib)) / (J + c_f * self.dt)
        drift = (self._paper_drift if self._paper_drift is not None
                 else sensors.drift_rate(err, self.omega_res)) + noise[:3]
        if extra_drift is not None:
            drift = drift + np.asarray(extra_drift, float)
        dtheta = ((drift + self.omega_res) * self.dt)[None, :]
        self._F[0] = F[j]
        sensors.platform_increments(self.C_pi, dtheta, self._F, self._dv)
        dv = sensors.measured_dv(err, self._dv[0], self.dt, noise[3:] * self.dt)
        self.index += 1
        return Sample(index=k, t_end=self.index * self.dt, f_p=dv / self.dt,
                      omega_ind=self.omega_res.copy(), gimbal_angles=euler_zyx(self.C_pi.T @ H_end[j]))

    def truth(self, t: float) -> tuple[tuple[float, float, float], np.ndarray, np.ndarray]:
        """True (L, lambda, h), v^n and roll/pitch/heading at time t."""
        traj = self.scn.trajectory
        L, lam, h = traj.geodetic(t)
        return (float(L), float(lam), float(h)), traj.v_n(np.array([t]))[0], traj.euler_nb(t)


class PlatformSensorSimulatorCore(SensorSimulatorCore):
    """Truth and instruments with the four-gimbal platform plant, stepped one IMU sample at a time.

    ``step(torque_cmd, extra_drift)``: ``torque_cmd`` (N m, p-frame) is the
    command of ``servo.PlatformController`` computed from sample k - delay (None:
    zero); raises ``platform.PlatformDivergence`` when the plant's monitor trips.
    Per sample k (interval [k dt, (k+1) dt]): hull attitude and rate at
    mid-sample (trajectory.hull_sample), ``platform.plant_step``, the stable
    element turned by drift + residual, increments as ``SensorSimulatorCore``.
    ``batch.run`` with the servo on runs the same sequence (its only
    difference: the specific force of a sample is the navigation step's
    integral split evenly over its samples).
    """

    def __init__(self, scn: Scenario, extra_gyro_noise: Callable[[int, int], np.ndarray] | None = None) -> None:
        super().__init__(scn, plant=None, extra_gyro_noise=extra_gyro_noise)
        if scn.platform is None:
            raise ValueError("scenario has no platform: section (use SensorSimulatorCore)")
        self.config = scn.platform
        traj = scn.trajectory
        self._hp, self._seg = traj.hull_params(), traj.segments
        self._C_bi = np.empty((3, 3))
        self._w_b = np.empty(3)
        self._hw = np.empty((3, 3, 3))
        self._hh, self._hc = hull_grid_step(scn.imu_rate), hull_cache()
        hull_state(0.0, self._hp, self._seg, self._C_bi, self._w_b, self._hw)
        self.platform = platform.PlatformPlant(self.config, self.C_pi.T @ self._C_bi)
        self._readout = comagnetometer.ReadoutNoise(self.config.sensor.noise_std(self.dt), self._noise.n_chunk,
                                                    scn.seed)
        self._readout_rows, self._readout_no = None, -1
        self._Fblock: tuple | None = None

    def _readout_row(self, k):
        c, row = divmod(k, self._readout.n_chunk)
        if c != self._readout_no:
            self._readout_rows, self._readout_no = self._readout.chunk(c), c
        return self._readout_rows[row]

    def step(self, torque_cmd: np.ndarray | None = None, extra_drift: np.ndarray | None = None,
             angles: bool = True) -> Sample:
        """One sample; ``angles=False`` skips the end-of-sample pick-offs (``gimbal_angles``, ``pickoffs``
        None), e.g. between the navigation steps at which the node publishes them."""
        k = self.index
        dt = self.dt
        if self._Fblock is None or k - self._Fblock[0] >= BLOCK:
            t0 = (k + np.arange(BLOCK)) * dt
            self._Fblock = (k, integrated_specific_force_i(self.scn.trajectory, t0, dt))
        F = self._Fblock[1][k - self._Fblock[0]]
        err = self.scn.errors
        noise = self._noise_row(k)
        hull_sample(k, dt, self._hh, self._hp, self._seg, self._hc, self._C_bi, self._w_b, self._hw)
        f_p = self.C_pi.T @ F / dt
        t_end = (k + 1) * dt
        plant = self.platform
        plant.step(self.C_pi, self._C_bi, self._w_b, torque_cmd, f_p, self._readout_row(k), t_end)
        w_res = plant.omega_res
        self.omega_res = w_res
        drift = sensors.drift_rate(err, w_res) + noise[:3]
        if extra_drift is not None:
            drift = drift + np.asarray(extra_drift, float)
        dtheta = ((drift + w_res) * dt)[None, :]
        self._F[0] = F
        sensors.platform_increments(self.C_pi, dtheta, self._F, self._dv)
        dv = sensors.measured_dv(err, self._dv[0], dt, noise[3:] * dt)
        self.index += 1
        zyx = pickoffs = None
        if angles:
            hull_state(t_end, self._hp, self._seg, self._C_bi, self._w_b, self._hw)
            C_bp = self.C_pi.T @ self._C_bi
            outer = plant.state[platform.PS_OUT]
            se, inner, middle = platform.gimbals_from_C_bp(C_bp, outer)
            zyx, pickoffs = euler_zyx(C_bp), np.array([inner, middle, se, outer])
        return Sample(index=k, t_end=t_end, f_p=dv / dt, omega_ind=plant.omega_ind, gimbal_angles=zyx,
                      comag_signal=plant.signal, pickoffs=pickoffs, gimbal_rates=plant.gimbal_rates,
                      residual=plant.residual, lock_metric=plant.lock_metric, saturated=plant.saturated)


def make_sensor_simulator(scn: Scenario, plant: ServoPlant | None = None,
                          extra_gyro_noise: Callable[[int, int], np.ndarray] | None = None) -> SensorSimulatorCore:
    """The sensor-simulator stepper for a scenario: the four-gimbal platform if it has ``platform:``."""
    if scn.platform is not None:
        return PlatformSensorSimulatorCore(scn, extra_gyro_noise=extra_gyro_noise)
    return SensorSimulatorCore(scn, plant=plant, extra_gyro_noise=extra_gyro_noise)


@dataclass
class NavOutput:
    t: float
    r_e: np.ndarray
    v_e: np.ndarray
    llh: tuple
    v_n: np.ndarray


class NavComputerCore:
    """The navigation computer: IMU samples in, one Eq.-5 step per navigation interval."""

    def __init__(self, scn: Scenario) -> None:
        self.scn = scn
        self.T = 1.0 / scn.nav_rate
        self.m = scn.samples_per_nav
        self.params = scn.damping.params(self.T)
        traj = scn.trajectory
        r0, v0, _ = traj.kinematics(np.zeros(1))
        self.x = mechanization.initial_state(r0[0], v0[0], nominal_C_pi(traj.lam0))
        self.step_index = 0
        self._dv = np.zeros((1, 3))
        self._dth = np.zeros((1, 3))
        self._n = 0
        self._out_r = np.empty((1, 3))
        self._out_v = np.empty((1, 3))

    @property
    def C_pi(self) -> np.ndarray:
        return self.x[mechanization.C_].reshape(3, 3)

    def add_sample(self, f_p: np.ndarray, omega_ind: np.ndarray, dt: float) -> NavOutput | None:
        """Accumulate one sample; returns a :class:`NavOutput` when a navigation step completes."""
        self._dv[0] += np.asarray(f_p, float) * dt
        self._dth[0] += np.asarray(omega_ind, float) * dt
        self._n += 1
        if self._n < self.m:
            return None
        traj = self.scn.trajectory
        t0 = self.step_index * self.T
        h_ref = np.array([traj.h0])
        v_ref = traj.kinematics(np.array([t0 + self.T]))[1].reshape(1, 3) if self.scn.damping.horizontal \
            else np.zeros((1, 3))
        mechanization.propagate(self.x, self._dv, self._dth, t0, h_ref, v_ref, self.params, 1,
                                self._out_r, self._out_v)
        self.step_index += 1
        self._dv[:] = 0.0
        self._dth[:] = 0.0
        self._n = 0
        r, v = self._out_r[0].copy(), self._out_v[0].copy()
        L, lam, h = earth.ecef_to_geodetic_scalar(r[0], r[1], r[2])
        v_n = earth.C_en(L, lam) @ v
        return NavOutput(t=self.step_index * self.T, r_e=r, v_e=v, llh=(L, lam, h), v_n=v_n)

    def attitude(self, t: float, gimbal_angles_rad: np.ndarray) -> np.ndarray:
        """Eq. (8): roll, pitch, heading (rad) from C_p^e and the measured gimbal angles."""
        r = self.x[mechanization.R_]
        C_bn = mechanization.attitude_bn(r, t, self.C_pi, C_bp_from_angles(gimbal_angles_rad))
        return Rotation.from_matrix(C_bn).as_euler("ZYX")[::-1]
