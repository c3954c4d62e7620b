"""What the launcher starts: each node's command line and parameters (:func:`node_specs`) and the
environment of the run's processes (:func:`graph_env`: the domain, localhost discovery, the Fast DDS
profile)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ..nodes import contract as t
from .options import CONSUMER_NODES, NODES, PLAY, RECORDER, REPLAY, SIMULATOR, START_ORDER, GraphError, GraphOptions
from .supervisor import NodeSpec, console_script, node_args


def node_argv(prefix: Iterable[str], params: Mapping[str, Any]) -> list[str]:
    return list(prefix) + node_args(params)


def node_specs(opts: GraphOptions, scenario_file: str, record: Path, summary: Path, run_id: str,
               replay: bool = False) -> list[NodeSpec]:
    common: dict[str, Any] = {"scenario_file": scenario_file, "run_id": run_id}
    for key, value in (("duration_h", opts.hours), ("imu_rate_hz", opts.imu_rate), ("nav_rate_hz", opts.nav_rate)):
        if value is not None:
            common[key] = float(value)
    wanted = list(opts.nodes or ((PLAY, t.MECHANIZATION, t.MONITOR, RECORDER) if opts.play else NODES))
    if replay:
        wanted.append(REPLAY)
    producer = PLAY if opts.play else SIMULATOR
    consumers = [n for n in wanted if n in (*CONSUMER_NODES, RECORDER)]
    follow = lockstep_topics(opts)
    if follow:      # the gate follows these topics; a replaced node is then a plain one (no acks of its own)
        consumers = [n for n in consumers if n not in (opts.executables or {})] + [f"lockstep:{x}" for x in follow]
    params = {
        SIMULATOR: dict(common, use_sim_time=False, pacing=opts.pacing, real_time_factor=float(opts.real_time_factor),
                        consumers=consumers, use_replay=bool(replay), start_handshake=True),
        t.CONTROLLER: dict(common, use_sim_time=True),
        t.MECHANIZATION: dict(common, use_sim_time=True),
        t.MONITOR: dict(common, use_sim_time=True, summary_file=str(summary.resolve())),
        RECORDER: {"output": str(record.resolve()), "storage": opts.storage, "use_sim_time": True,
                   "run_id": run_id},
        REPLAY: dict(common, wait_for_subscribers=[RECORDER] if RECORDER in wanted else [""]),
        PLAY: {"bag": str(Path(opts.play).resolve()) if opts.play else "", "pacing": "lockstep",
               "consumers": consumers, "run_id": run_id, "use_sim_time": False},
    }
    if opts.play_topics:
        params[PLAY]["topics"] = list(opts.play_topics)
    if producer == PLAY and t.CONTROLLER in wanted:
        raise GraphError("--play: the recorded run's gimbal commands are in the bag; gimbal_controller "
                         "has no simulator to drive")
    extra: Any          # a node's parameters here, the extra nodes' specs below
    for name, extra in (opts.node_params or {}).items():
        if name not in params:
            raise GraphError(f"node parameters for unknown node {name!r}; nodes: {sorted(params)}")
        params[name].update(extra)
    exes = opts.executables or {}
    for name, argv in list(exes.items()) + list((opts.extra_nodes or {}).items()):
        if not argv or shutil.which(str(argv[0])) is None:
            raise GraphError(f"node '{name}': command {' '.join(map(str, argv or ['(empty)']))!r} not found")
    # users' nodes (replacements, extra nodes) need no protocol of ours: named as the launcher names them, they
    # are members of the run for every roster (not foreign), whether or not they announce themselves
    users = run_members(opts)
    for name in params:
        params[name]["run_members"] = users or [""]
    if opts.extra_nodes:
        params[RECORDER].setdefault("record_nodes", list(opts.extra_nodes))
    if follow:
        params[RECORDER]["lockstep_topics"] = follow
    specs = [NodeSpec(name, node_argv(exes.get(name) or console_script(name), params[name])
                      + (["-r", f"__node:={name}"] if name in exes else []))
             for name in START_ORDER if name in wanted]
    extra = [NodeSpec(name, [*node_argv(argv, dict(common, use_sim_time=True)), "-r", f"__node:={name}"])
             for name, argv in (opts.extra_nodes or {}).items()]
    return extra + specs


def lockstep_topics(opts: GraphOptions) -> list[str]:
    """``opts.lockstep_on``, checked: the (users') topics the lockstep gate follows."""
    topics = list(dict.fromkeys(opts.lockstep_on or ()))
    bad = [x for x in topics if not (isinstance(x, str) and x.startswith("/") and len(x) > 1)]
    if bad:
        raise GraphError(f"lockstep_on: {bad[0]!r} is not a topic name (absolute, e.g. '/my/topic')")
    if topics and opts.pacing != "lockstep":
        raise GraphError("lockstep_on follows topics in lockstep pacing only")
    return topics


def run_members(opts: GraphOptions) -> list[str]:
    """The users' nodes of a run (replacements and extra nodes), by the node name the launcher gives them."""
    return [*(opts.executables or {}), *(opts.extra_nodes or {})]


#: Fast DDS XML: reliable writers heartbeat every 20 ms and answer NACKs at once (Fast DDS
#: defaults: 3 s and 5 ms).  Why: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps sets
#: up its own shared-memory transport (default port queue of 512 messages per process); a
#: consumer that gets several messages per sample (the recorder: ~4) and is briefly starved of
#: CPU overflows it, the sample is dropped and only repaired at the writer's next heartbeat -
#: the reader (reliable, in order) and so the whole credit window stall for up to 3 s.
#: Measured on 2 CPUs, window 400: 1-3 stalls of 1.8-2.7 s per 0.03 h run without, none with.
#: Only DataWriter/DataReader timing: the ROS QoS and rmw's transports are untouched.
FAST_DDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="ssins_graph_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
    </times>
  </publisher>
  <subscriber profile_name="ssins_graph_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </subscriber>
</profiles>
"""


def graph_env(domain: int, dds_profile: str | None, log_dir: os.PathLike[str] | str) -> dict[str, str]:
    """The node processes' environment: the domain, loopback discovery, the DDS profile (``auto``: the
    tuned one, written into ``log_dir``, unless the user set FASTRTPS_DEFAULT_PROFILES_FILE)."""
    env = dict(os.environ)
    if dds_profile == "auto":
        dds_profile = "none" if env.get("FASTRTPS_DEFAULT_PROFILES_FILE") else "tuned"
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0", MPLBACKEND="Agg")
    # a node's linear algebra is 3x3: OpenBLAS's worker threads only spin beside it, on cores the other
    # nodes need (bench_graph, 2 CPUs, two alternating pairs: +6 % IMU msg/s, 3-4.5 % less CPU per sample)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    if dds_profile == "tuned":
        path = Path(log_dir) / "fastdds_graph.xml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(FAST_DDS_PROFILE)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path.resolve())
    elif dds_profile not in (None, "none"):
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(dds_profile).resolve())
    return env


