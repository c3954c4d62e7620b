"""Synthetic raw data of a dual-axis K-Rb-21Ne comagnetometer (Sect. 2 and 5.2).

Cai et al. (Sensors 2018, 18, 670) superimpose the random error of 7 h of
comagnetometer raw data, sampled at 200 Hz (Sect. 5.2, Figure 5), on the
mathematical model.  That record is not public, so this module synthesises
records with a documented, realistic noise model, written as
``space_stable_ins/msg/ComagnetometerSample`` messages (msg_defs/).

Rate-error model (per sensing axis, independent streams for x and y), in
rad/s inside, parameterised by Allan-deviation figures (IEEE Std 952):

* **white rate noise** (angle random walk N, deg/sqrt(h)): samples of
  std N/sqrt(dt), band-limited by the instrument response Eq. (2), taken as a
  second-order low pass G(s) = w_n^2 / (s^2 + 2 zeta w_n s + w_n^2),
  zeta = 1/sqrt(2) (a Butterworth), w_n = 2 pi ``bandwidth_hz`` (10 Hz, the
  prototype's limit quoted in Sect. 3.2).  Above the bandwidth the Allan
  slope -1/2 and N read at tau = 1 s are unaffected;
* **bias instability** (B, deg/h): flicker-like, realised as the sum of
  first-order Gauss-Markov processes with correlation times ``flicker_taus_s``
  spaced by a factor r (default 3, 30, ..., 30000 s, r = 10), each of
  variance q^2 = B^2 ln(r) / pi.  Their summed PSD approximates the flicker PSD
  B^2 / (2 pi f) between the corner frequencies, so the Allan deviation has its
  flat floor 0.664 B (within 2 %) for tau between about 3 T_min and T_max / 3;
* **rate random walk** (K, deg/h/sqrt(h)): Brownian motion, sigma(tau) =
  K sqrt(tau / 3);
* **slow drift**: linear ``drift_deg_h_per_h`` * t, plus an optional thermal
  term ``thermal_deg_h_per_k`` * (T_cell - T_cell0);
* **periodic disturbance**: ``periodic_amp_deg_h`` * sin(2 pi t / P + phi),
  random phase (0 by default);
* a constant ``bias_deg_h``.

Each process uses the exact discretisation at the sample rate (Gauss-Markov:
x_{k+1} = phi x_k + q sqrt(1 - phi^2) w_k, phi = exp(-dt/T)).  Blocks of
``BLOCK_S`` seconds draw from ``SeedSequence([seed, block, stream])``, so a
record is reproducible from its seed and independent of memory use.

Defaults.  ``RawModel()`` has N = 3.45e-5 deg/sqrt(h), B = 0.001 deg/h,
K = 0.0025 deg/h/sqrt(h), a linear drift of 1e-4 deg/h per hour, bandwidth
10 Hz, chosen so that a 7-h record at 200 Hz has the paper's random-error
level: the RMS of the rate after removing the mean and the least-squares
linear trend (what :mod:`replay` extracts) is 0.0100 deg/h
(:func:`expected_rms` gives 0.00998; realisations are checked in
``test_rawdata``).  With a textbook Allan plot (slope -1/2 up to about 10 s,
the 0.664 B floor from 10 s to 1000 s, slope +1/2 beyond), the sample-level
RMS is necessarily dominated by the band-limited white noise (97 % of the
variance); the slow wander (flicker + random walk, RMS about 0.002 deg/h) is
what drives the navigation error.

Probe signals (Eq. 1, 4).  With calibrated scale factors S_x = -S_y,
cross-couplings alpha_xy = alpha_yx and biases eps_x, eps_y computed from the
leading-order Bloch-equation terms of Eq. (3) for the parameters of
:class:`Cell` (at the compensation point, delta B_z = 0, small light shifts),
the message fields are

    P_y^e = S_x Omega_x + alpha_xy Omega_y + eps_x,
    P_x^e = S_y Omega_y + alpha_yx Omega_x + eps_y,   Omega = Omega_in + e,

and rate_x, rate_y are the solution of these two equations (what a calibrated
instrument outputs), i.e. Omega_in + e.  (Eq. 4 as printed gives alpha_yx an
extra factor R_tot, which is dimensionally inconsistent; from Eq. 3 both
cross-couplings are -gamma_e^2 P_z^e (dB_z + L_z) / (gamma D_s).)
Housekeeping: cell temperature T_cell0 + Gauss-Markov (5 mK, 1800 s),
compensation field B_z0 + Gauss-Markov (10 pT, 600 s), pump power P0 (1 +
Gauss-Markov 1e-3, 300 s), generated on a 1-s grid and linearly interpolated.
"""

