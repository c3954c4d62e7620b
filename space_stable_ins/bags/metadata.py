"""rosbag2's ``metadata.yaml`` (version 9, what ROS 2 Jazzy writes), for the writer and for repair, and the
names rosbag2 gives a bag's files.

``ros2 bag record -o out/run`` writes the directory ``out/run/`` holding ``run_0.mcap`` (or
``run_0.db3``) and ``metadata.yaml``; :func:`storage_file` gives that name.  A bag directory whose
name ends in ``.mcap`` / ``.db3`` (older scripts of this package) keeps its name; the storage
file is named without that suffix: ``out/x.mcap/x_0.mcap``.
"""

from dataclasses import dataclass
from pathlib import Path

import yaml

#: libyaml's emitter when PyYAML has it: a graph bag's metadata in ~6 ms instead of ~45 ms, at every close
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
BAG_VERSION = 9             # what ROS 2 Jazzy's rosbag2 writes
ROS_DISTRO = "jazzy"
SUFFIXES = {"mcap": ".mcap", "sqlite3": ".db3"}


def bag_stem(bag: Path) -> str:
    """The bag directory's name without a trailing .mcap / .db3."""
    name = Path(bag).name
    for suffix in SUFFIXES.values():
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[:-len(suffix)]
    return name


def storage_file(bag: Path, storage: str, index: int = 0) -> Path:
    """``<bag>/<stem>_<index>.mcap`` (or ``.db3``), as rosbag2 names its storage files."""
    return Path(bag) / f"{bag_stem(bag)}_{index}{SUFFIXES[storage]}"


@dataclass
class Topic:
    """One connection of a bag (a topic with one type), as metadata.yaml lists it."""
    name: str
    msgtype: str
    serialization_format: str = "cdr"
    qos: list | None = None         # offered_qos_profiles: rosbag2 v9 dicts
    type_hash: str = ""
    count: int = 0


def qos_list(text: str) -> list:
    """offered_qos_profiles as stored in a channel or a topics row (YAML text) -> v9 dicts ([] if unreadable)."""
    from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
    try:
        return dump_qos_v9(parse_qos(text))
    except Exception:       # noqa: BLE001 - unreadable QoS: none (readers use defaults)
        return []


def qos_text(profiles: list) -> str:
    """v9 dicts -> the YAML text rosbag2 stores per channel / topics row."""
    return _dump(list(profiles)).strip() if profiles else ""


def bag_metadata(storage: str, files: list, per_file: list, custom: dict, compression: str = "") -> dict:
    """The ``rosbag2_bagfile_information`` dict.  ``per_file``: ``[(topics, t_min, t_max)]`` in the order
    of ``files`` (``topics``: [:class:`Topic`] with their counts in that file)."""
    merged: dict[tuple[str, str], Topic] = {}
    for topics, _, _ in per_file:
        for t in topics:
            key = (t.name, t.msgtype)
            if key in merged:
                merged[key].count += t.count
            else:
                merged[key] = Topic(t.name, t.msgtype, t.serialization_format, t.qos, t.type_hash, t.count)
    file_info, starts, ends = [], [], []
    for f, (topics, t0, t1) in zip(files, per_file, strict=True):
        n = sum(t.count for t in topics)
        if n:
            starts.append(t0)
            ends.append(t1)
        file_info.append({"path": Path(f).name, "starting_time": {"nanoseconds_since_epoch": t0 if n else 0},
                          "duration": {"nanoseconds": t1 - t0 if n else 0}, "message_count": n})
    start, end = (min(starts), max(ends)) if starts else (0, 0)
    return {"version": BAG_VERSION, "storage_identifier": storage,
            "relative_file_paths": [Path(f).name for f in files],
            "duration": {"nanoseconds": end - start}, "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(t.count for t in merged.values()),
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": t.serialization_format,
                                    "offered_qos_profiles": list(t.qos or []), "type_description_hash": t.type_hash},
                 "message_count": t.count} for t in merged.values()],
            "compression_format": compression, "compression_mode": "", "files": file_info,
            "custom_data": dict(custom) or None, "ros_distro": ROS_DISTRO}


def serialized(info: dict) -> str:
    """The text rosbag2 stores inside the storage file (the MCAP metadata record, the db3 metadata row)."""
    return _dump(info)


def _dump(data: object) -> str:
    return yaml.dump(data, Dumper=_DUMPER, sort_keys=False)


def write_yaml(bag: Path, info: dict) -> Path:
    """``<bag>/metadata.yaml`` (written to a temporary name first: it appears whole or not at all)."""
    path = Path(bag) / "metadata.yaml"
    tmp = path.with_name("metadata.yaml.tmp")
    try:
        tmp.write_text(_dump({"rosbag2_bagfile_information": info}), encoding="utf-8")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
