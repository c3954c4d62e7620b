"""Long fuzz run of the node graph (run on demand; the CI part is test/test_fuzz.py).

Malformed messages (random fields, NaN/inf, bad stamps, wrong frame_id, 64-kB strings) on every
input topic of a running lockstep graph (sensor_simulator, gimbal_controller, mechanization,
error_monitor, started as a user would): by default 10,000 per topic, so each node gets 20,000.
Prints what was sent, what each node dropped by reason, whether every node lived to the end,
and the navigation against the batch engine (the run's results must be unchanged).

    .venv/bin/python bench/fuzz_nodes.py [--per-topic 10000] [--hours 0.03] [--seed 0]
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from space_stable_ins.graph.domain import lease_domain
from space_stable_ins.testing import ROS_ENV

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
from nodefuzz import fuzz_graph  # the test helper, after its directory is on the path


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-topic", type=int, default=10000)
    ap.add_argument("--hours", type=float, default=0.03)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with lease_domain(None, environ={}) as lease, tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, **ROS_ENV, ROS_DOMAIN_ID=str(lease.domain))
        print(f"fuzz: starting a {args.hours:g}-h lockstep graph on domain {lease.domain} and sending "
              f"{args.per_topic} malformed messages per input topic (several minutes) ...", flush=True)
        t0 = time.monotonic()
        r = fuzz_graph(tmp, env, n_per_topic=args.per_topic, hours=args.hours, seed=args.seed, timeout_s=1800)
        wall = time.monotonic() - t0
    print(f"fuzz: {r['sent_total']} malformed messages in {wall:.1f} s into a {args.hours:g}-h lockstep graph "
          f"({r['n_samples']} samples)")
    for topic, kinds in r["sent"].items():
        print(f"  sent {topic:24s} " + ", ".join(f"{k} {n}" for k, n in kinds.items()))
    for node, drops in sorted(r["dropped"].items()):
        print(f"  {node}: dropped {sum(drops.values())}: " + "; ".join(f"{k} {n}" for k, n in sorted(drops.items())))
    print(f"  exit codes {r['exit_codes']} (130: alive until stopped), tracebacks {r['tracebacks']}, "
          f"callback errors {r['callback_errors']}")
    print(f"  navigation: {r['fixes']} / {r['n_nav']} fixes, max |graph - batch| {r['max_nav_diff_nmi']:.3g} nmile")
    ok = (r["tracebacks"] == 0 and r["fixes"] == r["n_nav"] and r["max_nav_diff_nmi"] < 1e-6
          and r["exit_codes"]["sensor_simulator"] == 0)
    print("fuzz: " + ("OK: no node died, results unchanged" if ok else "PROBLEM"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
