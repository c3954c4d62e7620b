"""End-to-end throughput of the node graph: IMU messages/s through all four nodes + bag_recorder.

The ``ssins graph`` code path (graph.runner.run_graph): sensor_simulator, gimbal_controller,
mechanization, error_monitor and bag_recorder as separate processes on config/default.yaml at
200 Hz IMU / 10 Hz navigation, recording an mcap bag.  Reports

* IMU msg/s (samples / wall time from the first /clock to the simulator's exit) and the
  real-time factor; target >= 3000 IMU msg/s (goal 5000);
* dropped messages: IMU samples published (the simulator's final diagnostics) vs recorded (in
  the bag) vs processed by each consumer (gimbal commands, navigation steps x samples per step,
  matched error fixes x samples per step, the nodes' own 'dropped' counters): must all be 0;
* what bounds it: CPU time per IMU sample of each process (utime + stime from /proc/<pid>/stat,
  first /clock to the end), the CPU utilisation of the machine during the run, and the rates
  each process alone could sustain;
* baselines (``--baselines``): the same flow control with stand-in nodes (bench/standin.py, no
  navigation maths: rclpy/DDS cost alone), and the stand-in simulator with the recorder only.

* side by side (``--vs REF``): the same ``ssins graph`` run of this tree and of git revision REF (checked
  out into a temporary worktree, run with PYTHONPATH on it), alternating ``--pairs`` times; prints each
  run's IMU msg/s and CPU per sample, and the ratio pair by pair.

Usage: python bench/bench_graph.py [--hours 0.05] [--rate 200] [--domain-id N] [--storage mcap]
       [--baselines] [--dds-profile auto|tuned|none|FILE] [--window N] [--strict] [--keep]
       [--vs REF [--pairs 3]]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from space_stable_ins.bags import runbag
from space_stable_ins.graph.runner import GraphOptions, format_report, run_graph
from space_stable_ins.resources import config_path

TARGET = 3000.0
STANDIN = [sys.executable, str(Path(__file__).with_name("standin.py"))]
STANDIN_TOPICS = ["/ssins/imu", "/ssins/gimbal/angles", "/ssins/truth/fix", "/clock", "/ssins/gimbal/command",
                  "/ssins/nav/fix", "/ssins/error/position", "/ssins/error/analytic", "/ssins/flow/ack"]


def run(label, root, args, **kw):
    if args.window:
        params = kw.setdefault("node_params", {})
        params.setdefault("sensor_simulator", {})["window_samples"] = args.window
    opts = GraphOptions(scenario_file=str(config_path("default.yaml")), record=str(root / f"{label}.mcap"),
                        hours=args.hours, imu_rate=args.rate, nav_rate=10.0, storage=args.storage,
                        domain_id=args.domain_id, summary=str(root / f"{label}.summary.json"),
                        progress_every=5.0, dds_profile=args.dds_profile, quiet=True, **kw)
    res = run_graph(opts)
    if not res.ok:
        print(format_report(res))
        raise SystemExit(f"bench_graph: the {label} run failed: {res.failure}")
    return res


def cpu_table(res):
    n = res.n_samples
    ncpu = os.cpu_count() or 1
    lines = []
    total = sum(res.cpu_run_s.values())
    for name, s in sorted(res.cpu_run_s.items(), key=lambda kv: -kv[1]):
        us = 1e6 * s / n
        lines.append(f"    {name:<18} {us:7.0f} us/sample  {100 * s / res.run_wall_s:5.1f} % of a CPU  "
                     f"(alone at most {1e6 / us if us else float('inf'):7.0f} samples/s)")
    util = total / (res.run_wall_s * ncpu)
    lines.append(f"    {'all':<18} {1e6 * total / n:7.0f} us/sample  = {100 * util:.0f} % of {ncpu} CPUs "
                 f"-> CPU-bound ceiling ~{ncpu * 1e6 * n / (1e6 * total):.0f} samples/s")
    if res.machine_busy is not None:
        lines.append(f"    machine (all processes, /proc/stat) busy {100 * res.machine_busy:.0f} % of {ncpu} CPUs "
                     f"during the run ({100 * (res.machine_busy - util):.0f} % other processes)")
        util = max(util, res.machine_busy)
    return "\n".join(lines), util


def drops(res):
    """Published vs recorded vs processed IMU samples, and the nodes' dropped counters."""
    n, spn = res.n_samples, res.scenario.samples_per_nav
    counts = res.bag_counts or {}
    diag = runbag.last_diagnostics(res.record)
    sim = diag.get("ssins: sensor simulator", {})
    published = int(sim.get("samples_published", -1))
    rows = {"published (simulator)": published, "recorded (bag /ssins/imu)": counts.get("/ssins/imu", 0),
            "processed gimbal_controller (commands)": counts.get("/ssins/gimbal/command", 0),
            "processed mechanization (nav fixes x spn)": counts.get("/ssins/nav/fix", 0) * spn,
            "processed error_monitor (errors x spn)": counts.get("/ssins/error/position", 0) * spn}
    lost = {k: n - v for k, v in rows.items()}
    dropped = {name: int(v.get("dropped", 0)) for name, v in diag.items() if "dropped" in v}
    em = res.monitor_summary or {}
    if "dropped_messages" in em:
        dropped["ssins: navigation error (summary)"] = int(em["dropped_messages"])
    return rows, lost, dropped


