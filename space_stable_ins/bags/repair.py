"""``ssins bag repair``: make a bag whose recording was interrupted (SIGKILL, crash, full disk) whole again.

The rosbag2 ``reindex`` of this package, for the two storages it writes.  Like rosbag2's
reindexer it takes everything from the storage files (topics, types, QoS, counts, start and
duration) and writes metadata.yaml; unlike it, it also rebuilds what an unclosed MCAP file
lacks for its readers (rosbags needs the summary and footer):

* mcap (:mod:`mcapfile`): every chunk that checks out (sizes, decompression, CRC, every inner
  record whole) is kept as it is, a damaged chunk (also in a closed bag: bytes flipped inside
  it) and a truncated trailing record are dropped and named, the message indexes are rebuilt
  from the chunks and a summary section and footer are written;
* sqlite3: a copy of the .db3 is opened read-write with its -wal / -journal (SQLite then keeps
  exactly the committed transactions), checked (``quick_check``), turned back into a
  self-contained rollback-journal file and given its ``metadata`` row.

When the metadata is gone, the scenario and the run id are restored into custom_data from the
recorded /ssins/scenario and /ssins/run messages.

Never destructive: the repaired bag is built in ``<bag>.repairing`` next to the original (with
``out``: ``<out>.repairing`` next to ``out``, so that a full disk under the original does not
matter) and re-read with rosbags (every message; per-topic counts must equal the scan's); only
then is the original moved aside to ``<bag>.orig`` (removed with ``discard_original``) and the
repaired bag put in its place (or moved to ``out``, the original untouched).  A failure (a full
disk included) leaves no work directory behind.  Problems are :class:`BagError` subclasses with
one line naming the bag (a failed write: the file and the errno).
"""

import datetime
import json
import os
import re
import shutil
import sqlite3
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from . import mcapfile, reader, runbag
from . import metadata as meta
from .errors import BagError, BagFormatError, BagNotFoundError, BagWriteError
from .metadata import BAG_VERSION, Topic, bag_metadata
from .typestore import get_typestore
from .writer import write_failed

#: topics whose messages are kept in memory to restore custom_data
RESTORE_TOPICS = (runbag.TOPIC_SCENARIO, runbag.TOPIC_RUN)
MARKER = ".ssins_repair_in_progress"


@dataclass
class RepairReport:
    """What :func:`repair` did; ``counts`` are the messages per topic in the repaired bag."""
    bag: Path
    storage: str
    files: list
    counts: dict
    types: dict
    start_ns: int = 0
    end_ns: int = 0
    dropped: list = field(default_factory=list)       # what was left out, one line each
    restored: list = field(default_factory=list)      # custom_data keys restored from messages
    output: Path | None = None
    original: Path | None = None          # where the original now is (None: removed, or untouched at ``bag``)
    intact: bool = False            # nothing to repair; nothing written
    verified: bool = False
    damaged_closed: bool = False    # the bag was closed, but chunks of it did not check out

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))


def mcap_topics(scan: "mcapfile.McapScan") -> list:
    """The :class:`Topic` per channel of a scan (type from the channel's schema)."""
    store = get_typestore()
    out = []
    for cid, ch in sorted(scan.channels.items()):
        schema = scan.schemas.get(ch.schema_id)
        name = schema.name if schema else ""
        qos = meta.qos_list(ch.metadata.get("offered_qos_profiles", ""))
        out.append(Topic(ch.topic, name, ch.message_encoding, qos,
                         _type_hash(store, name, mcapfile.schema_text(schema) if schema else ""),
                         scan.counts.get(cid, 0)))
    return out


def _type_hash(store, msgtype, msgdef):
    """The RIHS01 hash of ``msgtype`` when the bag's definition is the one this package knows, else ''."""
    try:
        if msgtype in store.fielddefs and store.generate_msgdef(msgtype, ros_version=2)[0] == msgdef:
            return store.hash_rihs01(msgtype)
    except Exception:       # noqa: BLE001 - a foreign or broken definition: no hash
        pass
    return ""


# --------------------------------------------------------------------------------- sqlite3

@dataclass
class Db3Scan:
    path: Path                      # the recovered copy
    topics: list
    t_min: int
    t_max: int
    small: dict                     # topic -> [message data]
    custom: dict                    # custom_data from the metadata table (if it was closed once)
    dropped: list