import math
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from . import units as u

BLOCK_S = 600.0
DEFAULT_RATE_HZ = 200.0
DEFAULT_DURATION_H = 7.0
PAPER_LEVEL_DEG_H = 0.01            # Sect. 5.2: "mean square error of 0.01 deg/h"
START_NS = 1_700_000_000 * 1_000_000_000   # default first time stamp (2023-11-14T22:13:20Z)


@dataclass
class Cell:
    """Physical parameters of the K-Rb-21Ne cell used for Eq. (3)/(4) (SI)."""
    gamma_e: float = 1.760859e11          # rad/s/T, electron gyromagnetic ratio
    gamma_n: float = 2 * math.pi * 3.3621e6   # rad/s/T, 21Ne nuclear gyromagnetic ratio
    Q: float = 5.0                        # electron slowing-down factor (K, high polarisation)
    R_tot: float = 1000.0                 # 1/s, total electron relaxation rate
    P_z: float = 0.5                      # electron polarisation along the pump
    L_x: float = 1e-16                    # T, light shifts (field units)
    L_y: float = 1e-16
    L_z: float = 1e-13
    dB_z: float = 0.0                     # T, residual field at the compensation point
    B_z0: float = 120e-9                  # T, compensation field applied along z
    T_cell0: float = 463.15               # K, cell temperature (190 degC)
    pump_power0: float = 0.2              # W

    def calibration(self) -> "Calibration":
        """Scale factors, cross-couplings (1/(rad/s)) and biases (dimensionless) of Eq. (4)."""
        ge, g_n = self.gamma_e, self.gamma_n
        gamma = ge * g_n / (ge - self.Q * g_n)
        b = self.dB_z + self.L_z
        D_s = self.R_tot ** 2 + (ge * b) ** 2
        S_x = ge * self.P_z * self.R_tot / (gamma * D_s)
        alpha = -ge ** 2 * self.P_z * b / (gamma * D_s)
        k = ge * self.P_z * self.R_tot / D_s
        eps_x = k * (-self.R_tot * self.L_x + ge * b * self.L_y)
        eps_y = k * (ge * b * self.L_x + self.R_tot * self.L_y)
        return Calibration(S_x=S_x, S_y=-S_x, alpha_xy=alpha, alpha_yx=alpha, eps_x=eps_x, eps_y=eps_y)


