"""Sect. 3.2: comagnetometer bandwidth and measurement mode against platform stability, isolation, navigation.

For every (mode, bandwidth) the servo is designed for that sensor (the highest
loop frequency with the design margins, servo.design_loop_hz) and then:

1. margins of the discrete loop (servo.margins);
2. ``method="full"`` (default): the servo-on batch engine for the whole
   navigation duration (batch.run_platform, at the servo rate): isolation
   error (stable-element residual |theta_res| rms / max after the settling
   time), saturation, the attitude knowledge error psi(t) (navigation computer
   vs true stable element) and the navigation error at 24 h and 168 h; the
   platform's drift is the least-squares slope of psi (``drift_deg_h``), its
   random walk D the structure function of what is left;
3. ``method="window"`` (fast, approximate): the servo-on engine for
   ``window_s`` only, with and without the read-out noise; drift d = slope of
   psi without noise, D from the noise-driven part; navigation from the
   ideal-servo batch engine with d (x/y part turning at Earth rate about z_p,
   as the whole gimbal geometry does for a vehicle holding station) and D
   added to the error model.  This assumes the platform's drift stationary;
   with Coulomb friction it is not (it wanders over hours): measured for the
   10-Hz rate-mode row, the 24-h radial error is 0.37 nmile from a 1-h window
   and 0.20 nmile from the full run.

Also: the loop the 100-Hz sensor allows (``reference_hz``) run with every
other bandwidth (does the prototype's 10 Hz carry the loop a platform needs?),
and a saturation test (the sea state at a caged sensor, and a severe sea at
the 10-Hz design).
"""

import copy
import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..core import batch, comagnetometer, earth, platform, scenario, servo, trajectory, units

DEFAULT_BANDWIDTHS = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
DEFAULT_MODES = ("rate", "angle")
ROW_KEYS = ("bandwidth_hz", "mode", "phase_margin_deg", "gain_margin_db", "isolation_rms_arcsec",
            "isolation_max_arcsec", "drift_deg_h", "max_radial_nmi_24h", "max_radial_nmi_168h")


@dataclass
class StudyOptions:
    bandwidths: tuple = DEFAULT_BANDWIDTHS
    modes: tuple = DEFAULT_MODES
    window_s: float = 3600.0           # servo-on window (s) of method "window"
    hours: float = 168.0               # navigation duration
    full: bool = True                  # method "full": the servo on for the whole duration (else "window")
    nav_imu_rate_hz: float = 200.0     # IMU rate of the extension runs (the servo's errors are rate-independent)
    reference_hz: float = 100.0        # the sensor whose loop is tried with all bandwidths
    severe_roll_deg: float = 30.0      # saturation test, closed loop
    severe_period_s: float = 6.0


@dataclass
class Row:
    bandwidth_hz: float
    mode: str
    loop_hz: float = math.nan
    crossover_hz: float = math.nan
    phase_margin_deg: float = math.nan
    gain_margin_db: float = math.nan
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

    def as_dict(self):
        d = {k: getattr(self, k) for k in ROW_KEYS}
        d.update(loop_hz=self.loop_hz, crossover_hz=self.crossover_hz,
                 random_walk_deg_sqrt_h=self.random_walk_deg_sqrt_h,
                 max_residual_rate_deg_s=self.max_residual_rate_deg_s, saturated_samples=self.saturated_samples,
                 status=self.status)
        return {k: _json_number(v) for k, v in d.items()}


