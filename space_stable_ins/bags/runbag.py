"""A run's bag (graph or batch): the scenario stored in it, its counts, error series and diagnostics.

Graph and batch bags have the same topics (README topic contract), so every command reads
both the same way.  Errors are :class:`BagError` subclasses naming the bag.

One run is one folder: the rosbag2 bag directory also holds the run's sidecars (docs/bags.md):
``counts.json`` (the recorder's counts), ``summary.json`` (the run's summary), ``logs/`` (the
nodes' logs).  rosbags, mcap_ros2 and ``ros2 bag`` read only what metadata.yaml lists.
"""

import datetime
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..core import units
from ..topics import (  # noqa: F401
    FRAME_ERROR,
    FRAME_NED,
    FRAME_STABLE_ELEMENT,
    NAVSATFIX,
    TOPIC_DIAGNOSTICS,
    TOPIC_ERROR_ANALYTIC,
    TOPIC_ERROR_POSITION,
    TOPIC_IMU,
    TOPIC_NAV_ATTITUDE,
    TOPIC_NAV_FIX,
    TOPIC_NAV_VELOCITY,
    TOPIC_RUN,
    TOPIC_SCENARIO,
    TOPIC_TRUTH_ATTITUDE,
    TOPIC_TRUTH_FIX,
    TOPIC_TRUTH_VELOCITY,
    VECTOR3_STAMPED,
)
from . import reader
from .errors import BagError, MessageTypeError, TopicNotFoundError

#: rosbag2 custom_data key of the scenario YAML a run was made with (also the /ssins/scenario topic)
SCENARIO_KEY = "ssins.scenario"
#: custom_data key of what the recorder refused (YAML: {topic: {reason: count}})
REJECTED_KEY = "ssins.rejected"
#: custom_data key of the run id (token + scenario hash)
RUN_ID_KEY = "ssins.run_id"
#: custom_data key of the foreign sources the recorder saw (YAML list)
FOREIGN_KEY = "ssins.foreign"
#: custom_data key set by ``ssins bag repair`` (YAML: when, what was dropped, what was restored)
REPAIR_KEY = "ssins.repair"
#: custom_data key of messages in the bag that may not be the run's own (set by the recorder; YAML
#: mapping: ``topics`` [names], ``first_ns`` and ``last_ns`` (int, bag time of the affected span),
#: ``reason`` (str, optional)); read with :func:`tainted`
TAINTED_KEY = "ssins.tainted"
#: stamps at or after 2000-01-01 are wall-clock (epoch) times; a run's sim time starts near 0
WALL_CLOCK_NS = 946_684_800 * 1_000_000_000

#: custom_data key of the engine that made the bag ("batch"; graph bags have none, they have /ssins/imu)
ENGINE_KEY = "ssins.engine"

STRING = "std_msgs/msg/String"
#: the result topics of a run (graph or batch bag): topic -> (message type, frame_id)
RESULT_TOPICS = {
    TOPIC_NAV_FIX: (NAVSATFIX, FRAME_STABLE_ELEMENT),
    TOPIC_NAV_VELOCITY: (VECTOR3_STAMPED, FRAME_NED),
    TOPIC_NAV_ATTITUDE: (VECTOR3_STAMPED, FRAME_NED),
    TOPIC_TRUTH_FIX: (NAVSATFIX, FRAME_STABLE_ELEMENT),
    TOPIC_TRUTH_VELOCITY: (VECTOR3_STAMPED, FRAME_NED),
    TOPIC_TRUTH_ATTITUDE: (VECTOR3_STAMPED, FRAME_NED),
    TOPIC_ERROR_POSITION: (VECTOR3_STAMPED, FRAME_ERROR),
    TOPIC_ERROR_ANALYTIC: (VECTOR3_STAMPED, FRAME_ERROR),
}
#: the QoS the graph's nodes offer (nodes/contract.py DATA_QOS, LATCHED_QOS), for offered_qos_profiles
DATA_QOS = {"history": "KEEP_LAST", "depth": 5000, "reliability": "RELIABLE", "durability": "VOLATILE"}
LATCHED_QOS = {"history": "KEEP_LAST", "depth": 1, "reliability": "RELIABLE", "durability": "TRANSIENT_LOCAL"}
VECTOR_FIELDS = ("vector.x", "vector.y", "vector.z")