def recover_db3(src: Path, dst: Path) -> Db3Scan:
    """Copy ``src`` (.db3 with its -wal / -journal) to ``dst``, let SQLite recover the committed state there,
    check it and make it a self-contained rollback-journal file; returns a :class:`Db3Scan`."""
    dst = Path(dst)
    shutil.copy2(src, dst)
    for side in ("-wal", "-journal"):
        s = src.with_name(src.name + side)
        if s.exists():
            shutil.copy2(s, dst.with_name(dst.name + side))
    try:
        con = sqlite3.connect(dst)
        try:
            check = con.execute("PRAGMA quick_check").fetchall()
            if check != [("ok",)]:
                first = str(check[0][0]).splitlines() if check else ["no answer"]
                raise BagFormatError(f"{src}: the sqlite3 storage is damaged beyond what repair restores "
                                     f"(quick_check: {' '.join(first[:2])})")
            con.execute("PRAGMA journal_mode=DELETE")
            cols = [r[1] for r in con.execute("PRAGMA table_info(topics)")]
            want = ["id", "name", "type", "serialization_format", "offered_qos_profiles"]
            if not set(want) <= set(cols):
                raise BagFormatError(f"{src}: not a rosbag2 sqlite3 storage (its topics table has {cols})")
            hashes = "type_description_hash" in cols
            rows = con.execute(f"SELECT {', '.join(want)}{', type_description_hash' if hashes else ''} "
                               "FROM topics ORDER BY id").fetchall()
            counts = dict(con.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
            t_min, t_max = con.execute("SELECT MIN(timestamp), MAX(timestamp) FROM messages").fetchone()
            topics, small, ids = [], {}, set()
            for r in rows:
                ids.add(r[0])
                topics.append(Topic(r[1], r[2], r[3], meta.qos_list(r[4] or ""), (r[5] if hashes else "") or "",
                                    counts.get(r[0], 0)))
                if r[1] in RESTORE_TOPICS:
                    small[r[1]] = [bytes(d) for (d,) in con.execute(
                        "SELECT data FROM messages WHERE topic_id = ? ORDER BY id LIMIT 100", (r[0],))]
            dropped = []
            orphans = sum(n for tid, n in counts.items() if tid not in ids)
            if orphans:
                dropped.append(f"{src.name}: {orphans} message(s) of topic ids not in its topics table")
            custom: dict[str, str] = {}
            if con.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'metadata'").fetchone():
                row = con.execute("SELECT metadata FROM metadata ORDER BY id DESC LIMIT 1").fetchone()
                custom = _custom_from_yaml(row[0]) if row else {}
            con.commit()
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise BagFormatError(f"{src}: the sqlite3 storage cannot be recovered ({exc})") from None
    for side in ("-wal", "-journal", "-shm"):
        dst.with_name(dst.name + side).unlink(missing_ok=True)
    return Db3Scan(dst, topics, int(t_min or 0), int(t_max or 0), small, custom, dropped)


def _store_db3_metadata(db3, version, metadata_text):
    """The ``metadata`` row rosbags / rosbag2 write at close (replacing an old one)."""
    con = sqlite3.connect(db3)
    try:
        if con.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'metadata'").fetchone():
            con.execute("DELETE FROM metadata")
            con.execute("INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)", (version, metadata_text))
            con.commit()
    finally:
        con.close()


# ---------------------------------------------------------------------------------- metadata

def _custom_from_yaml(text):
    try:
        info = yaml.safe_load(text)
        info = info.get("rosbag2_bagfile_information", info)
        custom = info.get("custom_data") or {}
        return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}
    except (yaml.YAMLError, AttributeError, TypeError):
        return {}


def _decode_strings(datas):
    store = get_typestore()
    out = []
    for d in datas:
        try:
            out.append(store.deserialize_cdr(d, "std_msgs/msg/String").data)
        except Exception:       # noqa: BLE001 - a damaged message: skip it
            continue
    return out