@dataclass
class StudyResult:
    scenario: object
    options: StudyOptions
    rows: list
    reference_loop_hz: float
    reference_rows: list               # (bandwidth, LoopMargins) of the reference loop
    saturation: dict
    loops: list                        # (label, servo.AxisLoop) for the Bode plot

    def as_dict(self):
        o = self.options
        return {"rows": [r.as_dict() for r in self.rows],
                "conditions": describe_conditions(self.scenario, o),
                "reference_loop": {"designed_for_hz": o.reference_hz, "loop_hz": _json_number(self.reference_loop_hz),
                                   "rows": [{"bandwidth_hz": bw, "phase_margin_deg": _json_number(m.phase_margin_deg),
                                             "gain_margin_db": _json_number(m.gain_margin_db), "stable": m.stable}
                                            for bw, m in self.reference_rows]},
                "saturation": {k: _json_number(v) if isinstance(v, float) else v for k, v in self.saturation.items()}}


def _json_number(v):
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def describe_conditions(scn, options):
    t = scn.trajectory
    p = scn.raw.get("platform") or {}
    return {"latitude_deg": math.degrees(t.L0), "speed_mps": t.speed,
            "sea_state": {"roll_deg": math.degrees(t.roll_amp), "roll_period_s": t.roll_period,
                          "pitch_deg": math.degrees(t.pitch_amp), "pitch_period_s": t.pitch_period,
                          "yaw_deg": math.degrees(t.yaw_amp), "yaw_period_s": t.yaw_period},
            "servo_rate_hz": scn.imu_rate, "command_delay_samples": scn.platform.command_delay_samples,
            "window_s": options.window_s, "hours": options.hours, "full": options.full,
            "platform": p, "errors": scn.raw.get("errors") or {}}


def _platform_mapping(scn, mode, bandwidth_hz, loop_hz="auto"):
    raw = copy.deepcopy(scn.raw.get("platform") or {})
    raw.setdefault("comagnetometer", {}).update(mode=mode, bandwidth_hz=bandwidth_hz)
    raw.setdefault("servo", {})["loop_hz"] = loop_hz
    return raw


def _with_platform(scn, cfg, hours):
    base = scn.with_changes(platform=None, duration_h=hours)
    return replace(base, platform=cfg)


def random_walk(t, x):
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


def slope(t, x):
    A = np.column_stack([t, np.ones_like(t)])
    return np.linalg.lstsq(A, x, rcond=None)[0][0]


def _nav(scn, d_vec, t_ref, D, hours, imu_rate):
    """Ideal-servo navigation with the platform's drift d (rad/s, at time t_ref, x/y part turning at Earth
    rate about z_p) and random walk D (rad/sqrt(s)) added to the scenario's errors."""
    errors = copy.deepcopy(scn.raw.get("errors") or {})
    g = errors.setdefault("gyro", {})
    bias = np.broadcast_to(np.asarray(g.get("bias_deg_h", 0.0), float), (3,)).copy()
    bias[2] += d_vec[2] / units.DEG_PER_HOUR
    g["bias_deg_h"] = bias.tolist()
    g["arw_deg_sqrt_h"] = math.hypot(float(g.get("arw_deg_sqrt_h", 0.0)), D / units.DEG_PER_SQRT_HOUR)
    nav_scn = scn.with_changes(platform=None, errors=errors, duration_h=hours, imu_rate_hz=imu_rate)
    dt = 1.0 / imu_rate

    def turning_drift(chunk, n):
        a = earth.OMEGA_IE * ((chunk * n + np.arange(n) + 0.5) * dt - t_ref)
        c, s = np.cos(a), np.sin(a)
        return np.column_stack([c * d_vec[0] - s * d_vec[1], s * d_vec[0] + c * d_vec[1], np.zeros(n)])

    return batch.run(nav_scn, extra_gyro_noise=turning_drift if np.any(d_vec[:2]) else None)


def _radial_figures(res):
    radial = np.hypot(res.lat_err_nmi, res.lon_err_nmi)
    first = res.t <= 24.0 * units.HOUR + 1e-9
    return float(np.max(radial[first])) if np.any(first) else math.nan, float(np.max(radial))


