"""Sect. 3.2: comagnetometer bandwidth and measurement mode against platform stability, isolation, navigation.

For every (mode, bandwidth) the servo is designed for that sensor with the
delays a digital servo has (:func:`design_row`): the continuous plant and the
Eq. (2) sensor discretised exactly with a zero-order hold on the torque
(servo.SampledLoop), plus ``computation_delay_samples`` samples between the
sample a command is computed from and the sample it is applied at (default 1:
read at tick k, compute, write at tick k + 1: what a digital servo with a
deterministic output time does; 0 would be a command out at the instant of
its own measurement).  The loop is the highest loop frequency with the
target margins (phase, upper and lower gain, see servo.LoopMargins), and the
row reports those margins and the delay margin.  Then:

1. ``method="window"`` (default, fast): the servo-on batch engine for
   ``window_s`` only, with and without the read-out noise; drift d = slope of
   psi (navigation computer vs true stable element) without noise, D from the
   noise-driven part; navigation from the ideal-servo batch engine with d (x/y
   part turning at Earth rate about z_p, as the whole gimbal geometry does for
   a vehicle holding station) and D added to the error model.  This assumes
   the platform's drift stationary; with Coulomb friction it is not (it
   wanders over hours).
2. ``method="full"`` (slow: minutes per row and hour): the servo-on batch
   engine for the whole navigation duration; drift = least-squares slope of
   psi, D the structure function of what is left.

The time-domain runs use the batch engine's plant (platform.plant_step) with
``command_delay_samples`` = 1 + the computation delay: its hold and
semi-implicit integration give it half a sample of phase lead over the exact
model, so the margins of the table (exact model) are the ones that count.
Rows run in parallel (``workers`` threads; the numba kernels release the GIL).

Also: the loop the 100-Hz sensor allows (``reference_hz``) run with every
other bandwidth (does the prototype's 10 Hz carry the loop a platform needs?),
and a saturation test (the sea state at a caged sensor, and a severe sea at
the 10-Hz design).
"""

import copy
import json
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np

from ..core import batch, comagnetometer, earth, platform, scenario, servo, trajectory, units

DEFAULT_BANDWIDTHS = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
DEFAULT_MODES = ("rate", "angle")
ROW_KEYS = ("bandwidth_hz", "mode", "loop_hz", "crossover_hz", "phase_margin_deg", "gain_margin_db",
            "lower_gain_margin_db", "delay_margin_ms", "isolation_rms_arcsec", "isolation_max_arcsec",
            "drift_deg_h", "random_walk_deg_sqrt_h", "max_radial_nmi_24h", "max_radial_nmi_168h", "status")
# CPU cost on this project's 2-core machine (idle), for the up-front estimate; the progress line measures
SERVO_SAMPLE_CPU_S = 2.0e-6        # one servo-on sample of batch.run_platform
NAV_HOUR_CPU_S = 0.012             # one hour of the ideal-servo extension at 1 Hz
DESIGN_CPU_S = 1.5                 # the loop design of one row


@dataclass
class StudyOptions:
    bandwidths: tuple = DEFAULT_BANDWIDTHS
    modes: tuple = DEFAULT_MODES
    window_s: float = 3600.0           # servo-on window (s) of method "window"
    hours: float = 168.0               # navigation duration
    full: bool = False                 # method "full": the servo on for the whole duration (else "window")
    nav_rate_hz: float = 1.0           # IMU and navigation rate of the extension runs (see _nav)
    reference_hz: float = 100.0        # the sensor whose loop is tried with all bandwidths
    severe_roll_deg: float = 30.0      # saturation test, closed loop
    severe_period_s: float = 6.0
    computation_delay_samples: int = 1   # see the module docstring
    phase_margin_deg: float = 45.0     # design targets of every row's loop
    gain_margin_db: float = 10.0       # upper
    lower_gain_margin_db: float = 10.0  # the gain may also fall by this much
    workers: int = 2                   # rows in parallel

    def check(self) -> "StudyOptions":
        if not (isinstance(self.computation_delay_samples, int) and self.computation_delay_samples >= 0):
            raise ValueError(f"computation delay must be a whole number >= 0 of samples, "
                             f"got {self.computation_delay_samples!r}")
        if not self.workers >= 1:
            raise ValueError(f"workers must be >= 1, got {self.workers!r}")
        return self

    def targets(self) -> str:
        return (f"phase margin >= {self.phase_margin_deg:g} deg, gain margin >= +{self.gain_margin_db:g} dB and "
                f"<= -{self.lower_gain_margin_db:g} dB")