def restore_custom(custom: dict, small: dict) -> tuple[dict, list]:
    """custom_data with the scenario and run id restored from ``small`` ({topic: [message data]}).

    Returns ``(custom, restored keys)``.  The scenario is taken only if it parses as one.
    """
    custom = dict(custom)
    restored = []
    if not custom.get(runbag.SCENARIO_KEY):
        from ..core import scenario as scenario_mod
        for text in _decode_strings(small.get(runbag.TOPIC_SCENARIO, [])):
            try:
                scenario_mod.loads(text)
            except Exception:   # noqa: BLE001 - ScenarioError, YAML errors: not the run's scenario
                continue
            custom[runbag.SCENARIO_KEY] = text
            restored.append(f"{runbag.SCENARIO_KEY} (from {runbag.TOPIC_SCENARIO})")
            break
    if not custom.get(runbag.RUN_ID_KEY):
        ids, recorder_id = [], None
        for text in _decode_strings(small.get(runbag.TOPIC_RUN, [])):
            try:
                a = json.loads(text)
                rid = str(a.get("run_id") or "")
            except (ValueError, AttributeError):
                continue
            if rid:
                ids.append(rid)
                if a.get("node") == "bag_recorder":
                    recorder_id = recorder_id or rid
        best = recorder_id or (max(set(ids), key=ids.count) if ids else None)
        if best:
            custom[runbag.RUN_ID_KEY] = best
            restored.append(f"{runbag.RUN_ID_KEY} (from {runbag.TOPIC_RUN})")
    return custom, restored


# ---------------------------------------------------------------------------------- the bag

def _natural(p):
    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", p.name)]


def locate(path: str | Path) -> tuple:
    """``(bag, storage files, storage, standalone)`` for a bag directory or one of its storage files."""
    p = Path(path)
    if not p.exists():
        raise BagNotFoundError(f"bag {p} does not exist")
    if p.is_dir():
        mcaps, dbs = sorted(p.glob("*.mcap"), key=_natural), sorted(p.glob("*.db3"), key=_natural)
        if mcaps and dbs:
            raise BagFormatError(f"{p}: holds both .mcap and .db3 files; repair one storage at a time")
        if not mcaps and not dbs:
            raise BagFormatError(f"{p}: no .mcap or .db3 storage file in it; nothing to repair")
        return p, mcaps or dbs, "mcap" if mcaps else "sqlite3", False
    suffix = p.suffix.lower()
    if suffix not in (".mcap", ".db3"):
        raise BagFormatError(f"{p}: not a bag directory or an .mcap / .db3 storage file")
    parent = p.parent
    stems = (parent.name, meta.bag_stem(parent))
    if (parent / "metadata.yaml").exists() or any(p.stem == s or p.stem.startswith(s + "_") for s in stems):
        return locate(parent)
    return p, [p], "mcap" if suffix == ".mcap" else "sqlite3", True


def damage(files: list, storage: str) -> list:
    """The chunks of the bag's MCAP files that do not check out (CRC, sizes, inner records), one line each."""
    if storage != "mcap":
        return []
    out = []
    for f in files:
        try:
            out += mcapfile.scan(f).damaged
        except BagError as exc:
            out.append(str(exc))
    return out


def _intact(bag, files, storage):
    """``(topics, damaged)``: topics of the bag if it is closed, reads and every chunk checks out (else
    None); ``damaged``: the chunks of a closed bag that do not."""
    if reader.unclosed(bag):
        return None, []
    try:
        topics = reader.bag_topics(bag)
    except BagError:
        return None, []
    bad = damage(files, storage)
    return (None, bad) if bad else (topics, [])


def _unique(p):
    if not p.exists():
        return p
    k = 2
    while p.with_name(f"{p.name}-{k}").exists():
        k += 1
    return p.with_name(f"{p.name}-{k}")


def _work_dir(base):
    """``<base>.repairing``: the repaired bag is built there (``base``: the output, or the bag itself)."""
    tmp = base.with_name(base.name + ".repairing")
    if tmp.exists():
        if not (tmp / MARKER).exists():
            raise BagWriteError(f"{tmp} exists and is not a repair in progress; remove it first")
        shutil.rmtree(tmp)                  # a repair that was interrupted: the original is untouched
    try:
        tmp.mkdir()
        (tmp / MARKER).write_text("ssins bag repair works here; the original bag is untouched\n")
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise write_failed(exc.filename or tmp, exc) from None
    return tmp


