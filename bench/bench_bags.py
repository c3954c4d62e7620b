"""Why the package has hand-written bag code: its MCAP scan and bulk writer against the libraries.

On a raw-data record of ComagnetometerSample messages (default 7 h at 200 Hz, 5.04 M messages,
Sect. 5.2), uncompressed mcap:

read two fields, four ways, each split into the message walk (serialized bytes of the topic
into one byte matrix) and the decode (the two fields of every row):

1. rosbags raw + codec: ``AnyReader.messages`` (raw bytes), then ``cdr.decode``;
2. mcap reader + codec: the ``mcap`` library's ``make_reader(...).iter_messages``, then ``cdr.decode``;
3. our scan + codec: ``reader.read_series`` (the numba chunk scan of ``mcapfile``, then ``cdr.decode``);
4. rosbags deserialize: ``AnyReader.messages`` + ``deserialize`` per message (no codec).

write the same serialized rows: ``BagWriter.write_block`` (numpy-built chunks) against one rosbags
``Writer.write`` per message; plus ``BagWriter.write`` per message (the recorder's path).

Every way gives the same values / the same messages (checked).  Prints the times and rates.
Usage: python bench/bench_bags.py [--hours 7] [--rate 200]
"""

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from space_stable_ins.bags import cdr, mcapfile
from space_stable_ins.bags import rawdata as rawbag
from space_stable_ins.bags.reader import read_series
from space_stable_ins.bags.typestore import COMAG_SAMPLE, get_typestore
from space_stable_ins.bags.writer import BAG_VERSION, BagWriter

TOPIC = "/comag/raw"
FIELDS = ["rate_x", "rate_y"]


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def walk_rosbags(bag):
    with AnyReader([Path(bag)], default_typestore=get_typestore()) as r:
        conns = [c for c in r.connections if c.topic == TOPIC]
        return cdr.stack_messages([bytes(raw) for _c, _t, raw in r.messages(connections=conns)])


def walk_mcap(bag):
    datas = []
    for f in sorted(Path(bag).glob("*.mcap")):
        with open(f, "rb") as fh:
            datas += [m.data for _s, _c, m in make_reader(fh).iter_messages(topics=[TOPIC], log_time_order=False)]
    return cdr.stack_messages(datas)


def walk_scan(bag):
    parts = [mcapfile.read_topics(f, [TOPIC])[TOPIC] for f in sorted(Path(bag).glob("*.mcap"))]
    return np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])


def read_deserialize(bag):
    with AnyReader([Path(bag)], default_typestore=get_typestore()) as r:
        conns = [c for c in r.connections if c.topic == TOPIC]
        n = sum(c.msgcount for c in conns)
        x, y = np.empty(n), np.empty(n)
        for i, (conn, _t, raw) in enumerate(r.messages(connections=conns)):
            msg = r.deserialize(raw, conn.msgtype)
            x[i], y[i] = msg.rate_x, msg.rate_y
    return {"rate_x": x, "rate_y": y}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=7.0)
    ap.add_argument("--rate", type=float, default=200.0)
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="ssins_bench_bags_"))
    try:
        bag = root / "raw"
        t_syn, info = timed(lambda: rawbag.write_bag(bag, None, args.rate, args.hours, seed=1))
        n = info["samples"]
        size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
        print(f"record: {n} messages, {args.hours:g} h at {args.rate:g} Hz, mcap, {size:.0f} MiB "
              f"(synthesised + written in {t_syn:.1f} s)")
        layout = cdr.build_layout(get_typestore(), COMAG_SAMPLE)
        read_series(bag, TOPIC, FIELDS)                      # numba compile, page cache warm
        t_all, ref = timed(lambda: read_series(bag, TOPIC, FIELDS))
        print("read 2 fields                   walk s   decode s    total s       msg/s")
        for name, walk in (("rosbags raw + codec", walk_rosbags), ("mcap reader + codec", walk_mcap),
                           ("our scan + codec", walk_scan)):
            t_walk, (M, lengths) = timed(lambda w=walk: w(bag))
            t_dec, vals = timed(lambda M=M, lengths=lengths: cdr.decode(M, lengths, layout, FIELDS))
            assert all(np.array_equal(vals[f], ref.values[f]) for f in FIELDS), name
            print(f"  {name:<26} {t_walk:8.2f}  {t_dec:9.3f}  {t_walk + t_dec:9.2f}  {n / (t_walk + t_dec):10.3g}")
        t_des, vals = timed(lambda: read_deserialize(bag))
        assert all(np.array_equal(vals[f], ref.values[f]) for f in FIELDS)
        print(f"  {'rosbags deserialize':<26} {t_des:8.2f}  {'-':>9}  {t_des:9.2f}  {n / t_des:10.3g}")
        print(f"  read_series (what the package calls): {t_all:.2f} s, {n / t_all:.3g} msg/s")

        log = np.asarray(ref.t_ns, np.int64)
        M, _ = walk_scan(bag)

        def bulk():
            with BagWriter(root / "w_bulk") as w:
                w.write_block(w.add_topic(TOPIC, COMAG_SAMPLE), log, M)

        def ours_per_message():
            with BagWriter(root / "w_ours") as w:
                conn = w.add_topic(TOPIC, COMAG_SAMPLE)
                write = w.write
                for t, row in zip(log.tolist(), M, strict=True):
                    write(conn, t, row.tobytes())

        def rosbags_per_message():
            w = Writer(root / "w_rosbags", version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
            w.open()
            conn = w.add_connection(TOPIC, COMAG_SAMPLE, typestore=get_typestore())
            write = w.write
            for t, row in zip(log.tolist(), M, strict=True):
                write(conn, t, row.tobytes())
            w.close()
        print("write the same rows                total s       msg/s")
        for name, fn, out in (("BagWriter.write_block", bulk, "w_bulk"),
                              ("rosbags Writer.write per message", rosbags_per_message, "w_rosbags"),
                              ("BagWriter.write per message", ours_per_message, "w_ours")):
            t_w, _ = timed(fn)
            back = read_series(root / out, TOPIC, ["rate_x"])
            assert np.array_equal(back.values["rate_x"], ref.values["rate_x"]) and np.array_equal(back.t_ns, ref.t_ns)
            print(f"  {name:<32} {t_w:7.2f}  {n / t_w:10.3g}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
