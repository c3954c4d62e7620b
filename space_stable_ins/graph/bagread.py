"""Read a recorded graph bag back with rosbags (no ROS needed).

Also the proof that a bag is readable: every error is a :class:`BagReadError`
naming the bag and what is wrong with it.
"""

import struct
from pathlib import Path

import numpy as np

from ..core import units

CUSTOM_SCENARIO_KEY = "ssins.scenario"


class BagReadError(Exception):
    """A bag is missing, truncated or not a rosbag2 bag."""


def _typestore():
    from ..nodes.bag_recorder import project_typestore
    return project_typestore()


def open_reader(path):
    """An opened rosbags Reader; BagReadError with the reason if the bag cannot be opened."""
    from rosbags.rosbag2 import Reader
    path = Path(path)
    if not path.exists():
        raise BagReadError(f"bag {str(path)!r} does not exist")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:        # noqa: BLE001 - rosbags raises several types
        raise BagReadError(f"bag {str(path)!r} is not readable: {type(exc).__name__}: {exc}") from None
    return reader


def _iter(reader, path, topics=None):
    conns = [c for c in reader.connections if topics is None or c.topic in topics]
    if topics is not None and not conns:
        return
    try:
        yield from reader.messages(connections=conns)
    except Exception as exc:        # noqa: BLE001
        raise BagReadError(f"bag {str(path)!r} is damaged: {type(exc).__name__}: {exc}") from None


def topic_counts(path):
    """Messages per topic, counted by reading every message (not from the metadata)."""
    reader = open_reader(path)
    try:
        counts = {c.topic: 0 for c in reader.connections}
        for conn, _t, _data in _iter(reader, path):
            counts[conn.topic] += 1
        return counts
    finally:
        reader.close()


def metadata_counts(path):
    reader = open_reader(path)
    try:
        return {c.topic: c.msgcount for c in reader.connections}
    finally:
        reader.close()


def custom_data(path):
    reader = open_reader(path)
    try:
        meta = getattr(reader.storage, "metadata", None)
        return dict(getattr(meta, "custom", None) or {})
    finally:
        reader.close()


def scenario_text(path):
    """The scenario YAML of the run: bag metadata custom_data, else the /ssins/scenario message."""
    text = custom_data(path).get(CUSTOM_SCENARIO_KEY)
    if text:
        return text
    reader = open_reader(path)
    try:
        ts = _typestore()
        for conn, _t, data in _iter(reader, path, {"/ssins/scenario"}):
            return ts.deserialize_cdr(data, conn.msgtype).data
    finally:
        reader.close()
    raise BagReadError(f"bag {str(path)!r} holds no scenario")


def _vector3stamped(data):
    """(stamp s, x, y, z) of a geometry_msgs/Vector3Stamped CDR message."""
    fmt = "<" if data[1] == 1 else ">"
    sec, nsec, n = struct.unpack_from(fmt + "iII", data, 4)
    pos = 16 + n
    pos = 4 + ((pos - 4 + 7) & ~7)          # 8-byte alignment, relative to the CDR body
    x, y, z = struct.unpack_from(fmt + "ddd", data, pos)
    return sec + nsec * 1e-9, x, y, z


def vector3_series(path, topics):
    """{topic: (t (n,) s, xyz (n, 3))} of Vector3Stamped topics, in stamp order."""
    reader = open_reader(path)
    rows = {t: [] for t in topics}
    try:
        for conn, _t, data in _iter(reader, path, set(topics)):
            if conn.msgtype != "geometry_msgs/msg/Vector3Stamped":
                raise BagReadError(f"{conn.topic} in {path}: type {conn.msgtype}, expected Vector3Stamped")
            try:
                rows[conn.topic].append(_vector3stamped(data))
            except struct.error as exc:
                raise BagReadError(f"{conn.topic} in {path}: bad message: {exc}") from None
    finally:
        reader.close()
    out = {}
    for topic, r in rows.items():
        a = np.array(r, float).reshape(-1, 4)
        a = a[np.argsort(a[:, 0], kind="stable")]
        out[topic] = (a[:, 0], a[:, 1:])
    return out