def _swap(bag, target, discard):
    """Move the original aside to ``<bag>.orig`` (a storage file with its -wal / -journal / -shm, which
    belong to it and must not stay next to the repaired file) and the repaired ``target`` into its
    place; returns the backup's path (None once removed with ``discard``)."""
    backup = _unique(bag.with_name(bag.name + ".orig"))
    moved = [(bag, backup)]
    if bag.is_file():
        moved += [(s, backup.with_name(backup.name + side)) for side in ("-wal", "-journal", "-shm")
                  if (s := bag.with_name(bag.name + side)).exists()]
    for a, b in moved:
        os.rename(a, b)
    try:
        os.rename(target, bag)
    except OSError as exc:
        for a, b in reversed(moved):
            os.rename(b, a)
        raise BagWriteError(f"cannot put the repaired bag in place ({exc})") from None
    if not discard:
        return backup
    for _, b in moved:
        shutil.rmtree(b) if b.is_dir() else b.unlink()
    return None


def verify(bag: Path, expected: dict, progress: Callable[[float], None] | None = None) -> None:
    """Re-read the bag with rosbags (index and every message); BagFormatError unless the counts are ``expected``."""
    from rosbags.highlevel import AnyReader
    total = max(1, sum(expected.values()))
    try:
        r = AnyReader([bag], default_typestore=get_typestore())
        r.open()
        try:
            index = {t: i.msgcount for t, i in r.topics.items()}
            seen = dict.fromkeys(index, 0)
            for i, (conn, _t, _raw) in enumerate(r.messages(), 1):
                seen[conn.topic] += 1
                if progress is not None and i % 200_000 == 0:
                    progress(i / total)
        finally:
            r.close()
    except Exception as exc:    # noqa: BLE001 - whatever rosbags says, it did not verify
        raise BagFormatError(f"the repaired bag does not read with rosbags ({type(exc).__name__}: "
                             f"{reader._describe(exc)})") from None
    if not (index == seen == expected):
        diff = sorted(t for t in set(index) | set(seen) | set(expected)
                      if not (index.get(t) == seen.get(t) == expected.get(t)))
        t = diff[0]
        raise BagFormatError(f"the repaired bag does not verify: {t}: scan {expected.get(t)}, "
                             f"rosbags index {index.get(t)}, rosbags read {seen.get(t)}")


def _last_write_age(files):
    import time
    ages = [time.time() - q.stat().st_mtime for f in files
            for q in (f, f.with_name(f.name + "-wal"), f.with_name(f.name + "-journal")) if q.exists()]
    return min(ages) if ages else float("inf")