def run_row(scn, mode, bandwidth_hz, options, progress=None):
    """One (mode, bandwidth) of the study: a :class:`Row`, and the platform config (None without a design)."""
    row = Row(bandwidth_hz=float(bandwidth_hz), mode=mode)
    try:
        cfg = scenario.platform_from_mapping(_platform_mapping(scn, mode, bandwidth_hz), scn.imu_rate)
    except scenario.ScenarioError as exc:
        row.status = f"no stable design: {exc}"
        return row, None
    m = platform.loop_margins(cfg)
    row.loop_hz, row.crossover_hz = cfg.servo.loop_hz, m.crossover_hz
    row.phase_margin_deg, row.gain_margin_db = m.phase_margin_deg, m.gain_margin_db
    hours = options.hours if options.full else options.window_s / units.HOUR
    try:
        res = batch.run_platform(_with_platform(scn, cfg, hours), progress=progress,
                                 knowledge_every_s=60.0 if options.full else 10.0)
        det = None if options.full or cfg.sensor.noise == 0 else \
            batch.run_platform(_with_platform(scn, platform.replace_sensor(cfg, noise=0.0), hours))
    except platform.PlatformDivergence as exc:
        row.status = f"diverged: {exc}"
        return row, cfg
    p = res.platform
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
        psi_det = det.platform.knowledge_error if det is not None else psi
        d_vec = slope(t[settle], psi_det[settle])
        x = psi - psi_det
    D = random_walk(t[settle], x[settle]) if det is not None or options.full else 0.0
    row.drift_deg_h = float(np.linalg.norm(d_vec) / units.DEG_PER_HOUR)
    row.random_walk_deg_sqrt_h = D / units.DEG_PER_SQRT_HOUR if math.isfinite(D) else D
    if not options.full and options.hours > 0:
        t_mid = 0.5 * (t[settle][0] + t[settle][-1])
        nav = _nav(scn, d_vec, t_mid, D if math.isfinite(D) else 0.0, options.hours, options.nav_imu_rate_hz)
        row.max_radial_nmi_24h, row.max_radial_nmi_168h = _radial_figures(nav)
        row.series["nav"] = (nav.t, np.hypot(nav.lat_err_nmi, nav.lon_err_nmi))
    if options.hours < 168.0 - 1e-9:
        row.max_radial_nmi_168h = math.nan
    if options.hours < 24.0 - 1e-9:
        row.max_radial_nmi_24h = math.nan
    row.series["knowledge"] = (t, np.linalg.norm(psi if options.full else x, axis=1), D)
    return row, cfg


def reference_loop(scn, options):
    """The loop designed for the ``reference_hz`` sensor (rate mode), and its margins with every bandwidth."""
    cfg = scenario.platform_from_mapping(_platform_mapping(scn, "rate", options.reference_hz), scn.imu_rate)
    out = []
    for bw in options.bandwidths:
        out.append((bw, platform.loop_margins(platform.replace_sensor(cfg, bandwidth_hz=float(bw)))))
    return cfg.servo.loop_hz, out


def saturation_test(scn, options, seconds=60.0):
    """The sea state at a caged comagnetometer (rate and angle mode), and a severe sea at the 10-Hz design."""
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
    out = {"seconds": seconds, "peak_hull_rate_deg_s": float(np.max(np.abs(w)) / units.DEG)}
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
        cfg = scenario.platform_from_mapping(_platform_mapping(scn, "rate", 10.0), scn.imu_rate)
        res = batch.run_platform(_with_platform(severe, cfg, 120.0 / units.HOUR))
        out["severe_sea_result"] = (f"ran 120 s: max residual rate {res.platform.max_residual_rate / units.DEG:.3g} "
                                    f"deg/s, {res.platform.saturated_samples} saturated samples, isolation max "
                                    f"{res.platform.isolation_max_arcsec:.3g} arcsec")
    except platform.PlatformError as exc:
        out["severe_sea_result"] = f"stopped: {exc}"
    return out


