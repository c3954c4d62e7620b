"""Shared pieces of the nodes: topic names, QoS, message <-> numpy, scenario parameter.

Topic contract (see README): every topic is reliable with a deep KEEP_LAST
history (``DATA_QOS``), so with the sensor simulator's credit window nothing
is ever dropped; ``/ssins/scenario`` is transient-local (latched).
"""

import math

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core import scenario as scenario_mod
from ..resources import config_path

TOPIC_IMU = "/ssins/imu"                          # sensor_msgs/Imu, stable-element instruments
TOPIC_GIMBAL_ANGLES = "/ssins/gimbal/angles"      # Vector3Stamped rad: x inner, y middle, z stable-element axis
TOPIC_GIMBAL_COMMAND = "/ssins/gimbal/command"    # Vector3Stamped N m torque about stable-element x, y, z
TOPIC_NAV_FIX = "/ssins/nav/fix"                  # NavSatFix, INS position
TOPIC_NAV_VELOCITY = "/ssins/nav/velocity"        # Vector3Stamped m/s NED
TOPIC_NAV_ATTITUDE = "/ssins/nav/attitude"        # Vector3Stamped rad: x roll, y pitch, z heading
TOPIC_TRUTH_FIX = "/ssins/truth/fix"              # NavSatFix, vehicle truth
TOPIC_TRUTH_VELOCITY = "/ssins/truth/velocity"    # Vector3Stamped m/s NED
TOPIC_TRUTH_ATTITUDE = "/ssins/truth/attitude"    # Vector3Stamped rad: roll, pitch, heading
TOPIC_ERROR_POSITION = "/ssins/error/position"    # Vector3Stamped m: x north (lat), y east, z altitude
TOPIC_ERROR_ANALYTIC = "/ssins/error/analytic"    # Vector3Stamped m: Eq. 12 north, east, 0
TOPIC_ACK = "/ssins/flow/ack"                     # std_msgs/Header: frame_id consumer, stamp last sample done
TOPIC_SCENARIO = "/ssins/scenario"                # std_msgs/String, scenario YAML (latched)
TOPIC_DIAGNOSTICS = "/diagnostics"                # diagnostic_msgs/DiagnosticArray
FRAME_STABLE_ELEMENT = "stable_element"
FRAME_NED = "ned"

DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def default_scenario_file():
    return str(config_path("default.yaml"))


def load_scenario(node):
    """Declare the common parameters and load the scenario they name.

    Parameters: ``scenario_file`` (YAML path), and overrides ``duration_h``,
    ``imu_rate_hz``, ``nav_rate_hz`` (<= 0 keeps the file's value).
    Raises ScenarioError with a message naming the problem.
    """
    node.declare_parameter("scenario_file", default_scenario_file())
    node.declare_parameter("duration_h", 0.0)
    node.declare_parameter("imu_rate_hz", 0.0)
    node.declare_parameter("nav_rate_hz", 0.0)
    path = node.get_parameter("scenario_file").value
    scn = scenario_mod.load(path)
    changes = {}
    for name in ("duration_h", "imu_rate_hz", "nav_rate_hz"):
        value = float(node.get_parameter(name).value)
        if value > 0:
            changes[name] = value
    return scn.with_changes(**changes) if changes else scn


def stamp_to_sec(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def sec_to_stamp(t, stamp):
    """Fill a builtin_interfaces/Time from seconds (rounded to the nanosecond)."""
    ns = int(round(t * 1e9))
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    return stamp


def sample_index(stamp, dt):
    """IMU sample number k of a sample whose interval ends at ``stamp`` (k = t/dt - 1)."""
    return int(round(stamp_to_sec(stamp) / dt)) - 1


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
