"""rosbag2 conventions and the bag layer's failure modes.

* one run is one folder: ``out/run/`` holds ``run_0.mcap`` (``run_0.db3``), ``metadata.yaml``
  (``ros_distro: jazzy``) and the run's sidecars, and rosbags, mcap_ros2 and ssins read it unchanged;
* two identical writes give identical bytes, whatever rclpy left in the alignment bytes;
* a closed bag with bytes flipped inside a chunk: ``ssins bag info`` reports it, the ``mcap``
  library's verifying read finds it, ``ssins bag repair`` drops that chunk and keeps the rest;
* a full disk (a 3-MiB tmpfs): the writer raises one BagWriteError naming the file and ENOSPC, the
  flushed part repairs with ``--out`` on another file system, a repair whose output disk is full is
  one line naming the errno and leaves no work directory;
* ``ssins bag info``: tainted, mixed time bases, QoS, every ssins.* custom_data entry.
"""

import errno
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from space_stable_ins.bags import cdr, runbag
from space_stable_ins.bags.errors import BagWriteError
from space_stable_ins.bags.typestore import get_typestore
from space_stable_ins.bags.writer import BagWriter, is_bag_dir
from space_stable_ins.cli import main as ssins
from space_stable_ins.commands.bag import info_lines

VEC = "geometry_msgs/msg/Vector3Stamped"
DATA_QOS = type("Q", (), runbag.DATA_QOS)


def _vec_rows(n, t0_ns=5_000_000, frame="ned"):
    enc = cdr.StampedEncoder(get_typestore(), VEC, frame)
    stamps = t0_ns + np.arange(n, dtype=np.int64) * 5_000_000
    return stamps, enc.encode(stamps, np.column_stack([np.arange(n) * 1.0, -np.arange(n) * 0.5, np.full(n, 2.0)]))


def _bag(path, storage="mcap", n=2000, custom=None, topics=("/v",), flush_every=3000):
    stamps, M = _vec_rows(n)
    with BagWriter(path, storage) as w:
        for topic in topics:
            conn = w.add_topic(topic, VEC, DATA_QOS)
            for k, (t, row) in enumerate(zip(stamps.tolist(), M, strict=True), 1):
                w.write(conn, t, row.tobytes())
                if k % flush_every == 0:
                    w.flush()                       # a chunk per flush, as the recorder makes them
        for k, v in (custom or {}).items():
            w.set_custom_data(k, v)
    return stamps


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_run_is_one_rosbag2_folder_that_every_reader_reads(tmp_path, storage):
    from rosbags.highlevel import AnyReader
    bag = tmp_path / "out" / "run"
    runbag.logs_dir(bag).mkdir(parents=True)                # a launcher starts the logs first
    assert is_bag_dir(bag)                                  # sidecars only: --force may replace it
    _bag(bag, storage, n=50)
    with pytest.raises(BagWriteError, match="exists already"):
        BagWriter(bag, storage)
    runbag.counts_path(bag).write_text('{"counts": {"/v": 50}}\n')
    runbag.summary_path(bag).write_text("{}\n")
    (runbag.logs_dir(bag) / "bag_recorder.log").write_text("ok\n")
    ext = "mcap" if storage == "mcap" else "db3"
    assert sorted(p.name for p in bag.iterdir()) == sorted(["counts.json", "logs", "metadata.yaml", "summary.json",
                                                            f"run_0.{ext}"])
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == "jazzy" and info["relative_file_paths"] == [f"run_0.{ext}"]
    assert info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == 5000
    with AnyReader([bag]) as r:
        assert sum(1 for _ in r.messages()) == 50
    assert runbag.metadata_counts(bag) == {"/v": 50}
    assert re.search(r"/v +geometry_msgs/msg/Vector3Stamped +50 +QoS: reliable keep_last\(5000\) volatile",
                     "\n".join(info_lines(runbag.summary(bag))))
    if storage == "mcap":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
        with open(bag / "run_0.mcap", "rb") as fh:
            got = [m.vector.x for _, _, _, m in make_reader(fh, decoder_factories=[DecoderFactory()])
                   .iter_decoded_messages()]
        assert got == [float(i) for i in range(50)]
    else:
        import sqlite3
        with sqlite3.connect(bag / "run_0.db3") as con:
            assert con.execute("SELECT ros_distro FROM schema").fetchone() == ("jazzy",)


