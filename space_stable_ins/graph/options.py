"""``ssins graph`` options: :class:`GraphOptions`, their check and the scenario they name (:func:`prepare`,
before anything is started or written)."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..bags import runbag
from ..bags.errors import BagError
from ..bags.writer import check_new_bag_path, is_bag_dir
from ..core import platform
from ..core import scenario as scenario_mod
from ..nodes import contract as t
from ..nodes.params import check_values
from ..resources import config_path, scenario_path

if TYPE_CHECKING:
    from ..core.scenario import Scenario
    from .supervision import HookState

SIMULATOR, RECORDER, REPLAY, PLAY = t.SIMULATOR, t.RECORDER, t.REPLAY, t.PLAY
CONSUMER_NODES = (t.CONTROLLER, t.MECHANIZATION, t.MONITOR)
NODES = (SIMULATOR, *CONSUMER_NODES, RECORDER)
START_ORDER = (RECORDER, t.MONITOR, t.MECHANIZATION, t.CONTROLLER, REPLAY, PLAY, SIMULATOR)
PACINGS = ("lockstep", "realtime")


class GraphError(Exception):
    """Bad options (before anything was started)."""


@dataclass
class GraphOptions:
    scenario_file: str | None = None   # default: the played bag's scenario (play), else config/default.yaml
    record: str | None = None          # default: out/<scenario>-<time>
    hours: float | None = None
    storage: str = "mcap"
    domain_id: int | None = None       # default: an exported ROS_DOMAIN_ID, else a free domain
    imu_rate: float | None = None
    nav_rate: float | None = None
    pacing: str = "lockstep"
    real_time_factor: float = 1.0
    play: str | None = None            # a recorded run's bag: bag_play replaces the simulator
    play_topics: list[str] | None = None  # default: nodes.bag_play.DEFAULT_TOPICS
    plot: str | None = None
    summary: str | None = None
    log_dir: str | None = None
    force: bool = False
                                       # node name -> argv prefix (stand-ins, users' nodes); default: console scripts
    executables: Mapping[str, Sequence[str]] | None = None
                                       # more nodes to supervise: name -> argv (get the run's common parameters)
    extra_nodes: Mapping[str, Sequence[str]] | None = None
    node_params: dict[str, dict[str, Any]] | None = None  # node name -> {parameter: value}, added to the defaults
    progress_every: float = 3.0
    finish_timeout: float = 60.0
    stop_timeout: float = 10.0
    stall_timeout: float = 60.0
    startup_timeout: float = 120.0
    dds_profile: str | None = "auto"   # "auto" (the environment's FASTRTPS_DEFAULT_PROFILES_FILE if set, else
                                       # "tuned"), "tuned" (FAST_DDS_PROFILE, written to the log dir), "none",
                                       # or the path of a Fast DDS XML file
    replay: str = "auto"               # bag_replay: "auto" (when the scenario has a replay: mapping), "on", "off"
    nodes: tuple[str, ...] | None = None  # the nodes to start (default: all); pass the producer's 'consumers' to match
    read_counts: bool = False          # count the bag by reading every message (slow for long runs)
    probe_s: float = 1.5  # how long a domain is probed for other nodes
    hook: Callable[[HookState], object] | None = None  # hook(runner_state) once per supervision loop (tests)
    quiet: bool = False
    lockstep_on: list[str] | None = None  # topics (users' nodes' output) the lockstep gate follows, besides the acks
    inprocess: bool = False            # the project's nodes in this process on one executor (graph/inprocess.py)



def _positive(name, value):
    if value is not None and not (isinstance(value, (int, float)) and value > 0):
        raise GraphError(f"{name} must be > 0, got {value!r}")


#: what the launcher reads back from the bag for the report (errors) and the verdict (drops, warnings)
REPORT_TOPICS = (t.TOPIC_ERROR_POSITION, t.TOPIC_DIAGNOSTICS)


def prepare(opts: GraphOptions) -> tuple[Scenario, str, Path, Path, Path]:
    """Validate options, load the scenario; returns (scenario, scenario file, record, summary, log_dir).

    Nothing is started or written before this returns (but the old bag with ``force``).
    """
    if opts.pacing not in PACINGS:
        raise GraphError(f"--pacing must be one of {list(PACINGS)}, got {opts.pacing!r}")
    allowed = {*NODES, REPLAY, PLAY}
    producer = PLAY if opts.play else SIMULATOR
    if opts.nodes is not None and not ({producer, RECORDER} <= set(opts.nodes) <= allowed):
        raise GraphError(f"nodes must include {producer} and {RECORDER} and be among {sorted(allowed)}")
    if opts.replay not in ("auto", "on", "off"):
        raise GraphError(f"replay must be auto, on or off, got {opts.replay!r}")
    if opts.dds_profile not in (None, "auto", "tuned", "none") and not Path(opts.dds_profile).is_file():
        raise GraphError(f"--dds-profile {opts.dds_profile!r}: not auto, tuned, none or an existing file")
    if opts.storage not in ("mcap", "sqlite3"):
        raise GraphError(f"--storage must be mcap or sqlite3, got {opts.storage!r}")
    for name in ("stall_timeout", "finish_timeout", "stop_timeout", "startup_timeout", "progress_every",
                 "real_time_factor", "hours", "imu_rate", "nav_rate"):
        _positive("--" + name.replace("_", "-"), getattr(opts, name))
    check_node_params({n: v for n, v in (opts.node_params or {}).items() if n not in (opts.executables or {})})
    topics = (opts.node_params or {}).get(RECORDER, {}).get("topics")
    if topics is not None:
        missing = [x for x in REPORT_TOPICS if not isinstance(topics, list) or x not in topics]
        if missing:
            raise GraphError(f"--param bag_recorder.topics must include {missing}: the run's report and its "
                             "checks are read from the bag")
    text = None
    if opts.scenario_file == "":
        raise GraphError("--scenario: an empty path (leave it out for the default scenario)")
    if opts.play:
        if opts.pacing == "realtime":
            raise GraphError("--play runs bag_play in lockstep; pace a played bag with `ssins bag play --rate`")
        try:
            text = runbag.scenario_text(opts.play)
        except BagError as exc:
            raise GraphError(f"--play: {exc}") from None
    if opts.scenario_file is None and text is None:
        opts.scenario_file = str(config_path("default.yaml"))      # the installed default scenario
    scn = scenario_mod.load(opts.scenario_file) if opts.scenario_file else scenario_mod.loads(text or "")
    try:
        record = check_new_bag_path(opts.record or default_record(scn.name))
    except BagError as exc:
        raise GraphError(f"--record: {exc}") from None
    changes = {k: float(v) for k, v in (("duration_h", opts.hours), ("imu_rate_hz", opts.imu_rate),
                                         ("nav_rate_hz", opts.nav_rate)) if v is not None}
    if changes:
        scn = scn.with_changes(**changes)
    check_platform_loop(opts, scn)
    if opts.replay == "on" and not scn.replay:
        raise GraphError(f"--replay on: scenario {opts.scenario_file} has no replay: mapping")
    if with_replay(opts, scn):
        from ..bags import replay as replay_bag
        try:
            replay_bag.check(scn.replay)  # type: ignore[arg-type]  # with_replay: scn.replay is a mapping
        except (BagError, scenario_mod.ScenarioError) as exc:
            raise GraphError(f"the scenario's raw-data replay: {exc}") from None
    if record.exists():
        if not opts.force:
            raise GraphError(f"--record {str(record)!r} exists already (use --force to replace it)")
        if not is_bag_dir(record):
            raise GraphError(f"--record {str(record)!r} exists and is not a bag; not removing it")
        shutil.rmtree(record)
    record.parent.mkdir(parents=True, exist_ok=True)
    runbag.counts_path(record).unlink(missing_ok=True)
    summary = Path(opts.summary) if opts.summary else runbag.summary_path(record)
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.unlink(missing_ok=True)
    log_dir = Path(opts.log_dir) if opts.log_dir else runbag.logs_dir(record)
    log_dir.mkdir(parents=True, exist_ok=True)
    scenario_file: str | Path | None = opts.scenario_file
    if scenario_file is None:                    # the played bag's scenario, for the nodes
        scenario_file = log_dir / "scenario.yaml"
        scenario_file.write_text(text)  # type: ignore[arg-type]  # no scenario file: text is the played bag's
    return scn, str(scenario_path(scenario_file).resolve()), record, summary, log_dir


END_MARGIN_S = 10.0         # at the stream's end the producer's own finish_timeout_s runs first, then this


def stall_limit(opts: GraphOptions, producer: str, at_end: bool) -> float:
    """How long sim time may stand still: ``stall_timeout``; after the last sample at least the producer's
    ``finish_timeout_s`` + END_MARGIN_S, since the producer then waits that long for the consumers' last acks
    (realtime: then it ends the stream anyway, and a late consumer ends INCOMPLETE): that wait is the
    producer's to end, not a stall."""
    if not at_end:
        return opts.stall_timeout
    own = (opts.node_params or {}).get(producer, {}).get("finish_timeout_s", t.FINISH_TIMEOUT_S)
    return max(opts.stall_timeout, float(own) + END_MARGIN_S)


