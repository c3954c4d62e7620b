"""Benchmark: the 168-h paper scenario (config/paper_168h.yaml) through the batch engine and written as a
rosbag2 bag (``ssins run --record``): bag size and write time for mcap and sqlite3, and the NavSatFix
serialization: the bulk encoder (bags/cdr.py) against one ``typestore.serialize_cdr`` per message.
Run: .venv/bin/python bench/bench_batch_bag.py
"""

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from space_stable_ins.bags import batchbag, runbag
from space_stable_ins.bags.cdr import StampedEncoder
from space_stable_ins.bags.typestore import get_typestore
from space_stable_ins.core import batch, scenario
from space_stable_ins.resources import config_path


def serialize_one_by_one(store, fields, stamps):
    """What the bag would cost with rosbags' serializer: one message object and serialize_cdr per fix."""
    T = store.types
    out = []
    lat, lon, alt = fields["latitude"], fields["longitude"], fields["altitude"]
    cov = np.zeros(9)
    for i, ns in enumerate(stamps.tolist()):
        sec, nsec = divmod(ns, 1_000_000_000)
        msg = T[runbag.NAVSATFIX](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                            frame_id=runbag.FRAME_STABLE_ELEMENT),
            status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=0), latitude=float(lat[i]),
            longitude=float(lon[i]), altitude=float(alt[i]), position_covariance=cov, position_covariance_type=2)
        out.append(store.serialize_cdr(msg, runbag.NAVSATFIX))
    return out


def main():
    scn = scenario.load(config_path("paper_168h.yaml"))
    t0 = time.perf_counter()
    res = batch.run(scn)
    run_s = time.perf_counter() - t0
    print(f"scenario {scn.name}: {scn.duration / 3600:g} h at {scn.imu_rate:g} Hz, output every "
          f"{scn.output_interval:g} s ({len(res.t)} outputs); batch engine {run_s:.1f} s")
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_bag_"))
    try:
        for storage in ("mcap", "sqlite3"):
            info = batchbag.write_batch_bag(tmp / f"paper_168h_{storage}", res, storage)
            n = sum(info["counts"].values())
            print(f"bag ({storage}): {n} messages on {len(info['counts'])} topics, {info['bytes'] / 1e6:.2f} MB, "
                  f"written in {info['write_s']:.2f} s ({n / info['write_s'] / 1e3:.0f}k messages/s)")
        t0 = time.perf_counter()
        runbag.error_summary(runbag.error_series(tmp / "paper_168h_mcap"))
        print(f"read back the error series (ssins compare's input): {time.perf_counter() - t0:.2f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    store = get_typestore()
    stamps = np.rint(res.t * 1e9).astype(np.int64)
    fields = batchbag.result_messages(res)[runbag.TOPIC_NAV_FIX]
    enc = StampedEncoder(store, runbag.NAVSATFIX, runbag.FRAME_STABLE_ELEMENT)
    t0 = time.perf_counter()
    M = enc.encode(stamps, fields)
    bulk_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    one = serialize_one_by_one(store, fields, stamps)
    one_s = time.perf_counter() - t0
    assert M.shape[1] == len(one[0])                       # same message size (values: see test_batchbag.py)
    n = len(stamps)
    print(f"NavSatFix x {n}: bulk encoder {1e6 * bulk_s / n:.2f} us/message, typestore.serialize_cdr "
          f"{1e6 * one_s / n:.1f} us/message ({one_s / bulk_s:.0f}x); at the 60-s output interval both are "
          f"negligible ({one_s:.2f} s), at the 10-Hz navigation rate (6.0 M fixes per topic) "
          f"{6.048e6 * one_s / n:.0f} s against {6.048e6 * bulk_s / n:.1f} s")


if __name__ == "__main__":
    main()
