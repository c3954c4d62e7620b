"""Semi-physical simulation: replay of comagnetometer raw data (Sect. 5.2, Figure 4).

Cai et al. (Sensors 2018, 18, 670, Sect. 5.2) extract the random error from
7 h of comagnetometer raw data (200 Hz), superimpose it on the numerical
simulation of the mathematical model, then scale it "proportionally" from
0.01 deg/h to 0.0001 deg/h and recycle it to cover 168 h.  This module does
exactly that on arrays (reading the bag is :mod:`space_stable_ins.bags.replay`) and hands the
result to the batch engine as ``extra_gyro_noise(chunk, n_samples)`` (:class:`ReplayNoise`).
SI inside (rad/s).

Pipeline (each step is reported in a :class:`ReplayReport`):

1. **read** the field(s) of the topic; time stamps from the bag
   (``header.stamp``, else the log time);
2. **check the time stamps** against a uniform grid t0 + k dt, dt fitted by
   least squares (a constant clock-rate offset is absorbed in the rate):
   * out-of-order stamps: error, unless ``allow_reorder: true`` (then stably
     sorted by stamp, and reported);
   * duplicates (two samples on one grid point): error, unless
     ``allow_duplicates: true`` (the first is kept, reported);
   * jitter larger than dt/4: error (the record is not uniformly sampled);
   * gaps: each gap of at most ``max_gap_s`` (default 0.05 s, 10 samples at
     200 Hz) is filled by linear interpolation between its neighbours and
     reported; a longer gap is an error naming where it is (a long
     interpolated stretch would not be noise);
3. **extract the random error**: subtract the least-squares fit of a
   constant and a linear trend in time (``detrend: linear``, the default;
   ``mean`` removes only the mean, ``quadratic`` adds t^2), optionally with
   a thermal regression on the cell temperature (``thermal_regression: true``
   adds (T_cell - mean) as a regressor).  The removed coefficients are
   reported.  What remains is e(t), the random error;
4. **resample** to the simulation's IMU rate when the bag rate differs by more
   than 1e-4 (relative) (``scipy.signal.resample_poly``, rational ratio with a
   denominator up to 1000, its default Kaiser anti-aliasing filter);
5. **scale** proportionally: e <- e * level / RMS(e), RMS at the IMU rate
   (``level_deg_h``; omitted: no scaling, the field must be in rad/s or
   ``units`` given);
6. **recycle** by mirroring: the record is played forward, then
   time-reversed, then forward again ... (sample sequence 0, 1, ..., n-1,
   n-2, ..., 1, 0, 1, ...; period 2n - 2), so the series is continuous at
   every seam (no step, no repeated sample) and keeps its autocorrelation and
   Allan deviation (a stationary Gaussian process is statistically time
   reversible).  Because the mean is removed, the angle it integrates returns
   to zero after every copy.  ``recycle: none`` makes a too-short record an
   error.

Mapping to gyro axes.  ``axes`` is a list of gyro axes for one ``field``
(e.g. ``field: rate_x, axes: [x, y, z]``) or a mapping ``{x: rate_x, y:
rate_y, z: rate_x}``; default for ComagnetometerSample ``{x: rate_x, y:
rate_y, z: rate_x}``, for Imu / Vector3Stamped the selected ``channel`` on
all three axes.  When one field feeds several axes, the k-th use starts k/n
of the record later (with mirroring), so the axes are not identical.  The
replayed error e is the comagnetometer's *indicated*-rate error; the stable
element then drifts at delta_omega_d^p = -e (sign convention of errors.py).

Replay mapping keys (a scenario's ``replay:``), users' units::

    replay:
      file: raw_7h               # bag: rosbag2 dir, .mcap, .db3 or ROS 1 .bag (relative: to the cwd)
      topic: /comag/raw
      field: rate_x              # or channel: x (Imu / Vector3Stamped)
      axes: {x: rate_x, y: rate_y, z: rate_x}
      level_deg_h: 0.0001        # target RMS of the random error at the IMU rate
      units: rad/s               # rad/s | deg/s | deg/h of the field
      detrend: linear            # mean | linear | quadratic
      thermal_regression: false
      recycle: mirror            # mirror | none
      max_gap_s: 0.05
      allow_reorder: false
      allow_duplicates: false
"""

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from . import units as u
from .scenario import ScenarioError

