"""A batch run as a user starts it: the scenario's raw-data replay read from its bag, progress on stderr,
and optionally the run's bag (bags/batchbag.py).  Used by ``ssins run`` and the main job."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from .bags import batchbag, replay
from .bags.writer import check_new_bag_path, is_bag_dir
from .core import batch, units
from .progress import Progress

if TYPE_CHECKING:
    from collections.abc import Callable, Mapping
    from pathlib import Path

    from .core.batch import BatchResult
    from .core.scenario import Scenario


class RunError(Exception):
    """The run cannot be made as asked (message names the problem)."""


def check_record(record: str | Path, force: bool = False) -> Path:
    """The bag path to write (BagWriteError / RunError naming what is wrong), before the run starts."""
    path = check_new_bag_path(record)
    if path.exists() and not force:
        raise RunError(f"--record {record}: exists already (use --force to replace it)")
    if path.exists() and not is_bag_dir(path):
        raise RunError(f"--record {record}: exists and is not a bag; not replacing it")
    return path


def _say(text):
    print(text, flush=True)


def run_batch(scn: Scenario, record: str | Path | None = None, storage: str | None = None, force: bool = False,
              label: str | None = None, out: Callable[[str], None] = _say) -> tuple[BatchResult, dict[str, Any] | None]:
    """The batch engine on ``scn`` (with its raw-data replay, if any) with progress; with ``record`` also its
    bag (``storage`` default: sqlite3 for a ``.db3`` path, else mcap).  Returns (BatchResult, bag info or None)."""
    if record:
        path = check_record(record, force)
        storage = storage or ("sqlite3" if path.suffix == ".db3" else "mcap")
    n = scn.n_samples
    out(f"scenario {scn.name}: {scn.duration / units.HOUR:g} h, IMU {scn.imu_rate:g} Hz "
        f"({n / 1e6:.3g} M samples per channel), navigation {scn.nav_rate:g} Hz"
        + (f", raw-data replay {scn.replay.get('file')}" if scn.replay else ""))
    extra = replay.scenario_noise(scn, progress=Progress("read the raw-data replay")) if scn.replay else None
    t0 = time.perf_counter()
    res = batch.run(scn, progress=Progress(label or f"batch {scn.name}"), extra_gyro_noise=extra)
    run_s = time.perf_counter() - t0
    bag = None
    if record:
        # not a gap: storage was set above, whenever record is given
        bag = batchbag.write_batch_bag(record, res, storage, overwrite=force, progress=Progress("write bag"))  # type: ignore[arg-type]
        bag["run_s"] = run_s
    return res, bag


def format_bag(bag: Mapping[str, Any]) -> str:
    n = sum(bag["counts"].values())
    return (f"wrote bag {bag['path']} ({bag['storage']}): {n} messages on {len(bag['counts'])} topics, "
            f"{bag['bytes'] / 1e6:.2f} MB, written in {bag['write_s']:.2f} s (batch run {bag['run_s']:.1f} s)")
