"""Scenario files (YAML, users' units) -> validated SI :class:`Scenario`.

Example (all keys optional except where noted)::

    name: default
    start: {latitude_deg: 40.0, longitude_deg: 116.3, altitude_m: -100.0}
    motion: {speed_mps: 0.0, course_deg: 0.0, roll_amp_deg: 0.0, pitch_amp_deg: 0.0,
             yaw_amp_deg: 0.0, wave_period_s: 10.0,
             roll_period_s: 10.0, pitch_period_s: 10.0, yaw_period_s: 10.0,   # default wave_period_s
             manoeuvres: [{at_s: 600, turn_deg: 90, turn_rate_deg_s: 1.0},
                          {at_s: 900, speed_mps: 8.0, accel_mps2: 0.05}]}
    duration_h: 168.0
    imu_rate_hz: 200.0
    nav_rate_hz: 10.0
    output_interval_s: 60.0
    seed: 1
    damping: {vertical: true, vertical_tau_s: 100.0, horizontal: false, horizontal_zeta: 0.1}
    errors: {...}            # see errors.from_config
    replay: {...}            # optional raw-data replay, see replay.py
    platform: {...}          # optional four-gimbal platform model (:func:`platform_from_mapping`)
"""

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import comagnetometer as cm
from . import errors as errmod
from . import platform as pf
from . import servo as sv
from . import units as u
from .mechanization import Damping
from .trajectory import Manoeuvre, Trajectory


class ScenarioError(ValueError):
    """A scenario file or mapping is invalid; the message names the key."""


_TOP = {"name", "start", "motion", "duration_h", "imu_rate_hz", "nav_rate_hz",
        "output_interval_s", "seed", "damping", "errors", "replay", "platform", "description"}


@dataclass
class Scenario:
    name: str
    trajectory: Trajectory
    duration: float            # s
    imu_rate: float            # Hz
    nav_rate: float            # Hz
    output_interval: float     # s
    seed: int
    damping: Damping
    errors: errmod.ErrorModel
    replay: dict | None = None
    raw: dict = field(default_factory=dict)    # the mapping it came from, users' units
    platform: pf.PlatformConfig | None = None    # or None: the single-inertia servo / ideal batch servo

    @property
    def samples_per_nav(self) -> int:
        return round(self.imu_rate / self.nav_rate)

    @property
    def nav_per_output(self) -> int:
        return round(self.output_interval * self.nav_rate)

    @property
    def n_nav(self) -> int:
        return round(self.duration * self.nav_rate)

    @property
    def n_samples(self) -> int:
        """IMU samples of the run: whole navigation steps (what the simulator publishes)."""
        return self.n_nav * self.samples_per_nav

    def with_changes(self, **changes: Any) -> "Scenario":
        """A new scenario from this one's mapping with top-level keys replaced (users' units)."""
        raw = copy.deepcopy(self.raw)
        raw.update(changes)
        return from_mapping(raw)


def _num(d, key, default, where, positive=False):
    val = d.get(key, default)
    try:
        val = float(val)
    except (TypeError, ValueError, OverflowError):      # OverflowError: an integer beyond any float
        raise ScenarioError(f"{where}{key}: expected a number, got {val!r}") from None
    if not np.isfinite(val):
        raise ScenarioError(f"{where}{key}: must be finite, got {val!r}")
    if positive and val <= 0:
        raise ScenarioError(f"{where}{key}: must be > 0, got {val!r}")
    return val


