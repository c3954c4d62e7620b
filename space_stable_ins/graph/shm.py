"""Fast DDS shared-memory files left by a run's dead processes (/dev/shm), removed at the run's end.

Fast DDS keeps each participant's segment (``fastrtps_<id>``) and each listening port
(``fastrtps_port<N>``, ``sem.fastrtps_port<N>_mutex``) as files, each with a ``_el`` lock file that
its owner holds (flock) while it lives.  A process killed with SIGKILL leaves them; Fast DDS
reclaims some of them later, not all.  A file whose lock nobody holds belongs to a dead process;
only files created since the run started are taken (the run's own), never a live one's.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

SHM = Path("/dev/shm")


def _owner_alive(lock: Path) -> bool:
    try:
        fd = os.open(lock, os.O_RDWR)
    except OSError:
        return True                     # gone or not ours to judge
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


def clean_dead_segments(since: float, shm: Path = SHM) -> list[str]:
    """Remove the Fast DDS files created at or after wall time ``since`` whose owner is dead; their names."""
    removed: list[str] = []
    try:
        locks = [p for p in shm.glob("fastrtps_*_el")]
    except OSError:
        return removed
    for lock in locks:
        base = lock.name[:-len("_el")]
        try:
            if lock.stat().st_mtime < since:
                continue
        except OSError:
            continue
        if _owner_alive(lock):
            continue
        for name in (base, lock.name, f"sem.{base}_mutex"):
            try:
                (shm / name).unlink()
                removed.append(name)
            except OSError:
                pass
    return removed