@dataclass
class Calibration:
    """Eq. (4): (P_y, P_x) = C (Omega_x, Omega_y) + (eps_x, eps_y), C = [[S_x, a_xy], [a_yx, S_y]]."""
    S_x: float
    S_y: float
    alpha_xy: float
    alpha_yx: float
    eps_x: float
    eps_y: float

    @property
    def C(self) -> np.ndarray:
        return np.array([[self.S_x, self.alpha_xy], [self.alpha_yx, self.S_y]])

    def probes(self, rate_x: np.ndarray, rate_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P_x^e, P_y^e) for the rates (rad/s) sensed by the cell."""
        p_y = self.S_x * rate_x + self.alpha_xy * rate_y + self.eps_x
        p_x = self.S_y * rate_y + self.alpha_yx * rate_x + self.eps_y
        return p_x, p_y

    def rates(self, p_x: np.ndarray, p_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`probes`: calibrated (rate_x, rate_y) in rad/s."""
        a, b = np.asarray(p_y) - self.eps_x, np.asarray(p_x) - self.eps_y
        det = self.S_x * self.S_y - self.alpha_xy * self.alpha_yx
        return (self.S_y * a - self.alpha_xy * b) / det, (self.S_x * b - self.alpha_yx * a) / det

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass
class RawModel:
    """Random-error model of both rate channels, users' units (see module docstring)."""
    arw_deg_sqrt_h: float = 3.45e-5
    bias_instability_deg_h: float = 0.001
    rrw_deg_h_sqrt_h: float = 0.0025
    drift_deg_h_per_h: float = 1e-4
    thermal_deg_h_per_k: float = 0.0
    periodic_amp_deg_h: float = 0.0
    periodic_period_s: float = 600.0
    bias_deg_h: float = 0.0
    bandwidth_hz: float = 10.0
    flicker_taus_s: tuple = (3.0, 30.0, 300.0, 3000.0, 30000.0)
    input_rate_deg_h: tuple = (0.0, 0.0)          # true rates sensed (x, y); 0: space-stable element
    cell: Cell = field(default_factory=Cell)

    def __post_init__(self) -> None:
        for f in ("arw_deg_sqrt_h", "bias_instability_deg_h", "rrw_deg_h_sqrt_h", "periodic_amp_deg_h",
                  "bandwidth_hz"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{f} must be a finite number >= 0, got {v!r}")
        for f in ("drift_deg_h_per_h", "thermal_deg_h_per_k", "bias_deg_h"):
            if not np.isfinite(getattr(self, f)):
                raise ValueError(f"{f} must be finite")
        if not self.periodic_period_s > 0:
            raise ValueError(f"periodic_period_s must be > 0, got {self.periodic_period_s!r}")
        taus = tuple(float(t) for t in self.flicker_taus_s)
        if not taus or any(t <= 0 for t in taus):
            raise ValueError("flicker_taus_s must be a non-empty list of positive times")
        self.flicker_taus_s = tuple(sorted(taus))

    # --- SI figures
    @property
    def arw(self) -> float:
        return self.arw_deg_sqrt_h * u.DEG_PER_SQRT_HOUR

    @property
    def bias_instability(self) -> float:
        return self.bias_instability_deg_h * u.DEG_PER_HOUR

    @property
    def rrw(self) -> float:
        return self.rrw_deg_h_sqrt_h * u.DEG_PER_HOUR_SQRT_HOUR

    @property
    def flicker_ratio(self) -> float:
        t = self.flicker_taus_s
        return t[1] / t[0] if len(t) > 1 else 10.0

    @property
    def flicker_sigma(self) -> float:
        """Standard deviation q (rad/s) of each Gauss-Markov term: q^2 = B^2 ln(r) / pi."""
        return self.bias_instability * math.sqrt(math.log(self.flicker_ratio) / math.pi)

    def as_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "cell"}
        d["flicker_taus_s"] = list(d["flicker_taus_s"])
        d["input_rate_deg_h"] = list(d["input_rate_deg_h"])
        d["cell"] = asdict(self.cell)
        return d


def _signal():
    """scipy.signal at first use: its import costs ~1 s, which the commands that only read a model skip."""
    import scipy.signal
    return scipy.signal


def _lowpass(model, rate):
    """Second-order Butterworth (Eq. 2 with zeta = 1/sqrt 2) at the bandwidth, or None."""
    if model.bandwidth_hz <= 0 or model.bandwidth_hz >= 0.45 * rate:
        return None
    return _signal().butter(2, model.bandwidth_hz, fs=rate, output="sos")


def white_gain(model: RawModel, rate: float) -> float:
    """sum h_k^2 of the band-limiting filter (1 without filter): white variance = N^2/dt * gain."""
    sos = _lowpass(model, rate)
    if sos is None:
        return 1.0
    n = int(50 * rate / model.bandwidth_hz) + 100
    imp = np.zeros(n)
    imp[0] = 1.0
    return float(np.sum(_signal().sosfilt(sos, imp) ** 2))


def _detrend_loss(r):
    """Fraction of a Gauss-Markov variance (correlation time r * record length) removed by
    a least-squares fit of a constant and a linear trend (expected value)."""
    if r < 2e-3:
        return 4.0 * r
    n = 20000
    x = (np.arange(n) + 0.5) / n
    k = np.exp(-np.abs(np.arange(-n + 1, n)) / (r * n))
    ones = np.ones(n)
    lin = 2.0 * x - 1.0
    conv1 = _signal().fftconvolve(k, ones, mode="valid")       # [i] = sum_j k(i - j)
    conv2 = _signal().fftconvolve(k, lin, mode="valid")        # [i] = sum_j k(i - j) lin_j
    loss = (np.dot(ones, conv1) + 3.0 * np.dot(lin, conv2)) / n ** 2
    return float(loss)


