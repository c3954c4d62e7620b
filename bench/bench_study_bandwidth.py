"""Benchmark: the default bandwidth study (`ssins study bandwidth`: 14 rows, window method, 2 workers).

Prints the up-front estimate, the wall time, the CPU time of the process and the machine load before and
after (the machine is shared: wall ~ CPU / 2 only on an idle 2-core machine). Target: <= 5 min on 2 cores.
Run: .venv/bin/python bench/bench_study_bandwidth.py [--method full --hours 24] [--workers W]
"""

import argparse
import os
import time

from space_stable_ins.core import scenario
from space_stable_ins.resources import config_path
from space_stable_ins.studies import bandwidth


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=("window", "full"), default="window")
    ap.add_argument("--hours", type=float, default=168.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    scn = scenario.load(config_path("platform_sea_state.yaml"))
    options = bandwidth.StudyOptions(full=args.method == "full", hours=args.hours, workers=args.workers)
    est = bandwidth.estimate_seconds(scn, options)
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    result = bandwidth.run_bandwidth_study(scn, options)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ok = sum(r.status == "ok" for r in result.rows)
    print(f"study bandwidth, method {args.method}, {args.hours:g} h, {len(result.rows)} rows ({ok} ran), "
          f"{args.workers} workers: wall {wall:.0f} s = {wall / 60:.1f} min (estimate {est / 60:.1f} min), CPU "
          f"{cpu:.0f} s = {cpu / 60:.1f} min; load average before {load0:.2f}, after {os.getloadavg()[0]:.2f}; "
          f"target 5 min on 2 cores")


if __name__ == "__main__":
    main()
