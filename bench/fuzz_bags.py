"""Long corrupted-bytes fuzz of the bag reader (the CI part is test/test_bag_fuzz.py).

Damages a small valid mcap and sqlite3 bag many times (random byte changes, truncations, zeroed
blocks, metadata.yaml changes; test/bagfuzz.py) and reads each with read_series, bag_info and
iter_messages.  Prints per storage how many outcomes were the original data, a one-line
BagError, data that is not the original (undetectable damage) and anything else (a bug; the
first ones are printed).  Exit status 1 if there was a bug.

Usage: python bench/fuzz_bags.py [--cases 2000] [--seed 1] [--storage mcap sqlite3]
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from bagfuzz import run

from space_stable_ins.progress import Progress


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=2000, help="damaged copies per storage (default 2000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--storage", nargs="+", choices=("mcap", "sqlite3"), default=["mcap", "sqlite3"])
    args = ap.parse_args()
    failed = False
    for storage in args.storage:
        progress = Progress(f"fuzz {storage}")
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="ssins_fuzz_") as root:
            counts, bugs, _wrong = run(root, storage, args.cases, args.seed,
                                       on_case=lambda i, _c, progress=progress: progress(i / args.cases))
        el = time.perf_counter() - t0
        print(f"{storage}: {args.cases} damaged bags in {el:.0f} s: original data {counts['correct']}, "
              f"BagError {counts['bag_error']}, other data (undetected damage) {counts['wrong']}, "
              f"other exception {counts['bug']}")
        for b in bugs[:5]:
            print(f"  BUG {b}")
        failed = failed or bool(bugs)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
