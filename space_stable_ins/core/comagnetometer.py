"""The comagnetometer read-out as a dual-axis rate (or angle) sensor: Eq. (2), range, Eq. (3)/(4) cross-talk.

Dynamics (Eq. 2).  The paper prints G(s) = k w_n^2 / (s^2 - 2 zeta w_n s + w_n^2);
with zeta > 0 that has its poles in the right half-plane, i.e. an unstable
sensor.  We use the stable form G(s) = k w_n^2 / (s^2 + 2 zeta w_n s + w_n^2)
(the sign of the damping term is a misprint).  ``bandwidth_hz`` is the -3 dB
frequency of G; w_n follows from it and zeta.  ``bandwidth_hz = inf`` is an
ideal sensor (output = input).  The prototype: about 10 Hz (Sect. 3.2).

Measurement modes (Sect. 3.2).  ``rate``: the present prototype, the output is
the angular velocity of the stable element off its reference through G; the
servo integrates it into an angle, so every read-out error (noise, clipping,
scale factor) accumulates in the platform attitude.  ``angle``: the future
mode, the output is the angle of the stable element off the spin reference
through G (a 1 kHz measurement); read-out errors stay bounded.

Range.  Rate mode: +-5 deg/s on the prototype (Sect. 2.1); beyond it the
output saturates (clips).  Angle mode: ``range`` is an angle (default 1 deg, an
assumption: the paper gives none).

Cross-talk (Eq. 3/4).  Eq. (3) gives, per dual-axis gyro, x output
= Omega_x - kappa Omega_y and y output = Omega_y + kappa Omega_x with
kappa = gamma_e (dB_z + L_z) / R_tot^e (:func:`crosstalk_from_field`): a small
rotation of the sensitive axes about the spin axis.  (Eq. 4's alpha_yx carries
an extra factor R_tot^e against Eq. 3; we follow Eq. 3.)  The triad x, y, z is
(polar x, polar y, equator z) as in errors.py: ``crosstalk_polar`` couples x
and y, ``crosstalk_equator`` couples y into z (the equator gyro's other
output, y, is redundant).

The configured instrument errors of errors.py (Eq. 13) stay the drift of the
gyro reference; this module adds only the read-out: white noise, a constant
read-out bias, scale factor, cross-talk, bandwidth and range.
"""

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from . import units as u

MODES = ("rate", "angle")
MODE_RATE, MODE_ANGLE = 0, 1
PROTOTYPE_BANDWIDTH_HZ = 10.0
PROTOTYPE_RANGE = 5.0 * u.DEG            # rad/s
DEFAULT_ANGLE_RANGE = 1.0 * u.DEG        # rad (assumption)


def natural_frequency(bandwidth_hz: float, zeta: float) -> float:
    """w_n (rad/s) of the stable Eq. (2) low pass whose -3 dB frequency is ``bandwidth_hz``."""
    z2 = zeta * zeta
    ratio = math.sqrt(1.0 - 2.0 * z2 + math.sqrt(4.0 * z2 * z2 - 4.0 * z2 + 2.0))
    return 2.0 * math.pi * bandwidth_hz / ratio


def crosstalk_from_field(gamma_e: float, R_tot: float, dBz_plus_Lz: float) -> float:
    """kappa = gamma_e (dB_z + L_z) / R_tot^e of Eq. (3) (SI: rad/s/T, 1/s, T)."""
    return gamma_e * dBz_plus_Lz / R_tot


