"""The Fast DDS files of a run's dead processes are removed, a live owner's and older ones never."""

import fcntl
import os
import time

from space_stable_ins.graph.shm import clean_dead_segments


def test_only_dead_owners_files_since_the_start_are_removed(tmp_path):
    old = tmp_path / "fastrtps_0ld"
    for name in ("fastrtps_dead", "fastrtps_dead_el", "sem.fastrtps_dead_mutex", "fastrtps_live", "fastrtps_live_el",
                 "fastrtps_0ld", "fastrtps_0ld_el"):
        (tmp_path / name).write_bytes(b"")
    os.utime(old, (time.time() - 3600,) * 2)
    os.utime(tmp_path / "fastrtps_0ld_el", (time.time() - 3600,) * 2)
    since = time.time() - 60
    holder = os.open(tmp_path / "fastrtps_live_el", os.O_RDWR)
    fcntl.flock(holder, fcntl.LOCK_EX)                  # a live participant holds its lock
    try:
        removed = clean_dead_segments(since, shm=tmp_path)
    finally:
        os.close(holder)
    assert sorted(removed) == ["fastrtps_dead", "fastrtps_dead_el", "sem.fastrtps_dead_mutex"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fastrtps_0ld", "fastrtps_0ld_el", "fastrtps_live",
                                                          "fastrtps_live_el"]