def repair(path: str | Path, *, out: str | Path | None = None, discard_original: bool = False,
           progress: Callable[[str, float], None] | None = None, idle_s: float = 0.0) -> RepairReport:
    """Repair the bag at ``path`` (see the module docstring); returns a :class:`RepairReport`.

    ``out``: write the repaired bag there (a new path, any file system) and leave the original as it is.
    ``discard_original``: remove the original after the repaired bag verified (else it is kept as
    ``<bag>.orig``).  ``progress(label, fraction)`` while copying ("copy") and verifying ("verify").
    ``idle_s``: refuse a bag whose storage was written to less than this long ago (a recording that
    is still going on must not be moved away under its recorder).
    """
    bag, files, storage, standalone = locate(path)
    topics, damaged = _intact(bag, files, storage)
    if topics is not None:
        return RepairReport(bag, storage, files, {t: i.count for t, i in topics.items()},
                            {t: i.msgtype for t, i in topics.items()}, intact=True, output=bag)
    age = _last_write_age(files)
    if age < idle_s and not damaged:
        raise BagWriteError(f"{bag}: written to {max(age, 0.0):.1f} s ago: if it is still being recorded, stop "
                            "the recorder first (a live recorder flushes every second)")
    if out is not None:
        out = Path(out)
        if out.exists():
            raise BagWriteError(f"{out} exists already; choose another output")
        if not out.parent.is_dir():
            raise BagWriteError(f"{out.parent} is not a directory")
    untouched = f"{bag}: repair failed, the original is untouched"
    try:
        tmp = _work_dir(out if out is not None else bag)
    except BagError as exc:
        raise type(exc)(f"{untouched}: {exc}") from None
    try:
        report = _build(bag, files, storage, standalone, tmp,
                        None if progress is None else lambda f: progress("copy", f))
        report.damaged_closed = bool(damaged)
        target = tmp / files[0].name if standalone else tmp
        if progress is not None:
            progress("copy", 1.0)
        verify(target, report.counts, None if progress is None else lambda f: progress("verify", f))
        if progress is not None:
            progress("verify", 1.0)
        report.verified = True
        (tmp / MARKER).unlink()
        if out is not None:
            os.rename(target, out)          # same file system: the work directory is next to ``out``
            report.output, report.original = out, bag
        else:
            report.output, report.original = bag, _swap(bag, target, discard_original)
    except BagError as exc:
        raise type(exc)(f"{untouched}: {exc}") from None
    except (OSError, sqlite3.Error) as exc:
        raise BagWriteError(f"{untouched}: {write_failed(getattr(exc, 'filename', None) or tmp, exc)}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return report


def _existing_custom(bag, standalone):
    meta_file = None if standalone else bag / "metadata.yaml"
    if meta_file is not None and meta_file.exists():
        try:
            return _custom_from_yaml(meta_file.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError):       # unreadable: rebuilt from the bag's own records
            return {}
    return {}


def write_mcap(scan: "mcapfile.McapScan", dst: Path, metadata_text: str,
               progress: Callable[[float], None] | None = None) -> None:
    """The whole chunks of ``scan.path`` (read again by the library, as they are) in a new MCAP file
    ``dst`` with their rebuilt message indexes, the schemas and channels, the rosbag2 metadata record,
    the summary and the footer."""
    total = max(1, scan.end)
    with open(scan.path, "rb") as fi, open(dst, "xb", buffering=0) as fo:
        w = mcapfile.McapWriter(fo)
        w.start(scan.header)
        for sid, s in sorted(scan.schemas.items()):
            w.add_schema(s.name, s.encoding, s.data, sid=sid, inline=("schema", sid) in scan.outside)
        for cid, c in sorted(scan.channels.items()):
            w.add_channel(c.topic, c.message_encoding, c.schema_id, c.metadata, cid=cid,
                          inline=("channel", cid) in scan.outside)
        for entry in scan.chunks:
            w.add_chunk(mcapfile.read_chunk(fi, entry), entry.index, entry.t0, entry.t1)
            if progress is not None:
                progress(min(1.0, entry.end / total))
        w.add_metadata("rosbag2", {"serialized_metadata": metadata_text})
        w.finish()


def _build(bag, files, storage, standalone, tmp, progress):
    custom = _existing_custom(bag, standalone)
    dropped, small, per_file, scans = [], {}, [], []
    if storage == "mcap":
        for f in files:
            scan = mcapfile.scan(f, RESTORE_TOPICS)
            scans.append(scan)
            dropped += scan.damaged
            if not custom and "rosbag2" in scan.metadata:
                custom = _custom_from_yaml(scan.metadata["rosbag2"].get("serialized_metadata", ""))
            for cid, datas in scan.small.items():
                small.setdefault(scan.channels[cid].topic, []).extend(datas)
            per_file.append((mcap_topics(scan), scan.t_min, scan.t_max))
    else:
        for f in files:
            db = recover_db3(f, tmp / f.name)
            scans.append(db)
            dropped += db.dropped
            custom = custom or db.custom
            for topic, datas in db.small.items():
                small.setdefault(topic, []).extend(datas)
            per_file.append((db.topics, db.t_min, db.t_max))
    custom, restored = restore_custom(custom, small)
    custom[runbag.REPAIR_KEY] = yaml.safe_dump({
        "repaired": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "by": "ssins bag repair", "dropped": dropped or None, "restored": restored or None}, sort_keys=False)
    info = bag_metadata(storage, files, per_file, custom)
    inner = meta.serialized(info)
    if storage == "mcap":
        total = max(1, sum(s.end for s in scans))
        done = 0
        for f, scan in zip(files, scans, strict=True):
            step = (lambda x, d=done, s=scan: progress((d + x * s.end) / total)) if progress else None
            write_mcap(scan, tmp / f.name, inner, step)
            done += scan.end
    else:
        for f in files:
            _store_db3_metadata(tmp / f.name, BAG_VERSION, inner)
    if not standalone:
        meta.write_yaml(tmp, info)
    counts, types = {}, {}
    for topics, _, _ in per_file:
        for t in topics:
            counts[t.name] = counts.get(t.name, 0) + t.count
            types.setdefault(t.name, t.msgtype)
    start = info["starting_time"]["nanoseconds_since_epoch"]
    return RepairReport(bag, storage, list(files), counts, types, start, start + info["duration"]["nanoseconds"],
                        dropped, restored)
