"""Benchmark of ``ssins raw import`` on a lab CSV: rows per second and peak memory, against the readers
one could build on.

A CSV ``time [s], rate_x [deg/h], rate_y [deg/h], rate_z [deg/h]`` at 200 Hz (values to 1e-6, as a
DAQ writes them) is written to /tmp, then each reader runs in a fresh process (so the peak memory is
its own: Linux VmHWM, reset after the imports; growth over the process after its imports):

* ``numpy.loadtxt`` (whole file) and ``pandas.read_csv`` (C engine, whole file and in chunks of
  200,000 rows);
* ``pyarrow.csv.read_csv`` (whole file, threads) and ``pyarrow.csv.open_csv`` (streaming, serial);
* this package: the text source alone (pyarrow on line-aligned blocks, the comment/empty-line
  filter, line numbers), ``ssins raw import --dry-run`` (+ units and every check) and the whole import
  into an mcap bag (+ serialising and writing ComagnetometerSample messages).

Usage: python bench/bench_raw_import.py [--rows 5e6] [--repeat 3] [--only NAME ...] [--keep]
(``--rows 121e6``: the 7-day, 200-Hz, 3-axis log of the issue: about 5 GB of CSV, 15 GB of bag.)
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RUNS = ("numpy.loadtxt", "pandas.read_csv", "pandas.read_csv chunks", "pyarrow.read_csv",
        "pyarrow.open_csv", "ssins text source", "ssins import --dry-run", "ssins import -> bag")


def _status(key):
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith(key + ":"))


def _reset_peak():
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    return _status("VmRSS")


def write_csv(path, rows, rate=200.0, block=1_000_000):
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pcsv
    rng = np.random.default_rng(1)
    with open(path, "wb") as f:
        f.write(b"time [s],rate_x [deg/h],rate_y [deg/h],rate_z [deg/h]\n")
        for a in range(0, rows, block):
            n = min(block, rows - a)
            cols = {"t": np.round((a + np.arange(n)) / rate, 3)}
            for c in "xyz":
                cols[c] = np.round(0.01 + 0.5 * rng.standard_normal(n), 6)
            buf = pa.BufferOutputStream()
            pcsv.write_csv(pa.table(cols), buf, pcsv.WriteOptions(include_header=False))
            f.write(buf.getvalue().to_pybytes())


def child(name, path, out):
    """Run one reader; print JSON {rows, seconds, growth} (growth: peak RSS over the RSS after imports)."""
    import numpy as np
    import pandas as pd
    import pyarrow as pa
    import pyarrow.csv as pcsv

    from space_stable_ins.labdata import importer
    from space_stable_ins.labdata.textsource import TextSource
    types = {c: pa.float64() for c in ("time [s]", "rate_x [deg/h]", "rate_y [deg/h]", "rate_z [deg/h]")}
    opts = dict(file=path, time="time", rate_hz=200.0, axes={"x": "rate_x", "y": "rate_y", "z": "rate_z"},
                msgtype="imu")
    base = _reset_peak()
    t0 = time.perf_counter()
    if name == "numpy.loadtxt":
        rows = np.loadtxt(path, delimiter=",", skiprows=1).shape[0]
    elif name == "pandas.read_csv":
        rows = len(pd.read_csv(path, dtype=np.float64))
    elif name == "pandas.read_csv chunks":
        rows = sum(len(c) for c in pd.read_csv(path, dtype=np.float64, chunksize=200_000))
    elif name == "pyarrow.read_csv":
        rows = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(column_types=types)).num_rows
    elif name == "pyarrow.open_csv":
        reader = pcsv.open_csv(path, read_options=pcsv.ReadOptions(use_threads=False),
                               convert_options=pcsv.ConvertOptions(column_types=types))
        rows = sum(b.num_rows for b in reader)
    elif name == "ssins text source":
        rows = sum(v.shape[0] for _, _, v in TextSource(path).chunks([0, 1, 2, 3]))
    elif name == "ssins import --dry-run":
        rows = importer.run_import(importer.ImportOptions(**opts, dry_run=True)).checker.rows_in
    elif name == "ssins import -> bag":
        rows = importer.run_import(importer.ImportOptions(**opts, out=out, force=True)).written
    else:
        raise SystemExit(f"unknown run {name!r}")
    el = time.perf_counter() - t0
    print(json.dumps({"rows": int(rows), "seconds": el, "growth": _status("VmHWM") - base}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=float, default=5e6)
    ap.add_argument("--only", nargs="*", choices=RUNS, default=None)
    ap.add_argument("--repeat", type=int, default=3, help="passes over the readers; the best of each is shown")
    ap.add_argument("--keep", action="store_true", help="keep the CSV and the bag in /tmp")
    ap.add_argument("--child", nargs=3, metavar=("NAME", "CSV", "BAG"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return
    rows = int(args.rows)
    root = Path(tempfile.mkdtemp(prefix="ssins_bench_raw_import_"))
    csv = root / "lab.csv"
    try:
        t0 = time.perf_counter()
        write_csv(csv, rows)
        print(f"wrote {csv}: {rows} rows, {csv.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - t0:.1f} s; "
              f"load average {os.getloadavg()[0]:.1f}")
        best = {}
        for rep in range(args.repeat):          # interleaved, so a change of machine load hits every reader
            for name in args.only or RUNS:
                if name == "numpy.loadtxt" and rows > 20_000_000:
                    continue
                proc = subprocess.run([sys.executable, __file__, "--child", name, str(csv), str(root / "bag")],
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    print(f"{name}: failed: {proc.stderr.strip().splitlines()[-1]}")
                    continue
                r = json.loads(proc.stdout.strip().splitlines()[-1])
                if name not in best or r["seconds"] < best[name]["seconds"]:
                    best[name] = r
            print(f"pass {rep + 1}/{args.repeat} done; load average {os.getloadavg()[0]:.1f}", flush=True)
        print(f"{'reader':<26} {'rows/s':>10} {'seconds':>8} {'peak memory growth':>20}   (best of {args.repeat})")
        for name, r in best.items():
            print(f"{name:<26} {r['rows'] / r['seconds']:10.3g} {r['seconds']:8.2f} {r['growth'] / 2**20:15.0f} MiB")
        if "numpy.loadtxt" not in best and (args.only is None or "numpy.loadtxt" in args.only):
            print("numpy.loadtxt skipped (> 20 M rows: the whole file in memory)")
        print(f"load average {os.getloadavg()[0]:.1f} at the end")
    finally:
        if args.keep:
            print(f"kept {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
