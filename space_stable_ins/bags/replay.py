"""Raw-data replay from a bag (Sect. 5.2): read the topic, then the array steps of :mod:`core.replay`.

The result is the batch engine's ``extra_gyro_noise`` and what ``bag_replay`` publishes.
"""

from collections.abc import Callable

from ..core import replay as rp
from ..core import units
from ..core.noise import CHUNK_S
from ..core.scenario import Scenario
from ..resources import expand_user
from . import reader
from .errors import MessageTypeError
from .typestore import COMAG_SAMPLE


def _axis_map(cfg, msgtype):
    """``{axis: field}`` from the config and the topic's message type."""
    axes = cfg["axes"]
    try:
        if isinstance(axes, dict):
            bad = set(axes) - set(rp.AXES)
            if bad:
                raise rp.ReplayError(f"replay.axes: unknown gyro axis {sorted(bad)}; use x, y, z")
            return {a: reader.resolve_field(msgtype, str(f)) for a, f in axes.items() if f}
        if axes is not None and not isinstance(axes, (list, tuple)):
            raise rp.ReplayError(f"replay.axes: expected a list like [x, y, z] or a mapping, got {axes!r}")
        if axes is not None and (not axes or any(a not in rp.AXES for a in axes)):
            raise rp.ReplayError(f"replay.axes: {axes!r} must list gyro axes x, y, z")
        if cfg["field"] is None and cfg["channel"] is None and msgtype == COMAG_SAMPLE:
            if axes is None:
                return {"x": "rate_x", "y": "rate_y", "z": "rate_x"}
            return {a: "rate_x" if a != "y" else "rate_y" for a in axes}
        f = reader.resolve_field(msgtype, cfg["field"], cfg["channel"])
        return {a: f for a in (axes or rp.AXES)}
    except MessageTypeError as exc:
        raise rp.ReplayError(f"replay: {exc}") from None


def check(cfg: dict) -> None:
    """Check a ``replay:`` mapping against its bag without reading the data (a launcher's start check)."""
    c = rp.parse_config(cfg)
    path = expand_user(c["file"])
    topics = reader.bag_topics(path)
    if c["topic"] not in topics:
        reader.read_series(path, c["topic"], [])         # raises TopicNotFoundError listing the topics
    _axis_map(c, topics[c["topic"]].msgtype)


def load(cfg: dict, imu_rate: float, duration: float | None = None,
         progress: Callable[[float], None] | None = None) -> rp.ReplayNoise:
    """Read, check, extract, resample, scale: returns a :class:`core.replay.ReplayNoise`.

    ``cfg``: the ``replay:`` mapping; ``imu_rate`` Hz; ``duration`` s of the
    run (for the recycling check / report).  Bag problems raise
    :class:`space_stable_ins.bags.BagError`, replay problems :class:`core.replay.ReplayError`.
    """
    c = rp.parse_config(cfg)
    rep = rp.ReplayReport(detrend=c["detrend"], thermal_regression=c["thermal_regression"],
                       level_deg_h=c["level_deg_h"], imu_rate_hz=float(imu_rate), recycle=c["recycle"])
    path = expand_user(c["file"])
    topics = reader.bag_topics(path)
    if c["topic"] not in topics:
        # let the reader raise its TopicNotFoundError with the list of topics
        reader.read_series(path, c["topic"], [])
    msgtype = topics[c["topic"]].msgtype
    amap = _axis_map(c, msgtype)
    fields = sorted(set(amap.values()))
    reg_fields = ["cell_temperature"] if c["thermal_regression"] else []
    series = reader.read_series(path, c["topic"], fields + [f for f in reg_fields if f not in fields],
                                    time_source=c["time_source"], progress=progress)
    rep.file, rep.topic, rep.msgtype, rep.time_source = str(path), c["topic"], msgtype, series.time_source
    for f in series.values:
        rp.check_finite(series.values[f], f"{path} {c['topic']} {f}", "replay.axes")
    grid = rp.check_timestamps(series.t_ns, allow_reorder=c["allow_reorder"],
                            allow_duplicates=c["allow_duplicates"], max_gap_s=c["max_gap_s"], report=rep,
                            what=f"{path} {c['topic']}")
    regs = {f: rp.to_grid(series.values[f], grid) for f in reg_fields}
    errs = {}
    for f in fields:
        y = rp.to_grid(series.values[f], grid) * rp.UNITS[c["units"]]
        e, coef = rp.extract_random_error(y, grid.dt, c["detrend"], regs)
        e, rs = rp.resample(e, 1.0 / grid.dt, imu_rate)
        rep.resample = rs
        coef_u = {"mean_deg_h": coef["mean"] / units.DEG_PER_HOUR}
        if "slope" in coef:
            coef_u["slope_deg_h_per_h"] = coef["slope"] * units.HOUR / units.DEG_PER_HOUR
        if "quad" in coef:
            coef_u["quad_deg_h_per_h2"] = coef["quad"] * units.HOUR ** 2 / units.DEG_PER_HOUR
        for r in regs:
            if r in coef:
                coef_u[f"{r}_deg_h_per_K"] = coef[r] / units.DEG_PER_HOUR
        rep.removed[f] = coef_u
        rep.measured_rms_deg_h[f] = rp.rms(e) / units.DEG_PER_HOUR
        if c["level_deg_h"] is not None:
            e, factor = rp.scale_to_level(e, c["level_deg_h"] * units.DEG_PER_HOUR)
            rep.scale[f] = factor
        errs[f] = e
    uses: dict[str, list[str]] = {}
    for a in rp.AXES:
        if a in amap:
            uses.setdefault(amap[a], []).append(a)
    out = {}
    for f, axes in uses.items():
        m = errs[f].shape[0]
        for j, a in enumerate(axes):
            off = (j * m) // len(axes) if c["recycle"] == "mirror" else 0
            out[a] = (errs[f], off)
    rep.axes = {a: (amap[a], out[a][1] / imu_rate) for a in rp.AXES if a in out}
    n_rec = min(e.shape[0] for e in errs.values())
    if duration is not None:
        rep.copies = duration * imu_rate / n_rec
        if c["recycle"] == "none" and duration * imu_rate > n_rec + 0.5:
            raise rp.ReplayError(f"{path}: the record covers {n_rec / imu_rate / 3600:.4g} h, the run needs "
                              f"{duration / 3600:.4g} h; set replay.recycle: mirror")
    return rp.ReplayNoise(out, imu_rate, c["recycle"], rep)


def make_extra_gyro_noise(replay_cfg: dict, imu_rate: float, duration: float | None,
                          progress: Callable[[float], None] | None = None) -> rp.ReplayNoise:
    """The ``extra_gyro_noise(chunk, n_samples)`` callable for :func:`core.batch.run`.

    Chunks are ``noise.CHUNK_S`` seconds (``n_samples = CHUNK_S * imu_rate``);
    the callable's ``report`` attribute is the :class:`core.replay.ReplayReport`.
    """
    noise = load(replay_cfg, imu_rate, duration, progress=progress)
    noise.chunk_samples = round(CHUNK_S * imu_rate)
    return noise


def scenario_noise(scn: Scenario, progress: Callable[[float], None] | None = None) -> rp.ReplayNoise | None:
    """``extra_gyro_noise`` for a scenario with a ``replay:`` mapping, else None (for :func:`core.batch.run`)."""
    if not scn.replay:
        return None
    return make_extra_gyro_noise(scn.replay, scn.imu_rate, scn.duration, progress=progress)