DEFAULT_TOPIC = "/comag/raw"
DEFAULT_MAX_GAP_S = 0.05
JITTER_LIMIT = 0.25            # of a sample interval
RATE_TOLERANCE = 1e-4          # relative; smaller differences are not resampled
UNITS = {"rad/s": 1.0, "deg/s": u.DEG, "deg/h": u.DEG_PER_HOUR}
DETRENDS = ("mean", "linear", "quadratic")
RECYCLES = ("mirror", "none")
_KEYS = {"file", "topic", "field", "channel", "axes", "level_deg_h", "units", "detrend",
         "thermal_regression", "recycle", "max_gap_s", "allow_reorder", "allow_duplicates",
         "time_source"}
AXES = ("x", "y", "z")


class ReplayError(ScenarioError):
    """The replay mapping is invalid or the raw data cannot be replayed as asked; names the problem."""


@dataclass
class ReplayReport:
    """What was read, found, removed, scaled and how the record is recycled."""
    file: str = ""
    topic: str = ""
    msgtype: str = ""
    time_source: str = ""
    n_read: int = 0
    n_samples: int = 0                  # on the uniform grid, after fixes
    t0_s: float = 0.0                   # first stamp, s (bag clock)
    duration_s: float = 0.0
    bag_rate_hz: float = 0.0
    n_out_of_order: int = 0
    out_of_order_at: list = field(default_factory=list)     # (index, t - t0 s), first 10
    reordered: bool = False
    n_duplicates: int = 0
    duplicates_at: list = field(default_factory=list)
    n_gaps: int = 0
    n_filled: int = 0
    gaps: list = field(default_factory=list)                # (t - t0 s, missing samples), first 10
    max_jitter_s: float = 0.0
    detrend: str = "linear"
    thermal_regression: bool = False
    removed: dict = field(default_factory=dict)             # field -> coefficients (users' units)
    measured_rms_deg_h: dict = field(default_factory=dict)  # after extraction (and resampling)
    level_deg_h: float | None = None
    scale: dict = field(default_factory=dict)
    imu_rate_hz: float = 0.0
    resample: tuple | None = None       # (up, down) or None
    recycle: str = "mirror"
    copies: float = 0.0                 # run length / record length
    axes: dict = field(default_factory=dict)                # axis -> (field, start offset s)

    def format(self) -> str:
        L = [f"raw data   {self.file}  topic {self.topic} ({self.msgtype}), stamps from {self.time_source}",
             f"samples    {self.n_read} read, {self.n_samples} on the grid, {self.duration_s / 3600:.3f} h "
             f"at {self.bag_rate_hz:.6g} Hz (max jitter {self.max_jitter_s * 1e6:.3g} us)"]
        L.append(f"stamps     out of order: {self.n_out_of_order}" +
                 (f" (reordered; first at {self.out_of_order_at})" if self.reordered else "") +
                 f"; duplicates: {self.n_duplicates}" +
                 (f" (dropped; first at {self.duplicates_at})" if self.n_duplicates else "") +
                 f"; gaps: {self.n_gaps}" +
                 (f" ({self.n_filled} samples interpolated; first at {self.gaps})" if self.n_gaps else ""))
        extra = " + thermal regression on cell_temperature" if self.thermal_regression else ""
        L.append(f"extracted  removed least-squares {self.detrend} trend{extra}:")
        for f_, coef in self.removed.items():
            L.append("             " + f_ + ": " + ", ".join(f"{k} {v:.4g}" for k, v in coef.items()))
        L.append("random err " + ", ".join(f"{f_} RMS {v:.4g} deg/h" for f_, v in self.measured_rms_deg_h.items()))
        if self.resample:
            L.append(f"resampled  {self.bag_rate_hz:.6g} Hz -> {self.imu_rate_hz:.6g} Hz "
                     f"(up {self.resample[0]}, down {self.resample[1]})")
        if self.level_deg_h is not None:
            L.append(f"scaled     to RMS {self.level_deg_h:.4g} deg/h: " +
                     ", ".join(f"{f_} x {v:.4g}" for f_, v in self.scale.items()))
        L.append(f"recycled   {self.recycle}: the run uses {self.copies:.3g} record length(s)")
        L.append("axes       " + ", ".join(f"{a} <- {f_} (+{off:.0f} s)" for a, (f_, off) in self.axes.items()))
        return "\n".join(L)


# ---------------------------------------------------------------- config

def _bool(cfg, key, default):
    v = cfg.get(key, default)
    if not isinstance(v, bool):
        raise ReplayError(f"replay.{key}: expected true or false, got {v!r}")
    return v