def _section(d, key, allowed, where=""):
    sec = d.get(key) or {}
    if not isinstance(sec, dict):
        raise ScenarioError(f"{where}{key}: expected a mapping, got {sec!r}")
    unknown = set(sec) - allowed
    if unknown:
        raise ScenarioError(f"{where}{key}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    return sec


def _nonneg(d, key, default, where):
    val = _num(d, key, default, where)
    if val < 0:
        raise ScenarioError(f"{where}{key}: must be >= 0, got {val!r}")
    return val


def _vec3(d, key, default, where):
    val = d.get(key, default)
    try:
        arr = np.broadcast_to(np.asarray(val, dtype=float), (3,)).copy() if np.ndim(val) == 0 \
            else np.asarray(val, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,):
        raise ScenarioError(f"{where}{key}: expected a number or a list of 3 numbers, got {val!r}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{where}{key}: values must be finite, got {val!r}")
    return arr


def _bool(d, key, default, where):
    val = d.get(key, default)
    if not isinstance(val, bool):
        raise ScenarioError(f"{where}{key}: expected true or false, got {val!r}")
    return val


def _choice(d, key, default, choices, where):
    val = d.get(key, default)
    if val not in choices:
        raise ScenarioError(f"{where}{key}: {val!r} is not one of {list(choices)}")
    return val


def _manoeuvres(motion, speed):
    """``motion.manoeuvres``: turns {at_s, turn_deg, turn_rate_deg_s} and speed changes {at_s, speed_mps,
    accel_mps2} (the new speed), in any order."""
    items = motion.get("manoeuvres") or []
    if not isinstance(items, list):
        raise ScenarioError(f"motion.manoeuvres: expected a list, got {items!r}")
    out = []
    parsed = []
    for i, m in enumerate(items):
        where = f"motion.manoeuvres[{i}]."
        if not isinstance(m, dict):
            raise ScenarioError(f"motion.manoeuvres[{i}]: expected a mapping, got {m!r}")
        keys = set(m)
        if keys == {"at_s", "turn_deg", "turn_rate_deg_s"}:
            rate = _num(m, "turn_rate_deg_s", None, where, positive=True)
            if rate < 1e-3:
                raise ScenarioError(f"{where}turn_rate_deg_s: must be >= 0.001, got {rate!r}")
            parsed.append(("turn", _nonneg(m, "at_s", None, where), _num(m, "turn_deg", None, where) * u.DEG,
                           rate * u.DEG))
        elif keys == {"at_s", "speed_mps", "accel_mps2"}:
            parsed.append(("speed", _nonneg(m, "at_s", None, where), _num(m, "speed_mps", None, where),
                           _num(m, "accel_mps2", None, where, positive=True)))
        else:
            raise ScenarioError(f"motion.manoeuvres[{i}]: expected keys {{at_s, turn_deg, turn_rate_deg_s}} "
                                f"or {{at_s, speed_mps, accel_mps2}}, got {sorted(keys)}")
    v = speed
    for kind, t, value, rate in sorted(parsed, key=lambda x: x[1]):
        if kind == "speed":
            value, v = value - v, value
        if value != 0.0:
            out.append(Manoeuvre(kind, t, value, rate))
    return tuple(out)


_PLATFORM_KEYS = {"gimbals", "inertia_kg_m2", "viscous_friction_nms", "coulomb_friction_nm",
                  "coulomb_width_deg_s", "torquer_limit_nm", "unbalance_kg_m", "disturbance_nm",
                  "outer_gain_per_s", "outer_rate_limit_deg_s", "settle_s", "comagnetometer", "servo", "monitor"}
_COMAG_KEYS = {"mode", "bandwidth_hz", "damping", "range_deg_s", "range_deg", "rate_noise_deg_sqrt_h",
               "angle_noise_arcsec_sqrt_hz", "bias_deg_h", "bias_arcsec", "scale_factor_ppm",
               "crosstalk_polar", "crosstalk_equator"}
_SERVO_KEYS = {"loop_hz", "zeta", "integral_ratio", "derivative_filter_hz", "command_delay_samples",
               "min_phase_margin_deg", "min_gain_margin_db", "design_phase_margin_deg", "design_gain_margin_db"}
_MONITOR_KEYS = {"enabled", "max_angle_arcsec", "lock_limit_deg", "max_saturated_s", "max_torquer_saturated_s"}


def platform_from_mapping(raw: dict | None, sample_rate_hz: float) -> pf.PlatformConfig | None:
    """The ``platform:`` section (users' units) -> :class:`platform.PlatformConfig` (SI), loop checked.

    Example (all keys optional; these are the defaults)::

        platform:
          gimbals: 4                   # 4: redundant outer gimbal; 3: outer locked
          inertia_kg_m2: [0.1, 0.1, 0.1]
          viscous_friction_nms: 0.005  # per bearing
          coulomb_friction_nm: 0.02    # per bearing
          coulomb_width_deg_s: 0.00057 # Coulomb friction linear within +-width
          torquer_limit_nm: 2.0
          unbalance_kg_m: [0, 0, 0]    # m r_cg, p-frame: torque -(m r) x f^p
          disturbance_nm: [0, 0, 0]
          outer_gain_per_s: 2.0
          outer_rate_limit_deg_s: 28.6
          settle_s: 60.0               # isolation statistics start after this
          comagnetometer:
            mode: rate                 # rate | angle (Sect. 3.2)
            bandwidth_hz: 10.0         # Eq. (2) -3 dB; "ideal" for none
            damping: 0.7
            range_deg_s: 5.0           # rate mode (prototype +-5 deg/s)
            range_deg: 1.0             # angle mode
            rate_noise_deg_sqrt_h: 0.0 # rate-mode read-out white noise (integrates)
            angle_noise_arcsec_sqrt_hz: 0.0
            bias_deg_h: 0.0            # rate-mode read-out bias; bias_arcsec in angle mode
            scale_factor_ppm: [0, 0, 0]
            crosstalk_polar: 0.0       # Eq. (3) kappa
            crosstalk_equator: 0.0
          servo:
            loop_hz: 1.0               # or auto: highest with the design margins
            zeta: 0.7
            integral_ratio: 0.1
            derivative_filter_hz: 0    # angle mode; 0 = min(10 loop_hz, 0.3 rate)
            command_delay_samples: 1
            min_phase_margin_deg: 30   # refused below (check_loop)
            min_gain_margin_db: 6
            design_phase_margin_deg: 45    # targets of loop_hz: auto
            design_gain_margin_db: 10
          monitor:
            enabled: true
            max_angle_arcsec: 3600
            lock_limit_deg: 85         # |inner gimbal| beyond this: gimbal lock
            max_saturated_s: 0.0
            max_torquer_saturated_s: 1.0
    """
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ScenarioError(f"platform: expected a mapping, got {raw!r}")
    w = "platform."
    _section({"platform": raw}, "platform", _PLATFORM_KEYS)
    gimbals = raw.get("gimbals", 4)
    if gimbals not in (3, 4) or isinstance(gimbals, bool):
        raise ScenarioError(f"platform.gimbals: must be 3 or 4, got {gimbals!r}")
    inertia = _vec3(raw, "inertia_kg_m2", 0.1, w)
    if np.any(inertia <= 0):
        raise ScenarioError(f"platform.inertia_kg_m2: must be > 0, got {raw.get('inertia_kg_m2')!r}")
    plant = pf.GimbalPlant(
        gimbals=int(gimbals), inertia=tuple(inertia),
        viscous_friction=_nonneg(raw, "viscous_friction_nms", 0.005, w),
        coulomb_friction=_nonneg(raw, "coulomb_friction_nm", 0.02, w),
        coulomb_width=_num(raw, "coulomb_width_deg_s", 1e-5 / u.DEG, w, positive=True) * u.DEG,
        torquer_limit=_num(raw, "torquer_limit_nm", 2.0, w, positive=True),
        unbalance=tuple(_vec3(raw, "unbalance_kg_m", 0.0, w)),
        disturbance=tuple(_vec3(raw, "disturbance_nm", 0.0, w)),
        outer_gain=_num(raw, "outer_gain_per_s", 2.0, w, positive=True),
        outer_rate_limit=_num(raw, "outer_rate_limit_deg_s", 0.5 / u.DEG, w, positive=True) * u.DEG)
    c = _section(raw, "comagnetometer", _COMAG_KEYS, w)
    wc = w + "comagnetometer."
    mode = _choice(c, "mode", "rate", cm.MODES, wc)
    bw = c.get("bandwidth_hz", cm.PROTOTYPE_BANDWIDTH_HZ)
    bw = math.inf if bw in ("ideal", "inf") else _num(c, "bandwidth_hz", bw, wc, positive=True)
    zeta = _num(c, "damping", 0.7, wc, positive=True)
    if zeta >= 2.0:
        raise ScenarioError(f"{wc}damping: must be < 2, got {zeta!r}")
    if mode == "rate":
        rng = _num(c, "range_deg_s", cm.PROTOTYPE_RANGE / u.DEG, wc, positive=True) * u.DEG
        noise = _nonneg(c, "rate_noise_deg_sqrt_h", 0.0, wc) * u.DEG_PER_SQRT_HOUR
        bias = _vec3(c, "bias_deg_h", 0.0, wc) * u.DEG_PER_HOUR
    else:
        rng = _num(c, "range_deg", cm.DEFAULT_ANGLE_RANGE / u.DEG, wc, positive=True) * u.DEG
        noise = _nonneg(c, "angle_noise_arcsec_sqrt_hz", 0.0, wc) * u.ARCSEC
        bias = _vec3(c, "bias_arcsec", 0.0, wc) * u.ARCSEC
    sensor = cm.Comagnetometer(mode=mode, bandwidth_hz=bw, zeta=zeta, range=rng, noise=noise, bias=tuple(bias),
                               scale_factor=tuple(_vec3(c, "scale_factor_ppm", 0.0, wc) * u.PPM),
                               crosstalk_polar=_num(c, "crosstalk_polar", 0.0, wc),
                               crosstalk_equator=_num(c, "crosstalk_equator", 0.0, wc))
    sd = _section(raw, "servo", _SERVO_KEYS, w)
    ws = w + "servo."
    delay = sd.get("command_delay_samples", 1)
    if isinstance(delay, bool) or not isinstance(delay, int) or delay < 1:
        raise ScenarioError(f"{ws}command_delay_samples: expected an integer >= 1, got {delay!r}")
    design = sv.ServoDesign(loop_hz=1.0, zeta=_num(sd, "zeta", 0.7, ws, positive=True),
                            integral_ratio=_nonneg(sd, "integral_ratio", 0.1, ws),
                            derivative_filter_hz=_nonneg(sd, "derivative_filter_hz", 0.0, ws))
    mon = _section(raw, "monitor", _MONITOR_KEYS, w)
    wm = w + "monitor."
    lock = _num(mon, "lock_limit_deg", 85.0, wm, positive=True)
    if lock >= 90.0:
        raise ScenarioError(f"{wm}lock_limit_deg: must be < 90, got {lock!r}")
    monitor = pf.MonitorLimits(enabled=_bool(mon, "enabled", True, wm),
                               max_angle=_num(mon, "max_angle_arcsec", 3600.0, wm, positive=True) * u.ARCSEC,
                               min_lock_metric=math.cos(math.radians(lock)),
                               max_saturated_s=_nonneg(mon, "max_saturated_s", 0.0, wm),
                               max_torquer_saturated_s=_nonneg(mon, "max_torquer_saturated_s", 1.0, wm))
    cfg = pf.PlatformConfig(plant=plant, sensor=sensor, servo=design, sample_rate_hz=float(sample_rate_hz),
                            command_delay_samples=delay,
                            min_phase_margin_deg=_num(sd, "min_phase_margin_deg", 30.0, ws),
                            min_gain_margin_db=_num(sd, "min_gain_margin_db", 6.0, ws),
                            monitor=monitor, settle_s=_nonneg(raw, "settle_s", 60.0, w))
    loop = sd.get("loop_hz", 1.0)
    if loop == "auto":
        pm = _num(sd, "design_phase_margin_deg", 45.0, ws, positive=True)
        gm = _num(sd, "design_gain_margin_db", 10.0, ws, positive=True)
        found = sv.design_loop_hz(inertia, plant.viscous_friction, sensor, design, cfg.dt, delay, pm, gm)
        if found is None:
            raise ScenarioError(f"{ws}loop_hz: auto: no loop frequency gives {pm:g} deg / {gm:g} dB margins "
                                f"({pf.describe(cfg)}, command delay {delay} samples)")
        loop = found
    else:
        loop = _num(sd, "loop_hz", 1.0, ws, positive=True)
    cfg = pf.replace_servo(cfg, loop_hz=loop)
    try:
        pf.check_loop(cfg, delay / cfg.sample_rate_hz)
    except pf.PlatformError as exc:
        raise ScenarioError(f"platform: {exc}") from None
    return cfg


def _trajectory(start, motion, lat):
    wave = _num(motion, "wave_period_s", 10.0, "motion.", positive=True)
    speed = _num(motion, "speed_mps", 0.0, "motion.")
    manoeuvres = _manoeuvres(motion, speed)
    try:
        return Trajectory(
            L0=lat * u.DEG, lam0=_num(start, "longitude_deg", 116.3, "start.") * u.DEG,
            h0=_num(start, "altitude_m", 0.0, "start."), speed=speed,
            course=_num(motion, "course_deg", 0.0, "motion.") * u.DEG,
            roll_amp=_num(motion, "roll_amp_deg", 0.0, "motion.") * u.DEG,
            pitch_amp=_num(motion, "pitch_amp_deg", 0.0, "motion.") * u.DEG,
            yaw_amp=_num(motion, "yaw_amp_deg", 0.0, "motion.") * u.DEG,
            wave_period=wave,
            roll_period=_num(motion, "roll_period_s", wave, "motion.", positive=True),
            pitch_period=_num(motion, "pitch_period_s", wave, "motion.", positive=True),
            yaw_period=_num(motion, "yaw_period_s", wave, "motion.", positive=True),
            manoeuvres=manoeuvres)
    except ValueError as exc:          # overlapping manoeuvres
        raise ScenarioError(f"motion.manoeuvres: {exc}") from None


def from_mapping(raw: dict) -> Scenario:
    """Validate a scenario mapping and convert it to SI."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"scenario: expected a mapping, got {type(raw).__name__}")
    unknown = set(raw) - _TOP
    if unknown:
        raise ScenarioError(f"scenario: unknown key(s) {sorted(unknown)}; allowed: {sorted(_TOP)}")
    start = _section(raw, "start", {"latitude_deg", "longitude_deg", "altitude_m"})
    motion = _section(raw, "motion", {"speed_mps", "course_deg", "roll_amp_deg", "pitch_amp_deg",
                                      "yaw_amp_deg", "wave_period_s", "roll_period_s", "pitch_period_s",
                                      "yaw_period_s", "manoeuvres"})
    damp = _section(raw, "damping", {"vertical", "vertical_tau_s", "horizontal", "horizontal_zeta"})
    lat = _num(start, "latitude_deg", 40.0, "start.")
    if not -89.0 <= lat <= 89.0:
        raise ScenarioError(f"start.latitude_deg: {lat} is outside [-89, 89]")
    traj = _trajectory(start, motion, lat)
    imu_rate = _num(raw, "imu_rate_hz", 200.0, "", positive=True)
    nav_rate = _num(raw, "nav_rate_hz", 10.0, "", positive=True)
    ratio = imu_rate / nav_rate
    if not (math.isfinite(ratio) and math.isfinite(600.0 * imu_rate)):      # round() below would overflow
        raise ScenarioError(f"imu_rate_hz ({imu_rate:g}) / nav_rate_hz ({nav_rate:g}): beyond any rate")
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ScenarioError(f"imu_rate_hz ({imu_rate}) must be a whole multiple of nav_rate_hz ({nav_rate})")
    if abs(600.0 * imu_rate - round(600.0 * imu_rate)) > 1e-6:
        raise ScenarioError(f"imu_rate_hz ({imu_rate}) must give a whole number of samples in 600 s")
    out_iv = _num(raw, "output_interval_s", 60.0, "", positive=True)
    if abs(out_iv * nav_rate - round(out_iv * nav_rate)) > 1e-9 or round(out_iv * nav_rate) < 1:
        raise ScenarioError(f"output_interval_s ({out_iv}) must be a whole number of navigation steps")
    duration = _num(raw, "duration_h", 1.0, "", positive=True) * u.HOUR
    if not math.isfinite(duration):
        raise ScenarioError(f"duration_h: {raw.get('duration_h')!r} h is beyond any run")
    if duration * nav_rate < 1.0 - 1e-9:
        raise ScenarioError(f"duration_h ({duration / u.HOUR:g} h = {duration:g} s) is shorter than one "
                            f"navigation step (1 / nav_rate_hz = {1.0 / nav_rate:g} s)")
    seed = raw.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"seed: expected a whole number >= 0, got {seed!r}")
    damping = Damping(vertical=bool(damp.get("vertical", True)),
                      vertical_tau=_num(damp, "vertical_tau_s", 100.0, "damping.", positive=True),
                      horizontal=bool(damp.get("horizontal", False)),
                      horizontal_zeta=_num(damp, "horizontal_zeta", 0.1, "damping.", positive=True))
    try:
        errors = errmod.from_config(raw.get("errors"))
    except errmod.ErrorModelError as exc:
        raise ScenarioError(str(exc)) from None
    replay = raw.get("replay")
    if replay is not None and not isinstance(replay, dict):
        raise ScenarioError("replay: expected a mapping")
    platform = platform_from_mapping(raw.get("platform"), imu_rate)
    return Scenario(name=str(raw.get("name", "scenario")), trajectory=traj, duration=duration,
                    imu_rate=imu_rate, nav_rate=nav_rate, output_interval=out_iv, seed=seed,
                    damping=damping, errors=errors, replay=replay, raw=copy.deepcopy(raw), platform=platform)


def load(path: str | Path) -> Scenario:
    """Load and validate a scenario: a YAML file, or the name of a shipped one (``default``, ``paper_168h`` ...).

    Files that are not UTF-8 text (binary, Latin-1), larger than ``checks.MAX_YAML_BYTES``, nested too
    deeply or not YAML raise ScenarioError naming the file, as an invalid mapping does.
    """
    from .. import checks
    from ..resources import scenario_path, shipped_scenarios
    where = scenario_path(path)
    try:
        exists = where.exists()
    except (OSError, ValueError):
        exists = True                     # let the reader name the problem (a name too long ...)
    if not exists:
        raise ScenarioError(f"cannot read scenario file {where}: no such file; the shipped scenarios, by name: "
                            + ", ".join(shipped_scenarios()))
    try:
        raw = checks.read_yaml(where, "scenario file")
    except checks.InputError as exc:
        raise ScenarioError(str(exc)) from None
    return from_mapping(raw)


def loads(text: str | bytes) -> Scenario:
    """Validate a scenario given as YAML text or bytes (as stored in a bag), checked as :func:`load` checks files."""
    from .. import checks
    try:
        raw = checks.load_yaml(checks.decode_text(text, "scenario text", checks.MAX_YAML_BYTES), "scenario text")
    except checks.InputError as exc:
        raise ScenarioError(str(exc)) from None
    return from_mapping(raw)
