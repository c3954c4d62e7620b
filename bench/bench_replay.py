"""Benchmark of the semi-physical replay (Sect. 5.2): 7 h of raw data at 200 Hz (5.04 M samples).

1. synthesise the bag in /tmp (core.rawdata.write_bag; timed separately);
2. read the two rate fields (bags.reader.read_series, bulk mcap path);
3. check the time stamps and extract the random error (core.replay:
   check_timestamps + least-squares mean/trend removal);
4. scale it to 0.0001 deg/h;
5. the whole ``make_extra_gyro_noise`` and one 168-h pass over its chunks.

Prints samples/s per step; target: read + extract + scale in "a few seconds".
Usage: python bench/bench_replay.py [--hours 7] [--storage mcap|sqlite3] [--keep]
"""

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from space_stable_ins.bags import rawdata as rawbag
from space_stable_ins.bags import replay as replay_bag
from space_stable_ins.bags.reader import read_series
from space_stable_ins.core import replay
from space_stable_ins.core import units as u
from space_stable_ins.core.noise import CHUNK_S


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=7.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    ap.add_argument("--keep", action="store_true", help="keep the bag in /tmp")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="ssins_bench_replay_"))
    bag = root / f"raw_{args.hours:g}h_{args.storage}"
    n = round(args.hours * 3600 * args.rate)
    try:
        t0 = time.perf_counter()
        info = rawbag.write_bag(bag, None, args.rate, args.hours, seed=1, storage=args.storage)
        t_syn = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
        print(f"synthesise + write {n} samples ({args.storage}, {size:.0f} MiB): {t_syn:6.2f} s  "
              f"{n / t_syn:10.3g} samples/s   (RMS {info['rms_x_deg_h']:.4g} deg/h)")

        t0 = time.perf_counter()
        s = read_series(bag, "/comag/raw", ["rate_x", "rate_y"])
        t_read = time.perf_counter() - t0
        print(f"read 2 fields                        : {t_read:6.2f} s  {n / t_read:10.3g} samples/s")

        t0 = time.perf_counter()
        grid = replay.check_timestamps(s.t_ns)
        es = {}
        for f in ("rate_x", "rate_y"):
            es[f], _ = replay.extract_random_error(replay.to_grid(s.values[f], grid), grid.dt, "linear")
        t_ext = time.perf_counter() - t0
        print(f"check stamps + extract (2 fields)    : {t_ext:6.2f} s  {n / t_ext:10.3g} samples/s")

        t0 = time.perf_counter()
        for f in es:
            es[f], _ = replay.scale_to_level(es[f], 1e-4 * u.DEG_PER_HOUR)
        t_sc = time.perf_counter() - t0
        print(f"scale (2 fields)                     : {t_sc:6.2f} s  {n / t_sc:10.3g} samples/s")
        tot = t_read + t_ext + t_sc
        print(f"read + extract + scale               : {tot:6.2f} s  {n / tot:10.3g} samples/s")

        t0 = time.perf_counter()
        noise = replay_bag.make_extra_gyro_noise({"file": str(bag), "level_deg_h": 1e-4}, args.rate, 168 * 3600.0)
        t_mk = time.perf_counter() - t0
        print(f"make_extra_gyro_noise (3 axes)       : {t_mk:6.2f} s  {n / t_mk:10.3g} samples/s")
        m = int(CHUNK_S * args.rate)
        chunks = int(168 * 3600 / CHUNK_S)
        t0 = time.perf_counter()
        acc = 0.0
        for c in range(chunks):
            acc += float(noise(c, m)[-1, 0])
        t_ch = time.perf_counter() - t0
        print(f"168 h of replay chunks ({chunks} x {m})  : {t_ch:6.2f} s  "
              f"{chunks * m / t_ch:10.3g} samples/s  (checksum {acc:.3e})")
        assert np.isfinite(acc)
    finally:
        if args.keep:
            print(f"bag kept: {bag}")
        else:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