def run_bandwidth_study(scn, options=None, progress=None):
    """The whole study on base scenario ``scn`` (it must have a ``platform:`` section)."""
    options = options or StudyOptions()
    if scn.platform is None:
        raise scenario.ScenarioError("study bandwidth: the scenario has no platform: section")
    rows, loops = [], []
    total = len(options.modes) * len(options.bandwidths)
    for i, mode in enumerate(options.modes):
        for j, bw in enumerate(options.bandwidths):
            if progress is not None:
                progress(f"{mode} mode, {bw:g} Hz", (i * len(options.bandwidths) + j) / total)
            sub = None
            if progress is not None:
                done = (i * len(options.bandwidths) + j) / total

                def sub(fr, label=f"{mode} mode, {bw:g} Hz", done=done):
                    progress(label, done + fr / total)
            row, cfg = run_row(scn, mode, bw, options, sub)
            rows.append(row)
            if cfg is not None:
                loops.append((f"{mode} {bw:g} Hz (loop {cfg.servo.loop_hz:.3g} Hz)",
                              servo.AxisLoop(cfg.plant.inertia[0], cfg.plant.viscous_friction, cfg.sensor,
                                             cfg.servo, cfg.dt, cfg.command_delay_samples)))
    ref_hz, ref_rows = reference_loop(scn, options)
    sat = saturation_test(scn, options)
    if progress is not None:
        progress("done", 1.0)
    return StudyResult(scenario=scn, options=options, rows=rows, reference_loop_hz=ref_hz, reference_rows=ref_rows,
                       saturation=sat, loops=loops)


def _f(v, fmt):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def format_table(result):
    """The study as text: the row table, the reference-loop margins, the saturation test."""
    o = result.options
    c = describe_conditions(result.scenario, o)
    ss = c["sea_state"]
    how = "servo on for the whole run" if o.full else f"servo-on window {o.window_s:g} s + extension"
    lines = [(f"sea state: roll {ss['roll_deg']:g} deg / {ss['roll_period_s']:g} s, pitch {ss['pitch_deg']:g} deg / "
              f"{ss['pitch_period_s']:g} s, yaw {ss['yaw_deg']:g} deg / {ss['yaw_period_s']:g} s; "
              f"{c['speed_mps']:g} m/s at {c['latitude_deg']:g} deg N; servo {c['servo_rate_hz']:g} Hz, command delay "
              f"{c['command_delay_samples']} sample(s); {how}, navigation {o.hours:g} h"),
             (f"{'mode':5s} {'bw Hz':>6s} {'loop Hz':>7s} {'xover':>6s} {'PM deg':>6s} {'GM dB':>6s} "
              f"{'iso rms':>8s} {'iso max':>8s} {'drift deg/h':>11s} {'RW deg/rt-h':>11s} {'24h nmi':>8s} "
              f"{'168h nmi':>8s}  status")]
    for r in result.rows:
        lines.append(f"{r.mode:5s} {r.bandwidth_hz:6g} {_f(r.loop_hz, '7.3g')} {_f(r.crossover_hz, '6.3g')} "
                     f"{_f(r.phase_margin_deg, '6.1f')} {_f(r.gain_margin_db, '6.1f')} "
                     f"{_f(r.isolation_rms_arcsec, '8.3g')} {_f(r.isolation_max_arcsec, '8.3g')} "
                     f"{_f(r.drift_deg_h, '11.2e')} {_f(r.random_walk_deg_sqrt_h, '11.2e')} "
                     f"{_f(r.max_radial_nmi_24h, '8.4f')} {_f(r.max_radial_nmi_168h, '8.4f')}  "
                     f"{r.status if len(r.status) < 100 else r.status[:97] + '...'}")
    lines.append("isolation = stable-element residual |theta_res| (arcsec) after settle; drift = |slope| of the "
                 "attitude knowledge error (platform vs navigation computer); RW = random walk of the rest"
                 + ("" if o.full else " (window method: drift without read-out noise, RW from the noise)"))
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