@dataclass(frozen=True)
class Comagnetometer:
    """Read-out model of the two dual-axis comagnetometers (triad polar x, polar y, equator z). SI units."""

    mode: str = "rate"
    bandwidth_hz: float = PROTOTYPE_BANDWIDTH_HZ   # -3 dB of Eq. (2); inf = ideal
    zeta: float = 0.7                              # damping of Eq. (2), stable form
    range: float = PROTOTYPE_RANGE                 # rad/s (rate) or rad (angle); inf = none
    noise: float = 0.0                             # white density: rad/sqrt(s) (rate), rad sqrt(s) (angle)
    bias: tuple = (0.0, 0.0, 0.0)                  # rad/s (rate) or rad (angle)
    scale_factor: tuple = (0.0, 0.0, 0.0)          # read-out scale-factor error, dimensionless
    crosstalk_polar: float = 0.0                   # kappa of the polar gyro (x, y)
    crosstalk_equator: float = 0.0                 # kappa of the equator gyro (y into z)

    def check(self) -> "Comagnetometer":
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {MODES}")
        if not self.bandwidth_hz > 0:
            raise ValueError(f"bandwidth_hz must be > 0, got {self.bandwidth_hz!r}")
        if not 0 < self.zeta < 2:
            raise ValueError(f"zeta must be in (0, 2), got {self.zeta!r}")
        if not self.range > 0:
            raise ValueError(f"range must be > 0, got {self.range!r}")
        if not self.noise >= 0:
            raise ValueError(f"noise must be >= 0, got {self.noise!r}")
        return self

    @property
    def ideal(self) -> bool:
        return math.isinf(self.bandwidth_hz)

    @property
    def mode_code(self) -> int:
        return MODE_RATE if self.mode == "rate" else MODE_ANGLE

    @property
    def omega_n(self) -> float:
        return math.inf if self.ideal else natural_frequency(self.bandwidth_hz, self.zeta)

    def transfer_function(self) -> tuple[list[float], list[float]]:
        """(num, den) of the stable Eq. (2) in s (unit gain k = 1), for scipy.signal."""
        w = self.omega_n
        return [w * w], [1.0, 2.0 * self.zeta * w, w * w]

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold discretisation of Eq. (2) at step dt: (Ad (2, 2), Bd (2,)), C = [1, 0].

        An ideal sensor gives Ad = 0, Bd = [1, 0] (output = input)."""
        Ad, Bd = _discrete(self.bandwidth_hz, self.zeta, float(dt))
        return Ad.copy(), Bd.copy()

    def discrete_tf(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(b, a) in powers of z^-1 of the sampled read-out y_k = C x_k+1 (x_k+1 = Ad x_k + Bd s_k)."""
        b, a = _discrete_tf(self.bandwidth_hz, self.zeta, float(dt))
        return b.copy(), a.copy()

    def coupling_matrix(self) -> np.ndarray:
        """I + diag(scale factor error) + cross-talk (Eq. 3): sensed input = this @ true input."""
        K = np.eye(3) + np.diag(np.asarray(self.scale_factor, float))
        K[0, 1] -= self.crosstalk_polar
        K[1, 0] += self.crosstalk_polar
        K[2, 1] += self.crosstalk_equator
        return K

    def noise_std(self, dt: float) -> float:
        """Standard deviation of the white read-out noise of one sample of length dt."""
        return self.noise / math.sqrt(dt)

    def params(self, dt: float) -> np.ndarray:
        """Flat float64 parameter vector for :func:`sensor_step` (layout ``S_*``)."""
        Ad, Bd = self.discrete(dt)
        p = np.zeros(S_SIZE)
        p[S_MODE] = self.mode_code
        p[S_IDEAL] = float(self.ideal)
        p[S_AD] = Ad.reshape(4)
        p[S_BD] = Bd
        p[S_K] = self.coupling_matrix().reshape(9)
        p[S_RANGE] = self.range
        p[S_BIAS] = np.asarray(self.bias, float)
        return p


@lru_cache(maxsize=256)
def _discrete(bandwidth_hz, zeta, dt):
    if math.isinf(bandwidth_hz):
        return np.zeros((2, 2)), np.array([1.0, 0.0])
    w = natural_frequency(bandwidth_hz, zeta)
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]])
    from scipy.signal import cont2discrete  # here, not at import: scipy.signal costs seconds
    Ad, Bd, _, _, _ = cont2discrete((A, np.array([[0.0], [w * w]]), np.array([[1.0, 0.0]]), np.zeros((1, 1))),
                                    dt, method="zoh")
    return Ad, Bd[:, 0].copy()


@lru_cache(maxsize=256)
def _discrete_tf(bandwidth_hz, zeta, dt):
    if math.isinf(bandwidth_hz):
        return np.array([1.0]), np.array([1.0])
    Ad, Bd = _discrete(bandwidth_hz, zeta, dt)
    from scipy.signal import ss2tf
    num, den = ss2tf(Ad, Bd[:, None], np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    return num[0, 1:], den


# parameter layout of sensor_step
S_MODE, S_IDEAL, S_AD, S_BD, S_K, S_RANGE, S_BIAS = 0, 1, slice(2, 6), slice(6, 8), slice(8, 17), 17, slice(18, 21)
S_SIZE = 21


@njit(cache=True, nogil=True)
def sensor_step(p: np.ndarray, x: np.ndarray, s_in: np.ndarray, noise: np.ndarray, y_out: np.ndarray) -> int:
    """One sample of the read-out: true input ``s_in`` (3) -> output ``y_out`` (3); filter state ``x`` (6).

    s' = (I + dS + cross-talk) s_in; per axis x <- Ad x + Bd s', y = x[0]
    (ideal: y = s'); y += bias + noise; clipped to +-range.  Returns the
    number of axes that saturated.
    """
    n_sat = 0
    rng = p[17]
    for i in range(3):
        s = p[8 + 3 * i] * s_in[0] + p[9 + 3 * i] * s_in[1] + p[10 + 3 * i] * s_in[2]
        if p[1] > 0.5:
            y = s
        else:
            x0 = x[2 * i]
            x1 = x[2 * i + 1]
            x[2 * i] = p[2] * x0 + p[3] * x1 + p[6] * s
            x[2 * i + 1] = p[4] * x0 + p[5] * x1 + p[7] * s
            y = x[2 * i]
        y += p[18 + i] + noise[i]
        if y > rng:
            y = rng
            n_sat += 1
        elif y < -rng:
            y = -rng
            n_sat += 1
        y_out[i] = y
    return n_sat


class ReadoutNoise:
    """White read-out noise per sample, (n_chunk, 3) per 600-s chunk from its own seeded stream.

    Chunk c draws from SeedSequence([seed, c, 2]) (part 2; the instrument noise of
    noise.py uses parts 0 and 1), so the stepper and the batch engine see the same samples."""

    def __init__(self, std: float, n_chunk: int, seed: int) -> None:
        self.std = float(std)
        self.n_chunk = int(n_chunk)
        self.seed = int(seed)

    @property
    def enabled(self) -> bool:
        return self.std > 0

    def chunk(self, c: int) -> np.ndarray:
        if not self.enabled:
            return np.zeros((self.n_chunk, 3))
        rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence([self.seed, c, 2])))
        return rng.standard_normal((self.n_chunk, 3), dtype=np.float32) * self.std