#: what a run folder holds beside the bag (the launcher's and the recorder's files)
SIDECARS = ("counts.json", "summary.json", "logs")


def counts_path(bag: str | Path) -> Path:
    """``<bag>/counts.json``: the recorder's per-topic counts, refused messages and foreign sources."""
    return Path(bag) / SIDECARS[0]


def summary_path(bag: str | Path) -> Path:
    """``<bag>/summary.json``: the run's summary (graph runs)."""
    return Path(bag) / SIDECARS[1]


def logs_dir(bag: str | Path) -> Path:
    """``<bag>/logs/``: the nodes' logs (graph runs)."""
    return Path(bag) / SIDECARS[2]


def tainted(bag: str | Path) -> "dict | None":
    """The bag's :data:`TAINTED_KEY` entry (``{"topics": [...], "first_ns": int, "last_ns": int, ...}``),
    or None when the bag is not marked; a malformed entry is returned as ``{"raw": text}``."""
    _, custom = reader.bag_info(bag)
    return parse_tainted(custom.get(TAINTED_KEY))


def parse_tainted(text: str | None) -> "dict | None":
    if not text:
        return None
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return {"raw": str(text)}
    if not isinstance(value, dict):
        return {"raw": str(text)}
    value["topics"] = [str(t) for t in value.get("topics") or []]
    return value


def metadata_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic from the bag's index."""
    topics, _ = reader.bag_info(path)
    return {t: i.count for t, i in topics.items()}