@dataclass
class Row:
    bandwidth_hz: float
    mode: str
    loop_hz: float = math.nan
    crossover_hz: float = math.nan
    phase_margin_deg: float = math.nan
    gain_margin_db: float = math.nan
    lower_gain_margin_db: float = math.nan
    delay_margin_ms: float = math.nan
    isolation_rms_arcsec: float = math.nan
    isolation_max_arcsec: float = math.nan
    drift_deg_h: float = math.nan
    random_walk_deg_sqrt_h: float = math.nan
    max_radial_nmi_24h: float = math.nan
    max_radial_nmi_168h: float = math.nan
    max_residual_rate_deg_s: float = math.nan
    saturated_samples: int = 0
    status: str = "ok"
    series: dict = field(default_factory=dict, repr=False)    # for the plots

    def set_margins(self, m: servo.LoopMargins) -> None:
        self.crossover_hz, self.phase_margin_deg = m.crossover_hz, m.phase_margin_deg
        self.gain_margin_db, self.lower_gain_margin_db = m.gain_margin_db, m.lower_gain_margin_db
        self.delay_margin_ms = 1e3 * m.delay_margin_s

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ROW_KEYS}
        d.update(max_residual_rate_deg_s=self.max_residual_rate_deg_s, saturated_samples=self.saturated_samples)
        return {k: _json_number(v) for k, v in d.items()}


@dataclass
class StudyResult:
    scenario: scenario.Scenario
    options: StudyOptions
    rows: list
    reference_config: platform.PlatformConfig | None  # the loop designed for options.reference_hz (or None)
    reference_rows: list               # (bandwidth, LoopMargins) of the reference loop
    saturation: dict
    loops: list                        # (label, servo.SampledLoop) for the Bode plot
    seconds: float = math.nan          # wall time of the study

    @property
    def reference_loop_hz(self) -> float:
        return self.reference_config.servo.loop_hz if self.reference_config is not None else math.nan

    def as_dict(self) -> dict:
        o = self.options
        return {"kind": "bandwidth", "scenario": self.scenario.name, "method": "full" if o.full else "window",
                "computation_delay_samples": o.computation_delay_samples, "design_targets": o.targets(),
                "design": {"phase_margin_deg": o.phase_margin_deg, "gain_margin_db": o.gain_margin_db,
                           "lower_gain_margin_db": o.lower_gain_margin_db},
                "seconds": _json_number(self.seconds), "rows": [r.as_dict() for r in self.rows],
                "conditions": describe_conditions(self.scenario, o),
                "reference_loop": {"designed_for_hz": o.reference_hz, "loop_hz": _json_number(self.reference_loop_hz),
                                   "rows": [margins_dict(bw, m) for bw, m in self.reference_rows]},
                "saturation": {k: _json_number(v) if isinstance(v, float) else v for k, v in self.saturation.items()},
                "plots": []}


def margins_dict(bandwidth_hz: float, m: servo.LoopMargins) -> dict:
    return {"bandwidth_hz": bandwidth_hz, "phase_margin_deg": _json_number(m.phase_margin_deg),
            "gain_margin_db": _json_number(m.gain_margin_db),
            "lower_gain_margin_db": _json_number(m.lower_gain_margin_db),
            "delay_margin_ms": _json_number(1e3 * m.delay_margin_s), "stable": m.stable}


def _json_number(v):
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def describe_conditions(scn: scenario.Scenario, options: StudyOptions) -> dict:
    t = scn.trajectory
    p = scn.raw.get("platform") or {}
    return {"latitude_deg": math.degrees(t.L0), "speed_mps": t.speed,
            "sea_state": {"roll_deg": math.degrees(t.roll_amp), "roll_period_s": t.roll_period,
                          "pitch_deg": math.degrees(t.pitch_amp), "pitch_period_s": t.pitch_period,
                          "yaw_deg": math.degrees(t.yaw_amp), "yaw_period_s": t.yaw_period},
            "servo_rate_hz": scn.imu_rate, "computation_delay_samples": options.computation_delay_samples,
            "simulation_command_delay_samples": 1 + options.computation_delay_samples,
            "window_s": options.window_s, "hours": options.hours, "full": options.full,
            "seed": scn.seed, "platform": p, "errors": scn.raw.get("errors") or {}}


