"""Instrument error model of the stable element (Eq. 4 and Eq. 13).

Gyro triad.  Two dual-axis comagnetometers sit on the stable element
(Sect. 3.1): the *polar-axis* gyro (spin along z_p, the Earth axis) senses
x_p and y_p and drives the inner and middle gimbal axes; the *equator* gyro
(spin along x_p) senses y_p and z_p; its z_p output drives the stable-element
axis and its y_p output is redundant (it is only compared with the polar-axis
y_p output as a consistency monitor, never used for control or navigation).
The triad x, y, z below is therefore (polar x, polar y, equator z).

Sign convention.  As in Eq. (5) and (9), the gyro errors are expressed as the
drift rate ``delta_omega_d^p`` of the gyro reference, i.e. of the
servo-held stable element, with respect to inertial space: a positive
``eps_x`` rotates the stable element positively about x_p.  The comagnetometer
output (indicated rate, what the servo nulls) therefore carries
``-delta_omega_d^p``.  With this convention the simulation reproduces the
signs of Eq. (12)/(14).

Input model (Eq. 13).
* ``paper``:    delta_omega_d^p = (dS + M) omega_ie^e + eps   (the paper's default)
* ``physical``: delta_omega_d^p = (dS + M) omega_ip^p + eps, where omega_ip^p is
  the residual rotation of the stable element (zero for an ideal servo); on a
  truly space-stable platform the gyros sense no Earth rate, so scale-factor
  and misalignment errors have (almost) no effect.

Accelerometer triad: delta_f^p = (dS_a + M_a) f^p + bias + noise.

Random errors per channel: white noise (ARW / VRW), bias instability as a
first-order Gauss-Markov process (sigma, correlation time), rate random walk.
"""

from dataclasses import dataclass, field

import numpy as np

from . import units as u
from .earth import omega_ie_e

_OFF_DIAG = {"xy": (0, 1), "xz": (0, 2), "yx": (1, 0), "yz": (1, 2), "zx": (2, 0), "zy": (2, 1)}
INPUT_MODELS = ("paper", "physical")


class ErrorModelError(ValueError):
    """A parameter of the instrument error model is missing, unknown or invalid."""


@dataclass
class TriadErrors:
    """Deterministic and random errors of one instrument triad, SI units.

    gyro: bias rad/s, white rad/sqrt(s), markov_sigma rad/s, rrw rad/s/sqrt(s).
    accel: bias m/s^2, white (m/s^2)/sqrt(Hz), markov_sigma m/s^2, rrw m/s^2/sqrt(s).
    """

    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale_factor: np.ndarray = field(default_factory=lambda: np.zeros(3))
    misalignment: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    white: np.ndarray = field(default_factory=lambda: np.zeros(3))
    markov_sigma: np.ndarray = field(default_factory=lambda: np.zeros(3))
    markov_tau: np.ndarray = field(default_factory=lambda: np.full(3, 3600.0))
    rrw: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def dS_plus_M(self) -> np.ndarray:
        """(delta S + M) of Eq. (13)."""
        return np.diag(self.scale_factor) + self.misalignment

    @property
    def has_random(self) -> bool:
        return bool(np.any(self.white) or np.any(self.markov_sigma) or np.any(self.rrw))