def expected_rms(model: RawModel, rate: float = DEFAULT_RATE_HZ, duration_h: float = DEFAULT_DURATION_H) -> float:
    """Expected RMS (deg/h) of one rate channel after removing the mean and linear trend.

    Sum of: band-limited white noise N^2/dt * sum h^2; each Gauss-Markov term
    q^2 (1 - loss(T / T_rec)); rate random walk K^2 T_rec / 15; periodic A^2/2
    (its own trend loss neglected).  The linear drift is removed exactly; the
    thermal term is not included (it depends on the temperature realisation).
    """
    dt = 1.0 / rate
    T = duration_h * u.HOUR
    var = model.arw ** 2 / dt * white_gain(model, rate)
    q2 = model.flicker_sigma ** 2
    var += sum(q2 * (1.0 - _detrend_loss(tc / T)) for tc in model.flicker_taus_s)
    var += model.rrw ** 2 * T / 15.0
    var += 0.5 * (model.periodic_amp_deg_h * u.DEG_PER_HOUR) ** 2
    return math.sqrt(var) / u.DEG_PER_HOUR


class _Channel:
    """Carried state of one rate channel's noise processes."""

    def __init__(self, model, rate, rng0):
        self.model = model
        self.dt = 1.0 / rate
        self.sos = _lowpass(model, rate)
        self.zi = None
        if self.sos is not None and model.arw > 0:     # start the filter in steady state (1 s warm-up)
            warm = rng0.standard_normal(int(rate) + 1) * (model.arw / math.sqrt(self.dt))
            _, self.zi = _signal().sosfilt(self.sos, warm, zi=np.zeros((self.sos.shape[0], 2)))
        self.phi = np.exp(-self.dt / np.asarray(model.flicker_taus_s))
        self.q = model.flicker_sigma
        self.gm = self.q * rng0.standard_normal(len(self.phi))      # stationary start
        self.rw = 0.0
        self.phase = 2 * np.pi * rng0.random()

    def block(self, rng, k0, n, n_block):
        """n samples from sample k0; every process draws n_block normals (a full block) and
        uses the first n, so a record is a prefix of any longer one with the same seed."""
        m = self.model
        out = np.zeros(n)

        def normals():
            return rng.standard_normal(n_block)[:n]
        if m.arw > 0:
            w = normals() * (m.arw / math.sqrt(self.dt))
            if self.sos is not None:
                w, self.zi = _signal().sosfilt(self.sos, w, zi=self.zi)
            out += w
        if self.q > 0:
            for j, phi in enumerate(self.phi):
                c = self.q * math.sqrt(1.0 - phi * phi)
                x, _ = _signal().lfilter([c], [1.0, -phi], normals(), zi=[phi * self.gm[j]])
                self.gm[j] = x[-1]
                out += x
        if m.rrw > 0:
            walk = self.rw + np.cumsum(normals()) * (m.rrw * math.sqrt(self.dt))
            self.rw = float(walk[-1])
            out += walk
        t = (k0 + 1 + np.arange(n)) * self.dt
        if m.drift_deg_h_per_h:
            out += m.drift_deg_h_per_h * u.DEG_PER_HOUR * (t / u.HOUR)
        if m.periodic_amp_deg_h:
            out += m.periodic_amp_deg_h * u.DEG_PER_HOUR * np.sin(2 * np.pi * t / m.periodic_period_s
                                                                   + self.phase)
        if m.bias_deg_h:
            out += m.bias_deg_h * u.DEG_PER_HOUR
        return out


class _Housekeeping:
    """Cell temperature, compensation field and pump power on a 1-s grid (Gauss-Markov each)."""
    SPEC = (("cell_temperature", 5e-3, 1800.0), ("compensation_field_z", 10e-12, 600.0),
            ("pump_power", 1e-3, 300.0))

    def __init__(self, cell, rng0):
        self.cell = cell
        self.state = np.array([s * rng0.standard_normal() for _, s, _ in self.SPEC])

    def block(self, rng, t0, t):
        """Values at times t (s) in [t0, t0 + BLOCK_S]; knots every 1 s from t0."""
        n_k = math.ceil(BLOCK_S) + 1
        knots = np.empty((n_k, 3))
        knots[0] = self.state
        w = rng.standard_normal((n_k - 1, 3))
        sig = np.array([s for _, s, _ in self.SPEC])
        phi = np.exp(-1.0 / np.array([tc for _, _, tc in self.SPEC]))
        q = sig * np.sqrt(1 - phi ** 2)
        for k in range(1, n_k):
            knots[k] = phi * knots[k - 1] + q * w[k - 1]
        self.state = knots[int(BLOCK_S)]
        tk = t0 + np.arange(n_k)
        dev = np.stack([np.interp(t, tk, knots[:, j]) for j in range(3)], axis=-1)
        c = self.cell
        return {"cell_temperature": c.T_cell0 + dev[:, 0],
                "compensation_field_z": c.B_z0 + dev[:, 1],
                "pump_power": c.pump_power0 * (1.0 + dev[:, 2])}


