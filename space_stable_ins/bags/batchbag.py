"""A batch-engine run (``core.batch.BatchResult``) as a rosbag2 bag with the node graph's result topics.

Same topic names, message types, frames, units and offered QoS as a graph bag (README "Topics",
:data:`runbag.RESULT_TOPICS`), one message per topic at the scenario's output interval; bag time =
header stamp = the output time.  The scenario YAML is on ``/ssins/scenario`` (bag time 0) and in
``custom_data[SCENARIO_KEY]`` as in graph bags, ``custom_data[ENGINE_KEY]`` is ``"batch"``.  Not in
it: what only the graph has (``/ssins/imu``, gimbal angles and commands, ``/clock``, ``/diagnostics``).

Messages are serialized in bulk (:class:`cdr.StampedEncoder`;
byte-identical to ``typestore.serialize_cdr``) and written with :meth:`BagWriter.write_block`.
"""

import json
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import yaml

from ..core import batch, units
from ..core.covariance import FixCovariance
from ..core.scenario import Scenario
from . import runbag as rb
from .cdr import StampedEncoder
from .writer import BagWriter

BLOCK_ROWS = 200_000           # messages encoded and written at once per topic
STATUS_FIX = 0                 # sensor_msgs/NavSatStatus.STATUS_FIX
COVARIANCE_TYPE_DIAGONAL_KNOWN = 2
ENGINE = "batch"


def scenario_yaml(scn: Scenario) -> str:
    """The scenario text stored in a run's bag (what the graph's sensor_simulator publishes)."""
    return yaml.safe_dump(scn.raw, sort_keys=False)


def result_messages(res: batch.BatchResult) -> dict[str, dict[str, Any]]:
    """{topic: {field: (n,) array or scalar}} of a BatchResult in the graph's units (SI, degrees for fixes)."""
    scn = res.scenario
    nav_llh, true_llh = res.nav_llh, res.true_llh
    north, east, up = batch.position_errors_m(nav_llh.T, true_llh.T)
    var_east, var_north, var_up = FixCovariance(scn).variances(np.asarray(res.t, float))   # as the node's

    def fix(llh, var_east, var_north, var_up):
        return {"status.status": STATUS_FIX, "status.service": 0,
                "latitude": np.degrees(llh[:, 0]), "longitude": np.degrees(llh[:, 1]), "altitude": llh[:, 2],
                "position_covariance[0]": var_east, "position_covariance[4]": var_north,
                "position_covariance[8]": var_up, "position_covariance_type": COVARIANCE_TYPE_DIAGONAL_KNOWN}

    def vec(xyz):
        return np.asarray(xyz, float).reshape(-1, 3)

    out = {rb.TOPIC_NAV_FIX: fix(nav_llh, var_east, var_north, var_up),
           rb.TOPIC_TRUTH_FIX: fix(true_llh, 0.0, 0.0, 0.0),
           rb.TOPIC_NAV_VELOCITY: vec(res.nav_v_n),
           rb.TOPIC_TRUTH_VELOCITY: vec(res.true_v_n),
           rb.TOPIC_ERROR_POSITION: np.column_stack([north, east, up]),
           rb.TOPIC_ERROR_ANALYTIC: np.column_stack([res.analytic_lat_nmi * units.NMILE,
                                                     res.analytic_lon_nmi * units.NMILE, np.zeros(len(res.t))])}
    if res.nav_euler is not None:
        out[rb.TOPIC_NAV_ATTITUDE] = vec(res.nav_euler)
        out[rb.TOPIC_TRUTH_ATTITUDE] = vec(res.true_euler)
    return out


def bag_size(path: str | Path) -> int:
    """Bytes of a bag directory (or file)."""
    p = Path(path)
    return p.stat().st_size if p.is_file() else sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


def write_batch_bag(path: str | Path, res: batch.BatchResult, storage: str = "mcap", *, overwrite: bool = False,
                    progress: Callable[[float], None] | None = None) -> dict:
    """Write BatchResult ``res`` as a rosbag2 bag at ``path``; also ``<bag>.counts.json``.

    Returns {"path", "storage", "counts", "bytes", "write_s"}.  ``progress(fraction)`` per block.
    Bag problems raise :class:`BagWriteError`.
    """
    t0 = time.perf_counter()
    scn = res.scenario
    stamps = np.rint(np.asarray(res.t) * 1e9).astype(np.int64)
    messages = result_messages(res)
    data_qos, latched_qos = SimpleNamespace(**rb.DATA_QOS), SimpleNamespace(**rb.LATCHED_QOS)
    text = scenario_yaml(scn)
    n = len(stamps)
    blocks = [(topic, s) for topic in messages for s in range(0, max(n, 1), BLOCK_ROWS)]
    with BagWriter(path, storage, overwrite=overwrite) as bag:
        store = bag.typestore
        scn_conn = bag.add_topic(rb.TOPIC_SCENARIO, rb.STRING, latched_qos)
        bag.set_custom_data(rb.SCENARIO_KEY, text)
        bag.set_custom_data(rb.ENGINE_KEY, ENGINE)
        String = store.types[rb.STRING]
        bag.write(scn_conn, 0, store.serialize_cdr(String(data=text), rb.STRING))
        conns, encoders = {}, {}
        for topic in messages:
            msgtype, frame = rb.RESULT_TOPICS[topic]
            conns[topic] = bag.add_topic(topic, msgtype, data_qos)
            encoders[topic] = StampedEncoder(store, msgtype, frame)
        for i, (topic, s) in enumerate(blocks):
            e = min(n, s + BLOCK_ROWS)
            if e > s:
                vals = messages[topic]
                if isinstance(vals, dict):
                    rows = encoders[topic].encode(stamps[s:e], {k: v[s:e] if np.ndim(v) else v
                                                                for k, v in vals.items()})
                else:
                    rows = encoders[topic].encode(stamps[s:e], vals[s:e])
                bag.write_block(conns[topic], stamps[s:e], rows)
            if progress is not None:
                progress((i + 1) / len(blocks))
    counts = bag.counts
    rb.counts_path(bag.path).write_text(json.dumps({"counts": counts, "engine": ENGINE}, indent=1) + "\n")
    return {"path": str(bag.path), "storage": storage, "counts": counts, "bytes": bag_size(bag.path),
            "write_s": time.perf_counter() - t0}
