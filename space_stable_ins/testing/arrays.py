"""Bags as numpy arrays for tests: :class:`BagData` (any graph or batch bag) gives :class:`TopicData` per topic,
every numeric field of the message one array (fixed arrays such as a NavSatFix ``position_covariance`` as an
(n, 9) array), several topics read in one pass over the bag."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

_ELEMENT = re.compile(r"^(.*)\[(\d+)\]$")


class _Group:
    """``data.vector`` of a TopicData: its sub-fields as attributes (``data.vector.x``)."""

    def __init__(self, data: TopicData, prefix: str) -> None:
        self._data, self._prefix = data, prefix

    def __getattr__(self, name: str) -> Any:
        return self._data._field(f"{self._prefix}.{name}")


class TopicData:
    """One topic: ``stamps`` (header stamps, s; the bag's times for types without a header), and one numpy
    array per numeric field, by dotted name (``data["vector.x"]``) or as attributes (``data.vector.x``,
    ``data.latitude``, ``data.position_covariance`` (n, 9)).  ``t`` is ``stamps``."""

    def __init__(self, topic: str, msgtype: str, stamps: np.ndarray, fields: dict[str, np.ndarray]) -> None:
        self.topic, self.msgtype, self.t, self.fields = topic, msgtype, stamps, fields

    @property
    def stamps(self) -> np.ndarray:
        return self.t

    def _field(self, name: str) -> Any:
        if name in self.fields:
            return self.fields[name]
        if any(f.startswith(name + ".") for f in self.fields):
            return _Group(self, name)
        raise AttributeError(f"{self.topic} ({self.msgtype}) has no numeric field {name!r}; it has "
                             f"{', '.join(self.fields)}")

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self._field(name)
        except AttributeError as exc:
            raise KeyError(str(exc)) from None

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name in ("topic", "msgtype", "t", "fields"):
            raise AttributeError(name)
        return self._field(name)

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        return f"<TopicData {self.topic} ({self.msgtype}): {len(self)} messages, fields {list(self.fields)}>"


def _arrays(values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """float64 arrays by field; the elements ``name[i]`` of a fixed array stacked into one (n, count) array."""
    out: dict[str, Any] = {}
    parts: dict[str, dict[int, np.ndarray]] = {}
    for name, v in values.items():
        m = _ELEMENT.match(name)
        if m:
            parts.setdefault(m.group(1), {})[int(m.group(2))] = v
        else:
            out[name] = np.asarray(v, np.float64)
    for name, cols in parts.items():
        out[name] = np.column_stack([np.asarray(cols[i], np.float64) for i in sorted(cols)])
    return out


def _decoded(msgtype: str, log_ns: np.ndarray, datas: list[bytes],
             what: str) -> tuple[np.ndarray | None, dict | None]:
    """(stamps s, {field: array}) of the serialized messages of one topic (the package's bulk codec)."""
    from ..bags import cdr
    from ..bags.typestore import get_typestore
    layout = cdr.build_layout(get_typestore(), msgtype) if msgtype else None
    if layout is None:
        return None, None
    M, lengths = cdr.stack_messages(datas)
    names = layout.numeric_fields()
    vals = cdr.decode(M, lengths, layout, names, what=what)
    ns = cdr.stamps_ns(vals) if "header.stamp.sec" in vals else log_ns
    vals = {k: v for k, v in vals.items() if not k.startswith("header.stamp.")}
    return ns * 1e-9, _arrays(vals)


def _deserialized(messages: list[Any], log_ns: np.ndarray) -> tuple[np.ndarray, dict]:
    """Fallback for types the package's codec cannot walk (a user's own type, sequences of messages)."""
    def leaves(obj: Any, prefix: str, out: dict) -> None:
        for name in getattr(obj, "__dataclass_fields__", {}):
            v = getattr(obj, name)
            path = prefix + name
            if isinstance(v, (bool, int, float, np.integer, np.floating)):
                out[path] = float(v)
            elif isinstance(v, np.ndarray) and v.dtype.kind in "iuf" and v.ndim == 1:
                out[path] = v.astype(float)
            elif hasattr(v, "__dataclass_fields__"):
                leaves(v, path + ".", out)
    rows = []
    for m in messages:
        row: dict[str, Any] = {}
        leaves(m, "", row)
        rows.append(row)
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec if hasattr(m, "header") else t * 1e-9
                       for m, t in zip(messages, log_ns, strict=True)])
    fields = {}
    for k in (rows[0] if rows else {}):
        if k.startswith("header.stamp."):
            continue
        try:
            fields[k] = np.array([r[k] for r in rows], dtype=float)
        except (KeyError, ValueError):      # a sequence whose length varies: not an array
            continue
    return stamps, fields


class BagData:
    """A bag (graph or batch) as numpy arrays: ``topics`` {topic: (type, count)}, :meth:`topic` ->
    :class:`TopicData`, :meth:`read` several topics in one pass, ``scenario`` (the run's)."""

    def __init__(self, path: str | Path, topics: dict[str, tuple[str, int]] | None = None) -> None:
        self.path = Path(path)
        self._topics = topics
        self._custom: dict[str, str] | None = None
        self._cache: dict[str, TopicData] = {}

    def _info(self) -> None:
        from ..bags import reader
        info, self._custom = reader.bag_info(self.path)
        self._topics = {x: (i.msgtype, i.count) for x, i in info.items()}

    @property
    def topics(self) -> dict[str, tuple[str, int]]:
        if self._topics is None:
            self._info()
        assert self._topics is not None     # read by _info
        return self._topics

    @property
    def custom_data(self) -> dict[str, str]:
        if self._custom is None:
            self._info()
        assert self._custom is not None     # read by _info
        return self._custom

    def topic(self, name: str, fields: list[str] | None = None) -> TopicData:
        """Every numeric field of ``name``, or only ``fields`` (raises TopicNotFoundError naming the topics there
        are)."""
        data = self.read([name])[name]
        if fields is None:
            return data
        return TopicData(name, data.msgtype, data.stamps, {f: data[f] for f in fields})

    def read(self, names: list[str]) -> dict[str, TopicData]:
        """Several topics in one pass over the bag."""
        from ..bags import reader
        from ..bags.errors import TopicNotFoundError
        missing = [x for x in names if x not in self.topics]
        if missing:
            raise TopicNotFoundError(f"{self.path}: no topic {missing[0]}; it has {', '.join(sorted(self.topics))}")
        todo = [x for x in dict.fromkeys(names) if x not in self._cache]
        if todo:
            raw: dict[str, tuple[list, list]] = {x: ([], []) for x in todo}
            for topic, t_ns, data in reader.iter_raw(self.path, set(todo)):
                raw[topic][0].append(t_ns)
                raw[topic][1].append(bytes(data))
            for x in todo:
                msgtype = self.topics[x][0]
                log_ns = np.asarray(raw[x][0], np.int64)
                stamps, fields = _decoded(msgtype, log_ns, raw[x][1], f"{self.path}: topic {x}")
                if stamps is None or fields is None:
                    msgs = [m for _, _, m in reader.iter_messages(self.path, {x})]
                    stamps, fields = _deserialized(msgs, log_ns)
                order = np.argsort(stamps, kind="stable")
                self._cache[x] = TopicData(x, msgtype, stamps[order], {k: v[order] for k, v in fields.items()})
        return {x: self._cache[x] for x in names}

    @property
    def scenario(self) -> Any:
        """The scenario the run was made with (stored in the bag)."""
        from ..bags import runbag
        from ..core import scenario as scenario_mod
        return scenario_mod.loads(runbag.scenario_text(self.path))