def generate(model: RawModel | None = None, rate: float = DEFAULT_RATE_HZ, duration_h: float = DEFAULT_DURATION_H,
             seed: int = 1) -> Iterator[dict[str, np.ndarray]]:
    """Yield blocks (``BLOCK_S`` seconds) of raw data as dicts of arrays (SI).

    Keys: ``k`` (sample numbers), ``t`` (s, end of each sample interval from
    the start), ``error_x``/``error_y`` (the synthesised rate errors e, rad/s),
    ``rate_x``, ``rate_y`` (rad/s, Omega_in + e, derived from the probes),
    ``probe_px``, ``probe_py`` and the housekeeping fields of the message.
    """
    model = model or RawModel()
    if not rate > 0 or not duration_h > 0:
        raise ValueError("rate and duration must be > 0")
    n_total = round(duration_h * u.HOUR * rate)
    n_block = max(1, round(BLOCK_S * rate))
    init = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 2**32 - 1])))
    chans = [_Channel(model, rate, init), _Channel(model, rate, init)]
    hk = _Housekeeping(model.cell, init)
    cal = model.cell.calibration()
    omega_in = np.asarray(model.input_rate_deg_h, float) * u.DEG_PER_HOUR
    dt = 1.0 / rate
    for b, k0 in enumerate(range(0, n_total, n_block)):
        n = min(n_block, n_total - k0)
        rngs = [np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, b, s]))) for s in range(3)]
        t = (k0 + 1 + np.arange(n)) * dt
        house = hk.block(rngs[2], k0 * dt, t)
        e = [chans[i].block(rngs[i], k0, n, n_block) for i in range(2)]
        if model.thermal_deg_h_per_k:
            dT = house["cell_temperature"] - model.cell.T_cell0
            e = [ei + model.thermal_deg_h_per_k * u.DEG_PER_HOUR * dT for ei in e]
        p_x, p_y = cal.probes(omega_in[0] + e[0], omega_in[1] + e[1])
        r_x, r_y = cal.rates(p_x, p_y)
        out = {"k": k0 + np.arange(n), "t": t, "error_x": e[0], "error_y": e[1],
               "probe_px": p_x, "probe_py": p_y, "rate_x": r_x, "rate_y": r_y}
        out.update(house)
        yield out


def synthesize(model: RawModel | None = None, rate: float = DEFAULT_RATE_HZ, duration_h: float = DEFAULT_DURATION_H,
               seed: int = 1, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """The whole record as one dict of arrays (see :func:`generate`); ``keys`` limits what is kept."""
    parts: dict[str, list[np.ndarray]] = {}
    for blk in generate(model, rate, duration_h, seed):
        for key, v in blk.items():
            if keys is None or key in keys:
                parts.setdefault(key, []).append(v)
    return {key: np.concatenate(v) for key, v in parts.items()}


class RmsAccumulator:
    """Streaming least-squares fit of a + b t per column; RMS of the residual."""

    def __init__(self, m: int) -> None:
        self.S = np.zeros((3, 3))        # sums of [1, t, t^2] products
        self.Sy = np.zeros((2, m))
        self.Syy = np.zeros(m)
        self.t0: float | None = None

    def add(self, t: np.ndarray, y: np.ndarray) -> None:
        if self.t0 is None:
            self.t0 = float(t[0])
        x = (t - self.t0) / 3600.0
        self.S += np.array([[len(x), x.sum(), 0.0], [x.sum(), (x * x).sum(), 0.0], [0.0, 0.0, 0.0]])
        self.Sy += np.stack([y.sum(0), (x[:, None] * y).sum(0)])
        self.Syy += (y * y).sum(0)

    def rms(self) -> np.ndarray:
        A = self.S[:2, :2]
        coef = np.linalg.solve(A, self.Sy)                  # (2, m)
        resid2 = self.Syy - np.einsum("im,im->m", coef, self.Sy)
        return np.sqrt(np.maximum(resid2, 0.0) / self.S[0, 0])