@dataclass
class ErrorModel:
    gyro: TriadErrors = field(default_factory=TriadErrors)
    accel: TriadErrors = field(default_factory=TriadErrors)
    input_model: str = "paper"
    psi0: np.ndarray = field(default_factory=lambda: np.zeros(3))   # initial attitude error Psi_0^e, rad

    @property
    def has_random(self) -> bool:
        return self.gyro.has_random or self.accel.has_random

    def drift_constant(self, omega_in_p: np.ndarray) -> np.ndarray:
        """Deterministic part of delta_omega_d^p (Eq. 13) for the sensed rate ``omega_in_p``."""
        return self.gyro.dS_plus_M @ np.asarray(omega_in_p) + self.gyro.bias

    def paper_drift(self) -> np.ndarray:
        """Eq. (13) with omega_ie^e = [0, 0, omega_ie] (the ``paper`` input model)."""
        return self.drift_constant(omega_ie_e)

    def sample_variances(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-sample variances of the random errors of one IMU sample of length ``dt``.

        Returns (gyro_var (3,) (rad/s)^2, accel_var (3,) (m/s^2)^2):
        white^2 / dt (white noise averaged over the sample) + markov_sigma^2
        (bias instability, stationary).  Rate random walk is unbounded and
        not included.  Used for the sensor_msgs/Imu covariances.
        """
        g, a = self.gyro, self.accel
        return g.white ** 2 / dt + g.markov_sigma ** 2, a.white ** 2 / dt + a.markov_sigma ** 2


def _numbers(val, where):
    """A number or a flat list of numbers as a float array; ErrorModelError for anything else."""
    items = val if isinstance(val, (list, tuple)) else [val]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
        raise ErrorModelError(f"{where}: expected a number or a list of 3 numbers, got {val!r}")
    return np.asarray(items, dtype=float) if isinstance(val, (list, tuple)) else np.full(3, float(val))


def _vec3(cfg, key, scale, where):
    val = cfg.get(key, 0.0)
    arr = _numbers(val, f"{where}.{key}")
    if arr.shape != (3,):
        raise ErrorModelError(f"{where}.{key}: expected a number or a list of 3 numbers, got {val!r}")
    if not np.all(np.isfinite(arr)):
        raise ErrorModelError(f"{where}.{key}: values must be finite, got {val!r}")
    return arr * scale


def _misalignment(cfg, where):
    val = cfg.get("misalignment_arcsec", {}) or {}
    if not isinstance(val, dict):
        raise ErrorModelError(f"{where}.misalignment_arcsec: expected a mapping like {{xz: 2.0}}")
    M = np.zeros((3, 3))
    for key, v in val.items():
        if key not in _OFF_DIAG:
            raise ErrorModelError(f"{where}.misalignment_arcsec: unknown term {key!r}; "
                                  f"use {sorted(_OFF_DIAG)}")
        v = _numbers(v, f"{where}.misalignment_arcsec.{key}")[0]
        if not np.isfinite(v):
            raise ErrorModelError(f"{where}.misalignment_arcsec.{key}: must be finite")
        M[_OFF_DIAG[key]] = float(v) * u.ARCSEC
    return M


_GYRO_KEYS = {"bias_deg_h", "scale_factor_ppm", "misalignment_arcsec", "arw_deg_sqrt_h",
              "bias_instability_deg_h", "bias_instability_tau_s", "rrw_deg_h_sqrt_h"}
_ACC_KEYS = {"bias_ug", "scale_factor_ppm", "misalignment_arcsec", "vrw_ug_sqrt_hz",
             "bias_instability_ug", "bias_instability_tau_s", "rrw_ug_sqrt_s"}


def _check_keys(cfg, allowed, where):
    unknown = set(cfg) - allowed
    if unknown:
        raise ErrorModelError(f"{where}: unknown parameter(s) {sorted(unknown)}; allowed: {sorted(allowed)}")


def _tau(cfg, where):
    tau = _vec3(cfg, "bias_instability_tau_s", 1.0, where) if "bias_instability_tau_s" in cfg \
        else np.full(3, 3600.0)
    if np.any(tau <= 0):
        raise ErrorModelError(f"{where}.bias_instability_tau_s must be > 0")
    return tau


def from_config(cfg: dict | None) -> ErrorModel:
    """Build an :class:`ErrorModel` from the ``errors:`` mapping of a scenario (users' units).

    Gyro: bias_deg_h, scale_factor_ppm, misalignment_arcsec {xy,xz,yx,yz,zx,zy},
    arw_deg_sqrt_h, bias_instability_deg_h (Gauss-Markov sigma),
    bias_instability_tau_s, rrw_deg_h_sqrt_h.
    Accel: bias_ug, scale_factor_ppm, misalignment_arcsec, vrw_ug_sqrt_hz,
    bias_instability_ug, bias_instability_tau_s, rrw_ug_sqrt_s.
    """
    for where, section in (("errors", cfg), ("errors.gyro", (cfg or {}).get("gyro") if isinstance(cfg, dict) else None),
                           ("errors.accel", (cfg or {}).get("accel") if isinstance(cfg, dict) else None)):
        if section is not None and not isinstance(section, dict):
            raise ErrorModelError(f"{where}: expected a mapping, got {section!r}")
    cfg = dict(cfg or {})
    allowed = {"gyro", "accel", "input_model", "initial_attitude_arcsec"}
    _check_keys(cfg, allowed, "errors")
    model = cfg.get("input_model", "paper")
    if not isinstance(model, str) or model not in INPUT_MODELS:
        raise ErrorModelError(f"errors.input_model: {model!r} is not one of {INPUT_MODELS}")
    g = dict(cfg.get("gyro", {}) or {})
    a = dict(cfg.get("accel", {}) or {})
    _check_keys(g, _GYRO_KEYS, "errors.gyro")
    _check_keys(a, _ACC_KEYS, "errors.accel")
    gyro = TriadErrors(
        bias=_vec3(g, "bias_deg_h", u.DEG_PER_HOUR, "errors.gyro"),
        scale_factor=_vec3(g, "scale_factor_ppm", u.PPM, "errors.gyro"),
        misalignment=_misalignment(g, "errors.gyro"),
        white=_vec3(g, "arw_deg_sqrt_h", u.DEG_PER_SQRT_HOUR, "errors.gyro"),
        markov_sigma=_vec3(g, "bias_instability_deg_h", u.DEG_PER_HOUR, "errors.gyro"),
        markov_tau=_tau(g, "errors.gyro"),
        rrw=_vec3(g, "rrw_deg_h_sqrt_h", u.DEG_PER_HOUR_SQRT_HOUR, "errors.gyro"))
    accel = TriadErrors(
        bias=_vec3(a, "bias_ug", u.MICRO_G, "errors.accel"),
        scale_factor=_vec3(a, "scale_factor_ppm", u.PPM, "errors.accel"),
        misalignment=_misalignment(a, "errors.accel"),
        white=_vec3(a, "vrw_ug_sqrt_hz", u.UG_PER_SQRT_HZ, "errors.accel"),
        markov_sigma=_vec3(a, "bias_instability_ug", u.MICRO_G, "errors.accel"),
        markov_tau=_tau(a, "errors.accel"),
        rrw=_vec3(a, "rrw_ug_sqrt_s", u.MICRO_G, "errors.accel"))
    for name, tri in (("gyro", gyro), ("accel", accel)):
        for f in ("white", "markov_sigma", "rrw"):
            if np.any(getattr(tri, f) < 0):
                raise ErrorModelError(f"errors.{name}: random-error figure {f} must be >= 0")
    psi0 = _vec3(cfg, "initial_attitude_arcsec", u.ARCSEC, "errors")
    return ErrorModel(gyro=gyro, accel=accel, input_model=model, psi0=psi0)