def _with_platform(scn, cfg, hours):
    base = scn.with_changes(platform=None, duration_h=hours)
    return replace(base, platform=cfg)


class NoDesign(ValueError):
    """No loop frequency meets the design targets with this sensor and these delays."""


def sampled_margins(cfg: platform.PlatformConfig, computation_delay_samples: int) -> servo.LoopMargins:
    """servo.LoopMargins of ``cfg``'s loop as a digital servo runs it (servo.SampledLoop, worst axis)."""
    return servo.margins(cfg.plant.inertia, cfg.plant.viscous_friction, cfg.sensor, cfg.servo, cfg.dt,
                         computation_delay_samples, model=servo.SampledLoop)


@lru_cache(maxsize=16)
def _row_base(mode, imu_rate, platform_json):
    """The scenario's platform in ``mode``: its sensor's mode-dependent fields (range, noise, bias) as the
    scenario gives them, parsed with an ideal sensor and a slow loop (always accepted)."""
    raw = json.loads(platform_json)
    raw.setdefault("comagnetometer", {}).update(mode=mode, bandwidth_hz="ideal")
    raw.setdefault("servo", {})["loop_hz"] = 1.0
    return scenario.platform_from_mapping(raw, imu_rate)


def design_row(scn: scenario.Scenario, mode: str, bandwidth_hz: float,
               options: StudyOptions) -> platform.PlatformConfig:
    """The platform config of one row: the scenario's plant and servo law, the (mode, bandwidth) sensor, the
    highest loop frequency with ``options``' margins in the exact model with its computation delay, and the
    batch engine's command delay 1 + that delay.  Raises :class:`NoDesign` or scenario.ScenarioError."""
    base = platform.replace_sensor(_row_base(mode, scn.imu_rate, json.dumps(scn.raw.get("platform") or {})),
                                   bandwidth_hz=float(bandwidth_hz))
    d = options.computation_delay_samples
    loop = servo.design_loop_hz(base.plant.inertia, base.plant.viscous_friction, base.sensor, base.servo, base.dt,
                                d, options.phase_margin_deg, options.gain_margin_db, model=servo.SampledLoop,
                                min_lower_gain_margin_db=options.lower_gain_margin_db)
    if loop is None:
        raise NoDesign(f"no loop frequency gives {options.targets()} with a {d}-sample computation delay")
    return replace(platform.replace_servo(base, loop_hz=loop), command_delay_samples=1 + d)