def report(label, res, show_drops=True):
    print(f"== {label}: {res.n_samples} IMU samples at {res.scenario.imu_rate:g} Hz "
          f"({res.scenario.duration / 3600:g} h sim)")
    rtf = res.scenario.duration / res.run_wall_s
    print(f"  {res.imu_rate_msgs:7.0f} IMU msg/s, real-time factor {rtf:.1f}x, run {res.run_wall_s:.1f} s "
          f"(+ {res.wall_s - res.run_wall_s:.1f} s start-up/shutdown), longest stall {res.max_stall_s:.2f} s"
          + (f"; stalls > 1 s (sim s, wall s, oldest ack): {res.stalls}" if res.stalls else ""))
    table, util = cpu_table(res)
    print("  CPU per IMU sample during the run (utime+stime, /proc/<pid>/stat):")
    print(table)
    ok = True
    if show_drops:
        rows, lost, dropped = drops(res)
        print("  IMU samples: " + ", ".join(f"{k} {v}" for k, v in rows.items()))
        bad = {k: v for k, v in lost.items() if v} | {k: v for k, v in dropped.items() if v}
        print(f"  dropped: {sum(lost.values()) + sum(dropped.values())} "
              f"({bad or 'none'}); node counters {dropped}")
        ok = not bad
    return ok, util


def run_tree(tree, root, label, args):
    """``ssins graph`` of the code in ``tree`` as a subprocess; (IMU msg/s, CPU us per sample, ok)."""
    record = root / label
    env = dict(os.environ, PYTHONPATH=str(tree), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-c", "import sys; from space_stable_ins.cli import main; sys.exit(main())", "graph",
           "--scenario", str(Path(tree) / "config" / "default.yaml"), "--hours", str(args.hours),
           "--imu-rate", str(args.rate), "--nav-rate", "10", "--record", str(record)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=root)
    # the run folder's (rosbag2 layout), or beside a single-file bag (older revisions)
    summaries = sorted((root / label).glob("summary.json")) or sorted(root.glob(f"{label}*summary.json"))
    if not summaries:
        print(f"  {label}: no summary ({r.returncode}): {r.stdout[-500:]} {r.stderr[-500:]}")
        return 0.0, 0.0, False
    g = json.loads(summaries[0].read_text())["graph"]
    cpu = sum((g.get("cpu_run_s") or {}).values())
    n = g.get("n_samples_planned") or g["n_samples"]
    return g["imu_msgs_per_s"] or 0.0, 1e6 * cpu / n, bool(g["ok"])


