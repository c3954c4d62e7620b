"""Realtime pacing of the whole graph: how close to its wall-clock schedule the simulator publishes.

``ssins graph --pacing realtime`` on config/default.yaml at 200 Hz, real-time factor 1, with every
node and the recorder running on this machine.  Prints, from the simulator's final diagnostics
(read back from the bag): the share of samples published within 1 ms of schedule (goal >= 99.9 %),
the worst lateness, the deadline misses (later than one sample period), the gimbal-command latency
(publish of sample j to the arrival of its command), and the machine's load.

It first measures the machine's own floor: a bare busy loop records every stall of its thread (a
virtual machine's host can deschedule a vCPU; no priority inside the guest prevents that), and
counts the 200-Hz deadlines such a stall would push more than 1 ms late.  No publisher on this
machine can do better than that share.  (The probe runs at normal priority: a SCHED_FIFO busy loop
is throttled by the kernel for 50 ms of every second, sched_rt_runtime_us.)

    .venv/bin/python bench/bench_realtime.py [--hours 0.05] [--rtf 1.0]
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from space_stable_ins.graph.runner import GraphOptions, format_report, run_graph
from space_stable_ins.resources import config_path

GOAL = 0.999
PERIOD = 0.005


def machine_floor(seconds, tolerance=1e-3):
    """Share of 200-Hz deadlines that no thread here could meet within ``tolerance``: a busy loop
    notes every stall; deadline d is lost if a stall starts by d and lasts past d + tolerance."""
    stalls = []
    t0 = last = time.perf_counter()
    while last - t0 < seconds:
        now = time.perf_counter()
        if now - last > 2e-4:
            stalls.append((last - t0, now - t0))
        last = now
    n = int(seconds / PERIOD)
    lost = set()
    for s, e in stalls:
        k = int(-(-s // PERIOD))                    # deadlines after the stall began ...
        while k * PERIOD + tolerance < e and k < n:   # ... pushed past d + tolerance
            lost.add(k)
            k += 1
    worst = max((e - s for s, e in stalls), default=0.0)
    return 1.0 - len(lost) / n, len(stalls), worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=0.05)
    ap.add_argument("--rtf", type=float, default=1.0)
    ap.add_argument("--floor-s", type=float, default=30.0, help="seconds of the machine-floor probe (0: skip)")
    args = ap.parse_args()
    if args.floor_s > 0:
        floor, n_stalls, worst = machine_floor(args.floor_s)
        print(f"machine floor ({args.floor_s:g} s busy loop, idle otherwise): {n_stalls} stalls > 0.2 ms, worst "
              f"{1e3 * worst:.1f} ms; best possible share within 1 ms at 200 Hz: {100 * floor:.3f} %")
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_graph(GraphOptions(scenario_file=str(config_path("default.yaml")), record=str(Path(tmp) / "rt.mcap"),
                                     hours=args.hours, pacing="realtime", real_time_factor=args.rtf, quiet=True))
        if not res.ok:
            print(format_report(res))
            return 1
        sim = res.diagnostics["ssins: sensor simulator"]
    share = float(sim["lateness_share_within_1ms"])
    print(f"realtime graph: {res.n_samples} samples at 200 Hz x {args.rtf:g} ({args.hours:g} h sim) in "
          f"{res.sim_wall_s:.1f} s wall; all five processes on {os.cpu_count()} CPUs "
          f"(load average before {load0[0]:.2f}, after {os.getloadavg()[0]:.2f})")
    print(f"  published within 1 ms of schedule: {100 * share:.3f} % ({sim['lateness_within_1ms']} of "
          f"{sim['lateness_samples']}); goal {100 * GOAL:.1f} %: {'met' if share >= GOAL else 'NOT met'}")
    print(f"  lateness: mean {float(sim['lateness_mean_ms']):.3f} ms, worst {float(sim['lateness_worst_ms']):.2f} ms; "
          f"deadline misses (later than one 5-ms period) {sim['deadline_misses']}")
    if "command_latency_mean_ms" in sim:
        print(f"  gimbal command latency: mean {float(sim['command_latency_mean_ms']):.2f} ms, max "
              f"{float(sim['command_latency_max_ms']):.2f} ms over {sim['command_latency_samples']} commands")
    print(f"  bag: /ssins/imu {res.bag_counts.get('/ssins/imu')} of {res.n_samples}; status {res.status}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