def parse_config(cfg: dict | None) -> dict:
    """Validate a ``replay:`` mapping; returns a normalised dict (SI where it matters)."""
    if not isinstance(cfg, dict):
        raise ReplayError(f"replay: expected a mapping, got {type(cfg).__name__}")
    unknown = set(cfg) - _KEYS
    if unknown:
        raise ReplayError(f"replay: unknown key(s) {sorted(unknown)}; allowed: {sorted(_KEYS)}")
    if not cfg.get("file"):
        raise ReplayError("replay.file: the raw-data bag is required")
    out = {"file": str(cfg["file"]), "topic": str(cfg.get("topic", DEFAULT_TOPIC)),
           "field": cfg.get("field"), "channel": cfg.get("channel"), "axes": cfg.get("axes")}
    if out["channel"] is not None and out["channel"] not in AXES:
        raise ReplayError(f"replay.channel: must be x, y or z, got {out['channel']!r}")
    level = cfg.get("level_deg_h")
    out["level_deg_h"] = None if level is None else _non_negative(cfg, "level_deg_h", level,
                                                                  f"must be >= 0, got {level!r}")
    out["units"] = _choice(cfg, "units", "rad/s", sorted(UNITS))
    out["detrend"] = _choice(cfg, "detrend", "linear", DETRENDS)
    out["recycle"] = _choice(cfg, "recycle", "mirror", RECYCLES)
    out["max_gap_s"] = _non_negative(cfg, "max_gap_s", cfg.get("max_gap_s", DEFAULT_MAX_GAP_S), "must be >= 0")
    for key in ("thermal_regression", "allow_reorder", "allow_duplicates"):
        out[key] = _bool(cfg, key, False)
    ts = cfg.get("time_source", "auto")
    if ts not in ("auto", "header", "log"):
        raise ReplayError(f"replay.time_source: {ts!r} is not one of auto, header, log")
    out["time_source"] = ts
    return out