def error_series(path):
    """Position errors from the bag, nmile: dict t, lat, lon (/ssins/error/position: x north, y east,
    metres) and t_analytic, analytic_lat, analytic_lon (/ssins/error/analytic)."""
    s = vector3_series(path, ["/ssins/error/position", "/ssins/error/analytic"])
    t, e = s["/ssins/error/position"]
    ta, a = s["/ssins/error/analytic"]
    return {"t": t, "lat": units.to_nmile(e[:, 0]), "lon": units.to_nmile(e[:, 1]),
            "t_analytic": ta, "analytic_lat": units.to_nmile(a[:, 0]), "analytic_lon": units.to_nmile(a[:, 1])}


def error_summary(series):
    """Max-error figures from :func:`error_series` (the batch summary's definitions)."""
    from ..core.batch import hours_per_nmile
    t, lat, lon = series["t"], series["lat"], series["lon"]
    if len(t) == 0:
        return {}
    radial = np.hypot(lat, lon)
    out = {"n": int(len(t)), "duration_h": float(t[-1] / units.HOUR),
           "max_lat_nmi": float(np.max(np.abs(lat))), "max_lon_nmi": float(np.max(np.abs(lon))),
           "max_radial_nmi": float(np.max(radial)), "final_radial_nmi": float(radial[-1]),
           "hours_per_nmile": hours_per_nmile(t / units.HOUR, radial)}
    ta = series["t_analytic"]
    if len(ta):
        common, i, j = np.intersect1d(np.round(t, 6), np.round(ta, 6), return_indices=True)
        if len(common):
            out["max_graph_minus_analytic_lat_nmi"] = float(np.max(np.abs(lat[i] - series["analytic_lat"][j])))
            out["max_graph_minus_analytic_lon_nmi"] = float(np.max(np.abs(lon[i] - series["analytic_lon"][j])))
    return out


SCHULER_PERIOD_S = 5064.0


def plot_errors(path_png, series, title=None):
    """PNG of latitude / east error vs time: the graph's (from the bag) and the analytic Eq. (12)."""
    from .. import plots
    plt = plots.plt
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    plots.error_axes(a1, a2, series["t"], series["lat"], series["lon"], "node graph (bag /ssins/error/position)")
    if len(series["t_analytic"]):
        plots.error_axes(a1, a2, series["t_analytic"], series["analytic_lat"], series["analytic_lon"],
                         "analytic Eq. (12) (bag /ssins/error/analytic)", "--", lw=1)
    plots.finish_error_axes(a1, a2, title)
    if len(series["t"]) and series["t"][-1] < 3 * SCHULER_PERIOD_S:
        a2.text(0.01, 0.5, "Eq. (12) omits the Schuler transient (84 min): over a run this short it is the\n"
                "steady state the error settles around, not the error itself.",
                transform=a2.transAxes, fontsize=7, va="center", color="0.35")
    fig.tight_layout()
    Path(path_png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path_png, dpi=110)
    plt.close(fig)
    return path_png


def diagnostics(path):
    """[(bag time ns, status name, {key: value})] of every DiagnosticStatus on /diagnostics."""
    reader = open_reader(path)
    out = []
    try:
        ts = _typestore()
        for conn, t, data in _iter(reader, path, {"/diagnostics"}):
            arr = ts.deserialize_cdr(data, conn.msgtype)
            for st in arr.status:
                out.append((t, st.name, {kv.key: kv.value for kv in st.values}))
    finally:
        reader.close()
    return out


def last_diagnostics(path):
    """{status name: {key: value}} of the last DiagnosticStatus of each name."""
    last = {}
    for t, name, values in diagnostics(path):
        if name not in last or t >= last[name][0]:
            last[name] = (t, values)
    return {name: v for name, (_t, v) in last.items()}