def topic_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic, counted by reading every message (not from the index)."""
    topics, _ = reader.bag_info(path)
    counts = {t: 0 for t in topics}
    for topic, _t, _m in reader.iter_messages(path):
        counts[topic] += 1
    return counts


@dataclass
class BagSummary:
    """What ``ssins bag info`` shows (what ``ros2 bag info`` shows, and the run's marks)."""
    path: str
    topics: dict                    # {topic: reader.TopicInfo}
    first_ns: int | None            # None: no messages
    last_ns: int | None
    storage: str = ""
    files: list = field(default_factory=list)
    size_bytes: int = 0
    scenario_name: str | None = None
    scenario_problem: str | None = None     # why the stored scenario is not usable (None: fine or absent)
    run_id: str | None = None
    custom: dict = field(default_factory=dict)
    damaged: list = field(default_factory=list)     # chunks that do not check out (verifying read)
    spans: dict = field(default_factory=dict)       # {topic: (first, last) bag time ns}

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_ns is None or self.last_ns is None else (self.last_ns - self.first_ns) * 1e-9

    @property
    def total(self) -> int:
        return int(sum(i.count for i in self.topics.values()))

    @property
    def repair(self) -> "dict | None":
        text = self.custom.get(REPAIR_KEY)
        if not text:
            return None
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = None
        return value if isinstance(value, dict) else {"raw": text}

    @property
    def partial(self) -> bool:
        """Repaired from an interrupted (truncated) recording, or with chunks dropped."""
        rep = self.repair
        return bool(rep and rep.get("dropped"))

    @property
    def tainted(self) -> "dict | None":
        return parse_tainted(self.custom.get(TAINTED_KEY))

    def time_bases(self) -> dict:
        """``{"wall clock": [topics], "sim time": [topics]}`` when the topics' stamps use both, else {}."""
        wall = sorted(t for t, (a, _) in self.spans.items() if a >= WALL_CLOCK_NS)
        sim = sorted(t for t, (a, _) in self.spans.items() if a < WALL_CLOCK_NS)
        return {"wall clock": wall, "sim time": sim} if wall and sim else {}


def summary(path: str | Path, verify: bool = True) -> BagSummary:
    """:class:`BagSummary` of a bag (a truncated one raises BagTruncatedError, naming ``ssins bag repair``).

    ``verify``: read every chunk of an MCAP bag (CRCs, every record whole; ``damaged`` lists what
    does not check out) and take each topic's time span from it."""
    from ..core import scenario as scenario_mod
    from . import mcapfile
    from .repair import locate
    topics, custom = reader.bag_info(path)
    first, last = reader.bag_times(path)
    _bag, files, storage, _alone = locate(path) if Path(path).suffix != ".bag" else (path, [Path(path)], "ros1", True)
    out = BagSummary(str(path), topics, first, last, storage=storage, files=[Path(f) for f in files],
                     size_bytes=sum(Path(f).stat().st_size for f in files), run_id=custom.get(RUN_ID_KEY) or None,
                     custom=custom)
    if storage == "mcap" and verify:
        for f in files:
            scan = mcapfile.scan(f)
            out.damaged += scan.damaged
            for cid, (a, b) in scan.spans.items():
                topic = scan.channels[cid].topic
                a0, b0 = out.spans.get(topic, (a, b))
                out.spans[topic] = (min(a, a0), max(b, b0))
    elif storage == "sqlite3":
        out.spans = _db3_spans(files)
    try:
        text = scenario_text(path)
    except BagError as exc:
        out.scenario_problem = str(exc) if TOPIC_SCENARIO in topics else None
        return out
    try:
        out.scenario_name = scenario_mod.loads(text).name
    except scenario_mod.ScenarioError as exc:
        out.scenario_problem = f"the stored scenario does not load: {exc}"
    return out


def unclosed_summary(path: str | Path) -> "BagSummary | None":
    """:class:`BagSummary` of an unclosed MCAP bag from what its file holds (its whole chunks), or
    None (not mcap, or nothing readable): what ``ssins bag info`` shows of an interrupted recording."""
    from rosbags.rosbag2.metadata import parse_qos

    from . import mcapfile
    from .repair import locate
    try:
        _bag, files, storage, _alone = locate(path)
        if storage != "mcap":
            return None
        scans = [mcapfile.scan(f) for f in files]
    except BagError:
        return None
    topics: dict[str, reader.TopicInfo] = {}
    spans: dict[str, tuple[int, int]] = {}
    damaged: list[str] = []
    for s in scans:
        damaged += s.damaged
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
            try:
                qos = parse_qos(ch.metadata.get("offered_qos_profiles", ""))
            except Exception:   # noqa: BLE001 - unreadable QoS text: none shown
                qos = []
            old = topics.get(ch.topic)
            topics[ch.topic] = reader.TopicInfo(ch.topic, schema.name if schema else "",
                                                s.counts.get(cid, 0) + (old.count if old else 0), qos)
            if cid in s.spans:
                spans[ch.topic] = s.spans[cid]
    n = sum(s.n_messages for s in scans)
    return BagSummary(str(path), topics, min(s.t_min for s in scans) if n else None,
                      max(s.t_max for s in scans) if n else None, storage="mcap", files=list(files),
                      size_bytes=sum(Path(f).stat().st_size for f in files), damaged=damaged, spans=spans)


def _db3_spans(files):
    import sqlite3
    spans = {}
    for f in files:
        try:
            con = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
            try:
                rows = con.execute("SELECT topics.name, MIN(timestamp), MAX(timestamp) FROM messages JOIN topics "
                                   "ON messages.topic_id = topics.id GROUP BY topics.name").fetchall()
            finally:
                con.close()
        except sqlite3.DatabaseError:
            continue
        for name, a, b in rows:
            a0, b0 = spans.get(name, (a, b))
            spans[name] = (min(a, a0), max(b, b0))
    return spans


def format_time(ns: int) -> str:
    """Bag time as ``ros2 bag info`` shows it: seconds, plus the UTC date for wall-clock stamps."""
    s = f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} s"
    if ns >= WALL_CLOCK_NS:
        when = datetime.datetime.fromtimestamp(ns // 1_000_000_000, datetime.UTC)
        s += f" ({when:%Y-%m-%d %H:%M:%S} UTC)"
    return s


def scenario_text(path: str | Path) -> str:
    """The scenario YAML of the run: the bag's custom_data, else its /ssins/scenario message."""
    _, custom = reader.bag_info(path)
    if custom.get(SCENARIO_KEY):
        return custom[SCENARIO_KEY]
    for _topic, _t, msg in reader.iter_messages(path, {TOPIC_SCENARIO}):
        return msg.data
    raise BagError(f"bag {path} holds no scenario (no custom_data {SCENARIO_KEY!r}, no {TOPIC_SCENARIO})")


def vector3_series(path: str | Path, topic: str, required: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(t s (n,), xyz (n, 3))`` of a Vector3Stamped topic in stamp order (empty if absent and not required)."""
    try:
        s = reader.read_series(path, topic, VECTOR_FIELDS, expected_types={"geometry_msgs/msg/Vector3Stamped"},
                               time_source="header")
    except TopicNotFoundError:
        if required:
            raise
        return np.zeros(0), np.zeros((0, 3))
    order = np.argsort(s.t_ns, kind="stable")
    xyz = np.column_stack([s.values[f] for f in VECTOR_FIELDS])
    return s.t_ns[order] * 1e-9, xyz[order]


def error_series(path: str | Path) -> dict[str, np.ndarray]:
    """Position errors from the bag, nmile: dict t, lat, lon (/ssins/error/position: x north, y east,
    metres) and t_analytic, analytic_lat, analytic_lon (/ssins/error/analytic, if recorded)."""
    t, e = vector3_series(path, TOPIC_ERROR_POSITION)
    ta, a = vector3_series(path, TOPIC_ERROR_ANALYTIC, required=False)
    return {"t": t, "lat": units.to_nmile(e[:, 0]), "lon": units.to_nmile(e[:, 1]),
            "t_analytic": ta, "analytic_lat": units.to_nmile(a[:, 0]), "analytic_lon": units.to_nmile(a[:, 1])}


def error_summary(series: dict[str, np.ndarray]) -> dict[str, float]:
    """Max-error figures from :func:`error_series` (the batch summary's definitions)."""
    from ..core.batch import hours_per_nmile
    t, lat, lon = series["t"], series["lat"], series["lon"]
    if len(t) == 0:
        return {}
    radial = np.hypot(lat, lon)
    out = {"n": len(t), "duration_h": float(t[-1] / units.HOUR),
           "max_lat_nmi": float(np.max(np.abs(lat))), "max_lon_nmi": float(np.max(np.abs(lon))),
           "max_radial_nmi": float(np.max(radial)), "final_radial_nmi": float(radial[-1]),
           "rms_lat_nmi": float(np.sqrt(np.mean(lat ** 2))), "rms_lon_nmi": float(np.sqrt(np.mean(lon ** 2))),
           "rms_radial_nmi": float(np.sqrt(np.mean(radial ** 2))),
           "hours_per_nmile": hours_per_nmile(t / units.HOUR, radial)}
    ta = series["t_analytic"]
    if len(ta):
        common, i, j = np.intersect1d(np.round(t, 6), np.round(ta, 6), return_indices=True)
        if len(common):
            out["max_graph_minus_analytic_lat_nmi"] = float(np.max(np.abs(lat[i] - series["analytic_lat"][j])))
            out["max_graph_minus_analytic_lon_nmi"] = float(np.max(np.abs(lon[i] - series["analytic_lon"][j])))
    return out


def diagnostics(path: str | Path) -> list[tuple[int, str, int, dict[str, str]]]:
    """[(bag time ns, status name, level, {key: value})] of every DiagnosticStatus on /diagnostics."""
    out = []
    try:
        for _topic, t, arr in reader.iter_messages(path, {TOPIC_DIAGNOSTICS}):
            for st in arr.status:
                out.append((t, st.name, int(st.level), {kv.key: kv.value for kv in st.values}))
    except AttributeError as exc:
        raise MessageTypeError(f"{path}: {TOPIC_DIAGNOSTICS} is not diagnostic_msgs/DiagnosticArray: {exc}") \
            from None
    return out


def last_diagnostics(path: str | Path) -> dict[str, dict[str, str]]:
    """{status name: {key: value}} of the last DiagnosticStatus of each name."""
    last: dict[str, tuple[int, dict[str, str]]] = {}
    for t, name, _level, values in diagnostics(path):
        if name not in last or t >= last[name][0]:
            last[name] = (t, values)
    return {name: v for name, (_t, v) in last.items()}
