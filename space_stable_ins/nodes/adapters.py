"""Messages <-> numpy for the nodes: stamps, sample indices, vectors, fixes (REP-103 units).

The stamp of everything derived from IMU sample k is the end of its interval,
t = (k + 1) dt; :func:`sample_index` inverts that.
"""

import math
import struct

import numpy as np


def stamp_to_sec(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def sec_to_stamp(t, stamp):
    """Fill a builtin_interfaces/Time from seconds (rounded to the nanosecond)."""
    ns = int(round(t * 1e9))
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    return stamp


def ns_to_stamp(ns, stamp):
    """Fill a builtin_interfaces/Time from nanoseconds."""
    stamp.sec, stamp.nanosec = divmod(int(ns), 1_000_000_000)
    return stamp


def sample_index(stamp, dt):
    """IMU sample number k of a sample whose interval ends at ``stamp`` (k = t/dt - 1)."""
    return int(round(stamp_to_sec(stamp) / dt)) - 1


def index_of_ns(ns, dt):
    """:func:`sample_index` of a stamp in nanoseconds."""
    return int(round(ns * 1e-9 / dt)) - 1


def on_grid(ns, dt, tol_ns=1000):
    """Whether a stamp (ns) is a sample end time (k + 1) dt, k >= 0, within ``tol_ns``."""
    k = index_of_ns(ns, dt)
    return k >= 0 and abs(ns - round((k + 1) * dt * 1e9)) <= tol_ns


def cdr_stamp_ns(data):
    """The leading builtin_interfaces/Time of serialized (CDR) ``data``, in ns (header.stamp, Clock.clock)."""
    sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nsec


def with_cdr_stamp(data, ns):
    """A copy of serialized (CDR) ``data`` whose leading builtin_interfaces/Time is ``ns``."""
    buf = bytearray(data)
    struct.pack_into("<iI" if buf[1] == 1 else ">iI", buf, 4, *divmod(int(ns), 1_000_000_000))
    return bytes(buf)


def cdr_frame_id(data):
    """The header.frame_id bytes (no NUL) of a serialized message that starts with a std_msgs/Header."""
    n = int.from_bytes(data[12:16], "little" if data[1] == 1 else "big")
    return bytes(data[16:16 + max(n - 1, 0)])


def _body(data):
    """(struct byte-order prefix, header.frame_id length n, offset of the first 8-byte field after it)."""
    end = "<" if data[1] == 1 else ">"
    n = struct.unpack_from(end + "I", data, 12)[0]
    return end, n, 4 + ((12 + n + 7) & ~7)


def imu_from_cdr(data):
    """(stamp ns, frame_id, angular_velocity, linear_acceleration) of a serialized sensor_msgs/Imu, read
    in place (~1 us instead of ~30 us to deserialize); struct.error / ValueError if it is too short."""
    end, n, pos = _body(data)
    sec, nsec = struct.unpack_from(end + "iI", data, 4)
    w = struct.unpack_from(end + "3d", data, pos + 104)     # after orientation (4 d) and its covariance (9 d)
    f = struct.unpack_from(end + "3d", data, pos + 200)     # after angular_velocity and its covariance
    return sec * 1_000_000_000 + nsec, bytes(data[16:15 + n]).decode("utf-8", "replace"), w, f


def vector3_from_cdr(data):
    """(stamp ns, frame_id, vector) of a serialized geometry_msgs/Vector3Stamped."""
    end, n, pos = _body(data)
    sec, nsec = struct.unpack_from(end + "iI", data, 4)
    return sec * 1_000_000_000 + nsec, bytes(data[16:15 + n]).decode("utf-8", "replace"), \
        struct.unpack_from(end + "3d", data, pos)


class CdrWriter:
    """A serialized message (little-endian CDR) whose stamp and 3-vectors are rewritten in place, for
    ``Publisher.publish(bytes)``: the rclpy message conversion costs ~10 us per publish, this ~1 us.

    ``template``: the message with everything that stays (frame_id, covariances); ``vectors``:
    names of its Vector3 fields to fill, in :meth:`encode` order (Imu: angular_velocity,
    linear_acceleration; Vector3Stamped: vector)."""

    _OFFSETS = {"angular_velocity": 104, "linear_acceleration": 200, "vector": 0}

    def __init__(self, template, vectors):
        from rclpy.serialization import serialize_message
        self._buf = bytearray(serialize_message(template))
        if self._buf[1] != 1:
            raise ValueError("expected little-endian CDR")
        _, _, pos = _body(self._buf)
        self._at = [pos + self._OFFSETS[v] for v in vectors]

    def encode(self, stamp_ns_, *vectors):
        buf = self._buf
        struct.pack_into("<iI", buf, 4, *divmod(int(stamp_ns_), 1_000_000_000))
        for at, v in zip(self._at, vectors):
            struct.pack_into("<3d", buf, at, float(v[0]), float(v[1]), float(v[2]))
        return bytes(buf)


def vec(v3):
    """geometry_msgs/Vector3 -> numpy (3,)."""
    return np.array([v3.x, v3.y, v3.z])


def set_vec(v3, a):
    v3.x, v3.y, v3.z = float(a[0]), float(a[1]), float(a[2])
    return v3


def all_finite(*arrays):
    return all(np.all(np.isfinite(a)) for a in arrays)


def fill_fix(msg, llh, variances_m2=None):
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