def random_walk(t: np.ndarray, x: np.ndarray) -> float:
    """D (rad/sqrt(s)) of x(t) (n, 3, uniform t): structure function E|x(t + tau) - x(t)|^2 / 3 = D^2 tau + c
    fitted over lags up to half the record (a bounded process gives D ~ 0, a random walk its density)."""
    n = len(t)
    if n < 8:
        return math.nan
    lags = np.unique(np.geomspace(1, n // 2, 20).astype(int))
    S = np.array([np.mean((x[k:] - x[:-k]) ** 2) for k in lags])
    tau = lags * (t[1] - t[0])
    D2 = np.linalg.lstsq(np.column_stack([tau, np.ones_like(tau)]), S, rcond=None)[0][0]
    return float(math.sqrt(max(D2, 0.0)))


def slope(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    A = np.column_stack([t, np.ones_like(t)])
    return np.linalg.lstsq(A, x, rcond=None)[0][0]


def _nav(scn, d_vec, t_ref, D, hours, rate_hz):
    """Ideal-servo navigation with the platform's drift d (rad/s, at time t_ref, x/y part turning at Earth
    rate about z_p) and random walk D (rad/sqrt(s)) added to the scenario's errors; IMU and navigation at
    ``rate_hz`` (the white-noise sums per step are exact at any rate; the drift is smooth)."""
    errors = copy.deepcopy(scn.raw.get("errors") or {})
    g = errors.setdefault("gyro", {})
    bias = np.broadcast_to(np.asarray(g.get("bias_deg_h", 0.0), float), (3,)).copy()
    bias[2] += d_vec[2] / units.DEG_PER_HOUR
    g["bias_deg_h"] = bias.tolist()
    g["arw_deg_sqrt_h"] = math.hypot(float(g.get("arw_deg_sqrt_h", 0.0)), D / units.DEG_PER_SQRT_HOUR)
    nav_scn = scn.with_changes(platform=None, errors=errors, duration_h=hours, imu_rate_hz=rate_hz, nav_rate_hz=rate_hz)
    dt = 1.0 / rate_hz

    def turning_drift(chunk, n):
        a = earth.OMEGA_IE * ((chunk * n + np.arange(n) + 0.5) * dt - t_ref)
        c, s = np.cos(a), np.sin(a)
        return np.column_stack([c * d_vec[0] - s * d_vec[1], s * d_vec[0] + c * d_vec[1], np.zeros(n)])

    return batch.run(nav_scn, extra_gyro_noise=turning_drift if np.any(d_vec[:2]) else None)


def _radial_figures(res):
    radial = np.hypot(res.lat_err_nmi, res.lon_err_nmi)
    first = res.t <= 24.0 * units.HOUR + 1e-9
    return float(np.max(radial[first])) if np.any(first) else math.nan, float(np.max(radial))


def run_row(scn: scenario.Scenario, mode: str, bandwidth_hz: float, options: StudyOptions,
            progress: Callable | None = None) -> tuple:
    """One (mode, bandwidth) of the study: a :class:`Row`, and the platform config (None without a design)."""
    row = Row(bandwidth_hz=float(bandwidth_hz), mode=mode)
    try:
        cfg = design_row(scn, mode, bandwidth_hz, options)
    except (NoDesign, scenario.ScenarioError) as exc:
        row.status = f"no design: {exc}"
        return row, None
    row.loop_hz = cfg.servo.loop_hz
    row.set_margins(sampled_margins(cfg, options.computation_delay_samples))
    hours = options.hours if options.full else options.window_s / units.HOUR

    def part(lo, hi):                   # progress of one of the row's runs as a slice of the row's
        return None if progress is None else (lambda fr: progress(lo + (hi - lo) * fr))

    try:
        res = batch.run_platform(_with_platform(scn, cfg, hours), progress=part(0.0, 0.45 if not options.full else 1),
                                 knowledge_every_s=_knowledge_every(options))
        det = None if options.full or cfg.sensor.noise == 0 else \
            batch.run_platform(_with_platform(scn, platform.replace_sensor(cfg, noise=0.0), hours),
                               progress=part(0.45, 0.9))
    except platform.PlatformDivergence as exc:
        row.status = f"diverged: {exc}"
        return row, cfg
    p = res.platform
    assert p is not None                # run_platform's statistics
    row.isolation_rms_arcsec, row.isolation_max_arcsec = p.isolation_rms_arcsec, p.isolation_max_arcsec
    row.max_residual_rate_deg_s = p.max_residual_rate / units.DEG
    row.saturated_samples = p.saturated_samples
    t, psi = p.knowledge_t, p.knowledge_error
    settle = t >= cfg.settle_s
    if options.full:
        d_vec = slope(t[settle], psi[settle])
        x = psi - np.outer(t, d_vec)
        row.max_radial_nmi_24h, row.max_radial_nmi_168h = _radial_figures(res)
        row.series["nav"] = (res.t, np.hypot(res.lat_err_nmi, res.lon_err_nmi))
    else:
        psi_det = det.platform.knowledge_error if det is not None and det.platform is not None else psi
        d_vec = slope(t[settle], psi_det[settle])
        x = psi - psi_det
    D = random_walk(t[settle], x[settle]) if det is not None or options.full else 0.0
    row.drift_deg_h = float(np.linalg.norm(d_vec) / units.DEG_PER_HOUR)
    row.random_walk_deg_sqrt_h = D / units.DEG_PER_SQRT_HOUR if math.isfinite(D) else D
    if not options.full and options.hours > 0:
        t_mid = 0.5 * (t[settle][0] + t[settle][-1])
        nav = _nav(scn, d_vec, t_mid, D if math.isfinite(D) else 0.0, options.hours, options.nav_rate_hz)
        row.max_radial_nmi_24h, row.max_radial_nmi_168h = _radial_figures(nav)
        row.series["nav"] = (nav.t, np.hypot(nav.lat_err_nmi, nav.lon_err_nmi))
    if options.hours < 168.0 - 1e-9:
        row.max_radial_nmi_168h = math.nan
    if options.hours < 24.0 - 1e-9:
        row.max_radial_nmi_24h = math.nan
    row.series["knowledge"] = (t, np.linalg.norm(psi if options.full else x, axis=1), D)
    return row, cfg


def reference_loop(scn: scenario.Scenario, options: StudyOptions) -> tuple:
    """The loop designed for the ``reference_hz`` sensor (rate mode): its config (None without a design) and
    its margins with every bandwidth."""
    try:
        cfg = design_row(scn, "rate", options.reference_hz, options)
    except (NoDesign, scenario.ScenarioError):
        return None, []
    d = options.computation_delay_samples
    return cfg, [(bw, sampled_margins(platform.replace_sensor(cfg, bandwidth_hz=float(bw)), d))
                 for bw in options.bandwidths]


def saturation_test(scn: scenario.Scenario, options: StudyOptions,
                    design_10hz: platform.PlatformConfig | None = None, seconds: float = 60.0) -> dict:
    """The sea state at a caged comagnetometer (rate and angle mode), and a severe sea at the 10-Hz rate-mode
    design (``design_10hz``, the row's platform config; designed here if None)."""
    traj = scn.trajectory
    dt = 1.0 / scn.imu_rate
    n = int(seconds * scn.imu_rate)
    hp, seg = traj.hull_params(), traj.segments
    C, w, work = np.empty((3, 3)), np.empty((n, 3)), np.empty((3, 3, 3))
    C0 = np.empty((3, 3))
    trajectory.hull_state(0.0, hp, seg, C0, np.empty(3), work)
    ang = np.empty((n, 3))
    for k in range(n):
        trajectory.hull_state((k + 0.5) * dt, hp, seg, C, w[k], work)
        M = C0.T @ C
        ang[k] = 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    out: dict[str, Any] = {"seconds": seconds, "peak_hull_rate_deg_s": float(np.max(np.abs(w)) / units.DEG)}
    p = scn.raw.get("platform", {}).get("comagnetometer", {})
    for mode, signal, rng in (("rate", w, p.get("range_deg_s", 5.0) * units.DEG),
                              ("angle", ang, p.get("range_deg", 1.0) * units.DEG)):
        s = comagnetometer.Comagnetometer(mode=mode, bandwidth_hz=10.0, range=rng)
        prm = s.params(dt)
        x, y, zero = np.zeros(6), np.empty(3), np.zeros(3)
        sat, outp = 0, np.empty((n, 3))
        for k in range(n):
            sat += comagnetometer.sensor_step(prm, x, signal[k], zero, y) > 0
            outp[k] = y
        if mode == "rate":
            err = np.cumsum((outp - signal) * dt, axis=0)        # what the servo would integrate
            out["caged_rate_saturated_fraction"] = sat / n
            out["caged_rate_attitude_error_deg"] = float(np.linalg.norm(err[-1]) / units.DEG)
        else:
            err = outp - signal
            out["caged_angle_saturated_fraction"] = sat / n
            out["caged_angle_max_error_deg"] = float(np.max(np.linalg.norm(err, axis=1)) / units.DEG)
            out["caged_angle_final_error_deg"] = float(np.linalg.norm(err[-1]) / units.DEG)
    motion = dict(scn.raw.get("motion") or {}, roll_amp_deg=options.severe_roll_deg,
                  roll_period_s=options.severe_period_s)
    severe = scn.with_changes(motion=motion)
    out["severe_sea"] = f"roll {options.severe_roll_deg:g} deg, period {options.severe_period_s:g} s"
    try:
        cfg = design_10hz or design_row(scn, "rate", 10.0, options)
        p = batch.run_platform(_with_platform(severe, cfg, 120.0 / units.HOUR)).platform
        assert p is not None                # run_platform's statistics
        out["severe_sea_result"] = (f"ran 120 s: max residual rate {p.max_residual_rate / units.DEG:.3g} "
                                    f"deg/s, {p.saturated_samples} saturated samples, isolation max "
                                    f"{p.isolation_max_arcsec:.3g} arcsec")
    except (NoDesign, platform.PlatformError) as exc:
        out["severe_sea_result"] = f"stopped: {exc}"
    return out


def row_cost_s(options: StudyOptions, sample_rate_hz: float) -> float:
    """Expected CPU seconds of one row on this project's machine (idle): the up-front estimate."""
    servo_s = options.hours * units.HOUR if options.full else 2.0 * options.window_s
    nav_h = 0.0 if options.full else options.hours
    return DESIGN_CPU_S + servo_s * sample_rate_hz * SERVO_SAMPLE_CPU_S + nav_h * NAV_HOUR_CPU_S


def estimate_seconds(scn: scenario.Scenario, options: StudyOptions) -> float:
    """Wall-time estimate of the whole study with ``options.workers`` parallel rows (idle machine)."""
    n = len(options.modes) * len(options.bandwidths)
    return math.ceil(n / options.workers) * row_cost_s(options, scn.imu_rate) + 2 * DESIGN_CPU_S


def _knowledge_every(options: StudyOptions) -> float:
    """Seconds between the stable element's knowledge-error samples of a row's run."""
    return 60.0 if options.full else 10.0


def check_span(scn: scenario.Scenario, options: StudyOptions) -> None:
    """ScenarioError unless each row's servo-on span leaves two knowledge samples after the platform's
    ``settle_s`` (the drift is a slope over them); a scenario without a platform is refused by the study."""
    if scn.platform is None:
        return
    span_s = options.hours * units.HOUR if options.full else options.window_s
    least_s = scn.platform.settle_s + 2 * _knowledge_every(options)
    if span_s < least_s:
        what = f"--hours {options.hours:g}" if options.full else f"--window-s {options.window_s:g}"
        raise scenario.ScenarioError(f"study bandwidth: {what} leaves too few knowledge samples after the platform's "
                                     f"settle_s ({scn.platform.settle_s:g} s): give at least {least_s:g} s")


def run_bandwidth_study(scn: scenario.Scenario, options: StudyOptions | None = None,
                        progress: Callable | None = None) -> StudyResult:
    """The whole study on base scenario ``scn`` (it must have a ``platform:`` section).

    ``progress(label, fraction)`` is called from the worker threads (serialised here)."""
    options = (options or StudyOptions()).check()
    if scn.platform is None:
        raise scenario.ScenarioError("study bandwidth: the scenario has no platform: section")
    check_span(scn, options)
    t0 = time.perf_counter()
    jobs = [(mode, bw) for mode in options.modes for bw in options.bandwidths]
    done = [0.0] * len(jobs)
    lock = threading.Lock()

    def report(i, label, fraction):
        if progress is not None:
            with lock:
                done[i] = fraction
                progress(label, sum(done) / len(jobs))

    def one(i):
        mode, bw = jobs[i]
        label = f"{mode} mode, {bw:g} Hz"
        report(i, label, 0.0)
        row, cfg = run_row(scn, mode, bw, options, lambda fr: report(i, label, fr))
        report(i, label, 1.0)
        return row, cfg

    with ThreadPoolExecutor(max_workers=options.workers) as pool:
        results = list(pool.map(one, range(len(jobs))))
    rows = [r for r, _ in results]
    loops = [(f"{r.mode} {r.bandwidth_hz:g} Hz (loop {cfg.servo.loop_hz:.3g} Hz)",
              servo.SampledLoop(cfg.plant.inertia[0], cfg.plant.viscous_friction, cfg.sensor, cfg.servo, cfg.dt,
                                options.computation_delay_samples))
             for r, cfg in results if cfg is not None]
    ref_cfg, ref_rows = reference_loop(scn, options)
    sat = saturation_test(scn, options, next((cfg for r, cfg in results if cfg is not None and r.mode == "rate"
                                              and r.bandwidth_hz == 10.0), None))
    if progress is not None:
        progress("done", 1.0)
    return StudyResult(scenario=scn, options=options, rows=rows, reference_config=ref_cfg, reference_rows=ref_rows,
                       saturation=sat, loops=loops, seconds=time.perf_counter() - t0)


def _f(v, fmt):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _lower(v):
    return "none" if v == -math.inf else _f(v, "6.1f")


def format_table(result: StudyResult) -> str:
    """The study as text: the row table, the reference-loop margins, the saturation test."""
    o = result.options
    c = describe_conditions(result.scenario, o)
    ss = c["sea_state"]
    how = "servo on for the whole run" if o.full else f"servo-on window {o.window_s:g} s + extension"
    lines = [(f"sea state: roll {ss['roll_deg']:g} deg / {ss['roll_period_s']:g} s, pitch {ss['pitch_deg']:g} deg / "
              f"{ss['pitch_period_s']:g} s, yaw {ss['yaw_deg']:g} deg / {ss['yaw_period_s']:g} s; "
              f"{c['speed_mps']:g} m/s at {c['latitude_deg']:g} deg N; servo {c['servo_rate_hz']:g} Hz, zero-order "
              f"hold + {o.computation_delay_samples} sample(s) of computation delay; loops designed for "
              f"{o.targets()}; {how}, navigation {o.hours:g} h"),
             (f"{'mode':5s} {'bw Hz':>6s} {'loop Hz':>7s} {'xover':>6s} {'PM deg':>6s} {'GM dB':>6s} {'GMlo dB':>7s} "
              f"{'DM ms':>6s} {'iso rms':>8s} {'iso max':>8s} {'drift deg/h':>11s} {'RW deg/rt-h':>11s} "
              f"{'24h nmi':>8s} {'168h nmi':>8s}  status")]
    for r in result.rows:
        lines.append(f"{r.mode:5s} {r.bandwidth_hz:6g} {_f(r.loop_hz, '7.3g')} {_f(r.crossover_hz, '6.3g')} "
                     f"{_f(r.phase_margin_deg, '6.1f')} {_f(r.gain_margin_db, '6.1f')} "
                     f"{_lower(r.lower_gain_margin_db):>7s} {_f(r.delay_margin_ms, '6.2f')} "
                     f"{_f(r.isolation_rms_arcsec, '8.3g')} {_f(r.isolation_max_arcsec, '8.3g')} "
                     f"{_f(r.drift_deg_h, '11.2e')} {_f(r.random_walk_deg_sqrt_h, '11.2e')} "
                     f"{_f(r.max_radial_nmi_24h, '8.4f')} {_f(r.max_radial_nmi_168h, '8.4f')}  "
                     f"{r.status if len(r.status) < 100 else r.status[:97] + '...'}")
    lines.append("isolation = stable-element residual |theta_res| (arcsec) after settle; drift = |slope| of the "
                 "attitude knowledge error (platform vs navigation computer); RW = random walk of the rest"
                 + ("" if o.full else " (window method: drift without read-out noise, RW from the noise)"))
    lines.append("PM / GM / GMlo = phase margin, upper and lower gain margin, DM = delay margin (the extra delay "
                 "that uses up the phase margin)")
    lines.append(f"loop designed for the {o.reference_hz:g}-Hz sensor (loop {result.reference_loop_hz:.3g} Hz) "
                 "with each bandwidth:")
    for bw, m in result.reference_rows:
        lines.append(f"  {bw:6g} Hz: {m.describe()}")
    s = result.saturation
    lines.append(f"saturation, sea state at a caged comagnetometer (peak hull rate {s['peak_hull_rate_deg_s']:.2f} "
                 f"deg/s, {s['seconds']:g} s): rate mode saturated {100 * s['caged_rate_saturated_fraction']:.1f} % "
                 f"of the samples, integrated attitude off by {s['caged_rate_attitude_error_deg']:.3f} deg "
                 f"(accumulates); angle mode saturated {100 * s['caged_angle_saturated_fraction']:.1f} %, error "
                 f"max {s['caged_angle_max_error_deg']:.2f} deg, at the end {s['caged_angle_final_error_deg']:.3f} deg "
                 "(bounded)")
    lines.append(f"saturation, {s['severe_sea']} at the 10-Hz rate-mode design: {s['severe_sea_result']}")
    return "\n".join(lines)