def side_by_side(args, root):
    """This tree against git revision ``args.vs``, alternating runs (A B A B ...)."""
    here = Path(__file__).resolve().parents[1]
    old = root / "old-tree"
    subprocess.run(["git", "-C", str(here), "worktree", "add", "--detach", "-q", str(old), args.vs], check=True)
    try:
        ratios = []
        print(f"side by side: this tree vs {args.vs}, {args.hours:g} h at {args.rate:g} Hz, {args.pairs} pairs "
              f"(load before: {os.getloadavg()[0]:.2f})")
        for i in range(args.pairs):
            new_rate, new_cpu, new_ok = run_tree(here, root, f"new{i}", args)
            old_rate, old_cpu, old_ok = run_tree(old, root, f"old{i}", args)
            ratio = new_rate / old_rate if old_rate else float("nan")
            ratios.append(ratio)
            print(f"  pair {i + 1}: this tree {new_rate:7.0f} IMU msg/s ({new_cpu:5.0f} us CPU/sample, "
                  f"{'ok' if new_ok else 'FAILED'}), {args.vs} {old_rate:7.0f} ({old_cpu:5.0f} us, "
                  f"{'ok' if old_ok else 'FAILED'}): ratio {ratio:.2f}")
        ratios.sort()
        print(f"  ratio this tree / {args.vs}: median {ratios[len(ratios) // 2]:.2f} "
              f"(min {ratios[0]:.2f}, max {ratios[-1]:.2f})")
    finally:
        subprocess.run(["git", "-C", str(here), "worktree", "remove", "--force", str(old)], check=False)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=0.05, help="sim hours (default 0.05 = 36000 samples)")
    ap.add_argument("--rate", type=float, default=200.0, help="IMU rate, Hz")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    ap.add_argument("--dds-profile", default="auto", help="auto, tuned, none or a Fast DDS XML file "
                    "(see graph.runner.FAST_DDS_PROFILE)")
    ap.add_argument("--window", type=int, default=None, help="sensor_simulator window_samples (default: its own)")
    ap.add_argument("--baselines", action="store_true", help="also the stand-in (transport-only) runs")
    ap.add_argument("--strict", action="store_true", help="exit 1 below the target or with drops")
    ap.add_argument("--keep", action="store_true", help="keep the bags (printed path)")
    ap.add_argument("--vs", default=None, metavar="REF", help="also run git revision REF, alternating")
    ap.add_argument("--pairs", type=int, default=3, help="--vs: alternating pairs of runs")
    args = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    root = Path(tempfile.mkdtemp(prefix="ssins_bench_graph_"))
    try:
        if args.vs:
            side_by_side(args, root)
            return 0
        res = run("graph", root, args, read_counts=True)
        ok, util = report("full graph (4 nodes + bag_recorder)", res)
        rate = res.imu_rate_msgs
        worst = max(res.cpu_run_s, key=res.cpu_run_s.get)
        print(f"  bound: {'CPU (machine saturated)' if util > 0.85 else 'latency / flow control'}; "
              f"largest share {worst} ({100 * res.cpu_run_s[worst] / sum(res.cpu_run_s.values()):.0f} %)")
        print(f"  target >= {TARGET:.0f} IMU msg/s: {'met' if rate >= TARGET else 'NOT met'} ({rate:.0f})")
        if args.baselines:
            exes = {n: [*STANDIN, n] for n in ("sensor_simulator", "gimbal_controller", "mechanization",
                                               "error_monitor")}
            b = run("standins", root, args, executables=exes,
                    node_params={"bag_recorder": {"wait_for": STANDIN_TOPICS}})
            report("baseline: stand-in nodes, same flow control, no maths", b, show_drops=False)
            r = run("recorder", root, args, executables=exes, nodes=("sensor_simulator", "bag_recorder"),
                    node_params={"sensor_simulator": {"consumers": ["bag_recorder"]},
                                 "bag_recorder": {"wait_for": ["/ssins/imu", "/ssins/gimbal/angles"]}})
            report("baseline: stand-in simulator + bag_recorder only", r, show_drops=False)
        if args.keep:
            print(f"bags kept in {root}")
        if args.strict and (not ok or rate < TARGET):
            return 1
        return 0
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
