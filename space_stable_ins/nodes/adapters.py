"""Messages <-> numpy for the nodes: stamps, sample indices, vectors, fixes (REP-103 units).

The stamp of everything derived from IMU sample k is the end of its interval,
t = (k + 1) dt; :func:`sample_index` inverts that.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Any

import numpy as np

from ..bags import cdr

if TYPE_CHECKING:
    from collections.abc import Iterable

    Bytes = bytes | bytearray | memoryview     # a serialized message

IMU = "sensor_msgs/msg/Imu"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"


def stamp_to_sec(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_ns(stamp: Any) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def sec_to_stamp(t: float, stamp: Any) -> Any:
    """Fill a builtin_interfaces/Time from seconds (rounded to the nanosecond)."""
    ns = round(t * 1e9)
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    return stamp


def ns_to_stamp(ns: int, stamp: Any) -> Any:
    """Fill a builtin_interfaces/Time from nanoseconds."""
    stamp.sec, stamp.nanosec = divmod(int(ns), 1_000_000_000)
    return stamp


def sample_index(stamp: Any, dt: float) -> int:
    """IMU sample number k of a sample whose interval ends at ``stamp`` (k = t/dt - 1)."""
    return round(stamp_to_sec(stamp) / dt) - 1


def index_of_ns(ns: int, dt: float) -> int:
    """:func:`sample_index` of a stamp in nanoseconds."""
    return round(ns * 1e-9 / dt) - 1


def on_grid(ns: int, dt: float, tol_ns: int = 1000) -> bool:
    """Whether a stamp (ns) is a sample end time (k + 1) dt, k >= 0, within ``tol_ns``."""
    k = index_of_ns(ns, dt)
    return k >= 0 and abs(ns - round((k + 1) * dt * 1e9)) <= tol_ns


def cdr_stamp_ns(data: Bytes) -> int:
    """The leading builtin_interfaces/Time of serialized (CDR) ``data``, in ns (header.stamp, Clock.clock)."""
    sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, cdr.STAMP_AT)
    return sec * 1_000_000_000 + nsec


def with_cdr_stamp(data: Bytes, ns: int) -> bytes:
    """A copy of serialized (CDR) ``data`` whose leading builtin_interfaces/Time is ``ns``."""
    buf = bytearray(data)
    struct.pack_into("<iI" if buf[1] == 1 else ">iI", buf, 4, *divmod(int(ns), 1_000_000_000))
    return bytes(buf)


def cdr_frame_id(data: Bytes) -> bytes:
    """The header.frame_id bytes (no NUL) of a serialized message that starts with a std_msgs/Header."""
    n = cdr.frame_id_bytes(data)
    at = cdr.FRAME_ID_AT + 4
    return bytes(data[at:at + max(n - 1, 0)])


_IMU_VECTORS = ("angular_velocity.x", "linear_acceleration.x")
_VECTOR = ("vector.x",)
_FRAME_AT = cdr.FRAME_ID_AT + 4


def imu_from_cdr(data: Bytes) -> tuple[int, str, tuple[float, ...], tuple[float, ...]]:
    """(stamp ns, frame_id, angular_velocity, linear_acceleration) of a serialized sensor_msgs/Imu, read
    in place (~1 us instead of ~30 us to deserialize); struct.error / ValueError if it is too short."""
    end = "<" if data[1] == 1 else ">"
    sec, nsec, n = struct.unpack_from(end + "iII", data, cdr.STAMP_AT)
    at_w, at_f = cdr.offsets(IMU, _IMU_VECTORS, n)
    return (sec * 1_000_000_000 + nsec, bytes(data[_FRAME_AT:_FRAME_AT - 1 + n]).decode("utf-8", "replace"),
            struct.unpack_from(end + "3d", data, at_w), struct.unpack_from(end + "3d", data, at_f))


def vector3_from_cdr(data: Bytes) -> tuple[int, str, tuple[float, ...]]:
    """(stamp ns, frame_id, vector) of a serialized geometry_msgs/Vector3Stamped."""
    end = "<" if data[1] == 1 else ">"
    sec, nsec, n = struct.unpack_from(end + "iII", data, cdr.STAMP_AT)
    (at,) = cdr.offsets(VECTOR3_STAMPED, _VECTOR, n)
    return (sec * 1_000_000_000 + nsec, bytes(data[_FRAME_AT:_FRAME_AT - 1 + n]).decode("utf-8", "replace"),
            struct.unpack_from(end + "3d", data, at))


class CdrWriter:
    """A serialized message (little-endian CDR) whose stamp and 3-vectors are rewritten in place, for
    ``Publisher.publish(bytes)``: the rclpy message conversion costs ~10 us per publish, this ~1 us.

    ``template``: the message with everything that stays (frame_id, covariances); ``vectors``:
    names of its Vector3 fields to fill, in :meth:`encode` order (Imu: angular_velocity,
    linear_acceleration; Vector3Stamped: vector).  The template's alignment bytes are zeroed (rclpy
    leaves them as its buffer had them), so two runs publish the same bytes."""

    def __init__(self, template: Any, vectors: Iterable[str]) -> None:
        from rclpy.serialization import serialize_message
        t = type(template)
        msgtype = f"{t.__module__.split('.')[0]}/msg/{t.__name__}"
        self._buf = bytearray(serialize_message(template))
        if self._buf[1] != 1:
            raise ValueError("expected little-endian CDR")
        n = cdr.frame_id_bytes(self._buf)
        for a, b in cdr.padding(msgtype, n):
            self._buf[a:b] = bytes(b - a)
        self._at = list(cdr.offsets(msgtype, tuple(f"{v}.x" for v in vectors), n))

    def encode(self, stamp_ns_: int, *vectors: Any) -> bytes:
        buf = self._buf
        struct.pack_into("<iI", buf, 4, *divmod(int(stamp_ns_), 1_000_000_000))
        for at, v in zip(self._at, vectors, strict=True):
            struct.pack_into("<3d", buf, at, float(v[0]), float(v[1]), float(v[2]))
        return bytes(buf)


def vec(v3: Any) -> np.ndarray:
    """geometry_msgs/Vector3 -> numpy (3,)."""
    return np.array([v3.x, v3.y, v3.z])


def set_vec(v3: Any, a: Any) -> Any:
    v3.x, v3.y, v3.z = float(a[0]), float(a[1]), float(a[2])
    return v3


def all_finite(*arrays: Any) -> bool:
    """Whether every value is finite.  Value by value with ``math.isfinite``: the arrays checked per message
    are 3-vectors, for which numpy's per-call cost is ~10x the check (1.3 us instead of 19 us for two)."""
    try:
        for a in arrays:
            if not all(map(math.isfinite, a.ravel().tolist() if isinstance(a, np.ndarray) else a)):
                return False
    except TypeError:               # a scalar, nested sequences: numpy's own check
        return all(bool(np.isfinite(a).all()) for a in arrays)
    return True


def fill_fix(msg: Any, llh: Any, variances_m2: Any = None) -> Any:
    """Fill a NavSatFix: degrees, altitude above the WGS-84 ellipsoid, covariance (m^2, ENU order)."""
    from sensor_msgs.msg import NavSatFix, NavSatStatus
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = 0          # an INS: no GNSS constellation
    msg.latitude = math.degrees(llh[0])
    msg.longitude = math.degrees(llh[1])
    msg.altitude = float(llh[2])
    if variances_m2 is None:
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
        msg.position_covariance = [0.0] * 9
    else:
        east, north, up = variances_m2
        msg.position_covariance = [float(east), 0.0, 0.0, 0.0, float(north), 0.0, 0.0, 0.0, float(up)]
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    return msg