def check_node_params(node_params: Mapping[str, Mapping[str, Any]]) -> None:
    """``--param NODE.NAME=VALUE`` against each node's declared parameters (type, choices, check), before any
    node starts: one GraphError naming the first problem (a user's replacement node declares its own)."""
    import importlib
    for node, values in node_params.items():
        if node not in (*NODES, REPLAY, PLAY):
            raise GraphError(f"--param {node}.*: no node {node!r}; nodes: {', '.join(sorted((*NODES, REPLAY, PLAY)))}")
        specs = importlib.import_module(f"space_stable_ins.nodes.{node}").PARAMS
        for name, value in values.items():
            problems = check_values(specs, {name: value})
            if problems:
                raise GraphError(f"--param {node}.{name}={value!r}: {problems[0]}")


def default_record(scenario_name: str) -> str:
    """Where a run is recorded when no --record is given: ``out/<scenario>-<local time>``."""
    return str(Path("out") / f"{scenario_name}-{time.strftime('%Y%m%d-%H%M%S')}")


def check_platform_loop(opts: GraphOptions, scn: Scenario) -> None:
    """A ``platform:`` scenario with ``--param sensor_simulator.command_delay_samples=N``: the loop with that
    command delay must have its margins (platform.check_loop), as the simulator checks at its start."""
    delay = (opts.node_params or {}).get(SIMULATOR, {}).get("command_delay_samples")
    if scn.platform is None or not delay:
        return
    try:
        platform.check_loop(scn.platform, int(delay) / scn.imu_rate)
    except (platform.PlatformError, TypeError, ValueError) as exc:
        raise GraphError(f"--param {SIMULATOR}.command_delay_samples={delay}: {exc}") from None


def with_replay(opts: GraphOptions, scn: Scenario) -> bool:
    """Whether the graph runs bag_replay (the raw-data replay of Sect. 5.2) for scenario ``scn``."""
    return not opts.play and (opts.replay == "on" or (opts.replay == "auto" and bool(scn.replay)))