def _non_negative(cfg, key, value, problem):
    """A finite number >= 0 for replay.<key>; ``problem`` completes the message otherwise."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ReplayError(f"replay.{key}: expected a number, got {cfg.get(key)!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise ReplayError(f"replay.{key}: {problem}")
    return value


def _choice(cfg, key, default, allowed):
    value = cfg.get(key, default)
    if value not in allowed:
        raise ReplayError(f"replay.{key}: {value!r} is not one of {allowed}")
    return value


# ---------------------------------------------------------------- steps

@dataclass
class Grid:
    """Result of :func:`check_timestamps`."""
    order: np.ndarray        # indices of the kept samples, in time order
    k: np.ndarray            # their grid indices (0 ... n-1, increasing, may skip)
    dt: float
    t0_ns: int


REPLAY_OPTIONS = {"allow_reorder": "replay.allow_reorder: true", "allow_duplicates": "replay.allow_duplicates: true",
                  "max_gap_s": "replay.max_gap_s"}


def check_timestamps(t_ns: np.ndarray, *, allow_reorder: bool = False, allow_duplicates: bool = False,
                     max_gap_s: float = DEFAULT_MAX_GAP_S, report: ReplayReport | None = None,
                     what: str = "raw data", options: dict | None = None) -> Grid:
    """Detect out-of-order stamps, duplicates, jitter and gaps (see module docstring).

    Returns a :class:`Grid`; fills ``report`` (a :class:`ReplayReport`).  Raises
    :class:`ReplayError` for anything not allowed; its hint names the caller's ``options``
    (default: the scenario's ``replay:`` keys, :data:`REPLAY_OPTIONS`).
    """
    opt = dict(REPLAY_OPTIONS, **(options or {}))
    rep = report if report is not None else ReplayReport()
    t_ns = np.asarray(t_ns, np.int64)
    n = t_ns.shape[0]
    rep.n_read = n
    if n < 16:
        raise ReplayError(f"{what}: only {n} samples; need at least 16")
    t_rel = (t_ns - t_ns.min()).astype(np.float64) * 1e-9
    d = np.diff(t_ns)
    back = np.flatnonzero(d < 0) + 1
    rep.n_out_of_order = int(back.size)
    rep.out_of_order_at = [(int(i), round(float(t_rel[i]), 6)) for i in back[:10]]
    if back.size:
        if not allow_reorder:
            raise ReplayError(f"{what}: {back.size} time stamp(s) out of order, first at sample "
                              f"{back[0]} (t = {t_rel[back[0]]:.6f} s); set {opt['allow_reorder']} "
                              f"to sort the samples by time stamp")
        order = np.argsort(t_ns, kind="stable")
        rep.reordered = True
    else:
        order = np.arange(n)
    ts = t_ns[order]
    t0 = int(ts[0])
    x = (ts - t0).astype(np.float64) * 1e-9
    dx = np.diff(x)
    pos = dx[dx > 0]
    if pos.size == 0:
        raise ReplayError(f"{what}: all time stamps are equal")
    dt0 = float(np.median(pos))
    k0 = np.rint(x / dt0).astype(np.int64)
    # least-squares dt over the unique grid points (absorbs a constant clock-rate offset)
    keep0 = np.concatenate([[True], np.diff(k0) > 0])
    kk, xx = k0[keep0], x[keep0]
    dt = float(np.dot(kk - kk.mean(), xx - xx.mean()) / np.dot(kk - kk.mean(), kk - kk.mean())) \
        if kk[-1] > 0 else dt0
    k = np.rint(x / dt).astype(np.int64)
    dup = np.flatnonzero(np.diff(k) == 0) + 1
    rep.n_duplicates = int(dup.size)
    rep.duplicates_at = [(int(order[i]), round(float(x[i]), 6)) for i in dup[:10]]
    if dup.size:
        if not allow_duplicates:
            raise ReplayError(f"{what}: {dup.size} duplicate time stamp(s) (two samples within half a "
                              f"sample interval), first at t = {x[dup[0]]:.6f} s; set "
                              f"{opt['allow_duplicates']} to keep the first of each")
        keep = np.ones(k.shape[0], bool)
        keep[dup] = False
        order, k, x = order[keep], k[keep], x[keep]
    jitter = np.abs(x - k * dt)
    rep.max_jitter_s = float(jitter.max())
    if rep.max_jitter_s > JITTER_LIMIT * dt:
        i = int(np.argmax(jitter))
        raise ReplayError(f"{what}: time stamps are not uniformly sampled: the sample at t = {x[i]:.6f} s "
                          f"is {jitter[i] * 1e3:.3g} ms off the {1 / dt:.6g} Hz grid (limit {JITTER_LIMIT} "
                          f"sample intervals)")
    step = np.diff(k)
    gap_i = np.flatnonzero(step > 1)
    missing = step[gap_i] - 1
    rep.n_gaps = int(gap_i.size)
    rep.n_filled = int(missing.sum())
    rep.gaps = [(round(float(x[i]), 6), int(m)) for i, m in zip(gap_i[:10], missing[:10], strict=True)]
    if gap_i.size:
        worst = int(np.argmax(missing))
        if missing[worst] * dt > max_gap_s + 0.5 * dt:
            i = gap_i[worst]
            raise ReplayError(f"{what}: gap of {missing[worst]} sample(s) ({missing[worst] * dt:.4g} s) after "
                              f"t = {x[i]:.6f} s; gaps up to {opt['max_gap_s']} = {max_gap_s} s are filled by "
                              f"interpolation, longer ones are refused ({gap_i.size} gap(s) in all)")
    rep.t0_s = t0 * 1e-9
    rep.bag_rate_hz = 1.0 / dt
    rep.n_samples = int(k[-1] + 1)
    rep.duration_s = rep.n_samples * dt
    return Grid(order=order, k=k, dt=dt, t0_ns=t0)


def check_finite(values: np.ndarray, what: str, option: str) -> None:
    """ReplayError naming the NaN / inf in a field (a field nothing measured, e.g. one that
    ``ssins raw import`` had no column for, is NaN); ``option`` is how to choose other fields."""
    bad = ~np.isfinite(np.asarray(values, np.float64))
    if bad.any():
        i = int(np.argmax(bad))
        raise ReplayError(f"{what}: {int(bad.sum())} of {bad.size} values are NaN or inf (first at sample {i}); "
                          f"a field that was not measured? choose the fields with {option}")


def to_grid(values: np.ndarray, grid: Grid) -> np.ndarray:
    """Values on the full uniform grid 0 .. k[-1]; gaps linearly interpolated."""
    v = np.asarray(values, np.float64)[grid.order]
    n = int(grid.k[-1] + 1)
    if grid.k.shape[0] == n:
        return v
    return np.interp(np.arange(n), grid.k, v)


def extract_random_error(y: np.ndarray, dt: float, detrend: str = "linear",
                         regressors: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, dict[str, float]]:
    """Subtract the least-squares fit of [1, t, (t^2), regressors...] from ``y``.

    ``regressors``: ``{name: array}`` (e.g. cell temperature), centred before
    the fit.  Returns ``(e, coefficients)``, coefficients in SI per unit of
    the regressor (t in s): ``mean``, ``slope``, ``quad``, ``<name>``.
    The fit uses centred and scaled columns (normal equations, well
    conditioned for millions of samples).
    """
    if detrend not in DETRENDS:
        raise ReplayError(f"detrend: {detrend!r} is not one of {DETRENDS}")
    y = np.asarray(y, np.float64)
    n = y.shape[0]
    half = 0.5 * (n - 1) * dt if n > 1 else 1.0
    tau = (np.arange(n) * dt - half) / half                 # [-1, 1]
    cols, names, scales = [np.ones(n)], ["mean"], [1.0]
    if detrend in ("linear", "quadratic"):
        cols.append(tau)
        names.append("slope")
        scales.append(1.0 / half)
    if detrend == "quadratic":
        cols.append(tau * tau - np.mean(tau * tau))
        names.append("quad")
        scales.append(1.0 / half ** 2)
    for name, r in (regressors or {}).items():
        r = np.asarray(r, np.float64)
        c = r - r.mean()
        s = float(np.std(c))
        if s == 0:
            continue
        cols.append(c / s)
        names.append(name)
        scales.append(1.0 / s)
    A = np.stack(cols)                 # (k, n)
    G = A @ A.T
    b = A @ y
    coef = np.linalg.solve(G, b)
    e = y - coef @ A
    out = {}
    for name, c, s in zip(names, coef, scales, strict=True):
        out[name] = float(c * s)
    return e, out


def rms(e: np.ndarray) -> float:
    e = np.asarray(e, np.float64)
    return float(np.sqrt(np.dot(e, e) / e.shape[0])) if e.size else 0.0


def scale_to_level(e: np.ndarray, level: float) -> tuple[np.ndarray, float]:
    """``(e * level / RMS(e), factor)`` -- the paper's "proportional" scaling."""
    r = rms(e)
    if r == 0:
        raise ReplayError("the extracted random error is identically zero; cannot scale it")
    f = level / r
    return e * f, f


def resample(e: np.ndarray, from_rate: float, to_rate: float) -> tuple[np.ndarray, tuple[int, int] | None]:
    """``(e at to_rate, (up, down) or None)``: resample_poly for a rational rate ratio."""
    ratio = to_rate / from_rate
    if abs(ratio - 1.0) <= RATE_TOLERANCE:
        return e, None
    frac = Fraction(ratio).limit_denominator(1000)
    if abs(float(frac) / ratio - 1.0) > RATE_TOLERANCE:
        raise ReplayError(f"cannot resample {from_rate:.6g} Hz to {to_rate:.6g} Hz: the ratio is not "
                          f"close to a fraction with denominator <= 1000")
    from scipy.signal import resample_poly  # here, not at import: scipy.signal costs ~1 s
    return resample_poly(e, frac.numerator, frac.denominator), (frac.numerator, frac.denominator)


def mirror_index(i: np.ndarray, n: int) -> np.ndarray:
    """Index into a record of n samples for global sample numbers ``i`` (mirror recycling)."""
    i = np.asarray(i, np.int64)
    if n == 1:
        return np.zeros_like(i)
    p = 2 * n - 2
    j = np.mod(i, p)
    return np.where(j < n, j, p - j)


class ReplayNoise:
    """The ``extra_gyro_noise(chunk, n_samples)`` callable of :func:`core.batch.run`.

    ``series``: ``{axis: (e rad/s at the IMU rate, start offset in samples)}``;
    returns drift samples delta_omega_d^p = -e (n_samples, 3) for chunk
    ``chunk`` (samples chunk * n_samples ...), recycled as configured.
    """
    chunk_samples: int                  # the chunk length it serves (set by bags.replay)

    def __init__(self, series: dict[str, tuple[np.ndarray, int]], imu_rate: float, recycle: str = "mirror",
                 report: ReplayReport | None = None) -> None:
        self.series = series
        self.imu_rate = float(imu_rate)
        self.recycle = recycle
        self.report = report

    def samples(self, i0: int, n: int) -> np.ndarray:
        out = np.zeros((n, 3))
        i = i0 + np.arange(n, dtype=np.int64)
        for a, (e, off) in self.series.items():
            m = e.shape[0]
            if self.recycle == "mirror":
                idx = mirror_index(i + off, m)
            else:
                if i0 + n + off > m:
                    raise ReplayError(f"raw-data record ({m / self.imu_rate / 3600:.3g} h) is shorter than the "
                                      f"run; set replay.recycle: mirror")
                idx = i + off
            out[:, AXES.index(a)] = -e[idx]
        return out

    def __call__(self, chunk: int, n_samples: int) -> np.ndarray:
        return self.samples(int(chunk) * int(n_samples), int(n_samples))