def test_identical_writes_give_identical_bytes_whatever_rclpy_left_in_the_padding(tmp_path):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import NavSatFix
    for name, junk in (("a", 0x00), ("b", 0x5A)):
        with BagWriter(tmp_path / name / "run") as w:
            conn = w.add_topic("/fix", "sensor_msgs/msg/NavSatFix")
            for k in range(20):
                m = NavSatFix()
                m.header.frame_id, m.latitude = "stable_element", k * 1e-3
                raw = bytearray(serialize_message(m))
                for a, b in cdr.padding("sensor_msgs/msg/NavSatFix", 15):
                    raw[a:b] = bytes([junk]) * (b - a)
                w.write(conn, k + 1, bytes(raw))
    assert (tmp_path / "a" / "run" / "run_0.mcap").read_bytes() == (tmp_path / "b" / "run" / "run_0.mcap").read_bytes()


def _flip_inside_second_chunk(f):
    from space_stable_ins.bags import mcapfile
    scan = mcapfile.scan(f)
    assert len(scan.chunks) >= 3 and not scan.damaged
    second = scan.chunks[1]
    data = bytearray(f.read_bytes())
    for k in range(8):                                      # bytes of messages inside the chunk's data
        data[(second.start + second.end) // 2 + k] ^= 0xFF
    f.write_bytes(bytes(data))
    return sum(len(p) for p in second.index.values())


def test_a_closed_bag_with_a_damaged_chunk_is_reported_and_repaired(tmp_path, capsys):
    from mcap.reader import make_reader
    from mcap.stream_reader import CRCValidationError
    bag = tmp_path / "run"
    _bag(bag, n=12000)                                      # four chunks
    lost = _flip_inside_second_chunk(bag / "run_0.mcap")
    assert (bag / "metadata.yaml").exists()                 # closed
    assert ssins(["bag", "info", str(bag)]) == 2
    out = capsys.readouterr().out
    assert re.search(r"DAMAGED: run_0\.mcap: the damaged chunk at offset \d+ \(CRC mismatch", out), out
    with open(bag / "run_0.mcap", "rb") as fh, pytest.raises(CRCValidationError):
        for _ in make_reader(fh, validate_crcs=True).iter_messages():     # the library's verifying read
            pass
    assert ssins(["bag", "repair", str(bag), "--quiet"]) == 0          # no --force, nothing deleted by hand
    out = capsys.readouterr().out
    assert "closed, but chunks of it are damaged" in out and f"{12000 - lost} messages recovered" in out
    assert runbag.metadata_counts(bag) == {"/v": 12000 - lost} and (tmp_path / "run.orig").is_dir()
    assert ssins(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "(partial: data was dropped)" in out and "dropped: run_0.mcap: the damaged chunk" in out


@pytest.fixture
def small_disk(tmp_path):
    """A 3-MiB tmpfs (root only); skipped where it cannot be mounted."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root?)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_is_one_error_and_the_flushed_part_repairs_elsewhere(tmp_path, small_disk, capsys):
    bag = small_disk / "run"
    stamps, M = _vec_rows(40000)
    w = BagWriter(bag).open()
    conn = w.add_topic("/v", VEC)
    written = flushed = 0
    with pytest.raises(BagWriteError) as err:
        for t, row in zip(stamps.tolist(), M, strict=True):
            w.write(conn, t, row.tobytes())
            written += 1
            if written % 2000 == 0:
                w.flush()
                flushed = written
    msg = str(err.value)
    assert "\n" not in msg and str(bag / "run_0.mcap") in msg and "ENOSPC" in msg and "errno 28" in msg, msg
    assert flushed > 0
    with pytest.raises(BagWriteError, match="ENOSPC"):     # every later call: the same error
        w.close()
    assert not (bag / "metadata.yaml").exists()
    # repair on the full disk: one line naming the errno, no work directory left behind
    assert ssins(["bag", "repair", str(bag), "--quiet", "--force"]) == 2
    err_line = capsys.readouterr().err.strip()
    assert err_line.count("\n") == 0 and "Traceback" not in err_line, err_line
    assert "ENOSPC" in err_line and "repair failed, the original is untouched" in err_line, err_line
    assert sorted(p.name for p in small_disk.iterdir()) == ["run"]
    # with --out on another file system: the flushed part is back
    out = tmp_path / "fixed"
    assert ssins(["bag", "repair", str(bag), "--out", str(out), "--quiet", "--force"]) == 0
    assert runbag.metadata_counts(out)["/v"] == flushed
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("fixed")) == ["fixed"]
    assert sorted(p.name for p in small_disk.iterdir()) == ["run"]


def test_info_shows_tainted_time_bases_and_every_ssins_entry(tmp_path):
    bag = tmp_path / "run"
    stamps, M = _vec_rows(10)
    wall, Mw = _vec_rows(3, t0_ns=1_797_435_495_000_000_000)
    imported = {"source": "comag_2024-03-01.csv", "bytes": 123456, "sha256": "ab" * 32, "options": {"rate_hz": 200}}
    with BagWriter(bag) as w:
        a, d = w.add_topic("/v", VEC), w.add_topic("/diagnostics", VEC)
        for t, row in zip(stamps.tolist(), M, strict=True):
            w.write(a, t, row.tobytes())
        for t, row in zip(wall.tolist(), Mw, strict=True):
            w.write(d, t, row.tobytes())
        w.set_custom_data(runbag.TAINTED_KEY, yaml.safe_dump({"topics": ["/v"], "first_ns": 10_000_000,
                                                              "last_ns": 20_000_000, "reason": "foreign publisher"}))
        w.set_custom_data("ssins.import", yaml.safe_dump(imported, sort_keys=False))
    assert runbag.tainted(bag) == {"topics": ["/v"], "first_ns": 10_000_000, "last_ns": 20_000_000,
                                   "reason": "foreign publisher"}
    text = "\n".join(info_lines(runbag.summary(bag)))
    assert "TAINTED: messages that may not be the run's own on /v, bag time 0.010000 .. 0.020000 s" in text
    assert "MIXED TIME BASES: wall-clock stamps on /diagnostics; sim time on /v" in text
    assert "ssins.import:\n    source: comag_2024-03-01.csv\n    bytes: 123456\n    sha256: " + "ab" * 32 in text
    assert "      rate_hz: 200" in text and "2026-" in text          # the wall-clock end as a date
    _bag(tmp_path / "clean", n=3)
    assert runbag.tainted(tmp_path / "clean") is None


class _ReadOnly:
    """A fault-injecting file object: every write fails as on a read-only file system."""

    def write(self, _data):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    def flush(self):
        pass


def test_the_writer_names_the_errno_of_any_failed_write(tmp_path):
    """Any OSError, not only ENOSPC (here EROFS, injected under the MCAP writer)."""
    w = BagWriter(tmp_path / "ro").open()
    conn = w.add_topic("/v", VEC)
    w._st.fh = _ReadOnly()
    stamps, M = _vec_rows(5)
    w.write(conn, int(stamps[0]), M[0].tobytes())
    with pytest.raises(BagWriteError, match=r"ro_0\.mcap: Read-only file system \(EROFS, errno 30\)"):
        w.flush()
    with pytest.raises(BagWriteError, match="EROFS"):
        w.write(conn, int(stamps[1]), M[1].tobytes())
    assert Path(tmp_path / "ro" / "ro_0.mcap").exists() and not (tmp_path / "ro" / "metadata.yaml").exists()
