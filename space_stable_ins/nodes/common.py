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
    try:
        scn = scenario_mod.load(path)
    except scenario_mod.ScenarioError as exc:
        raise scenario_mod.ScenarioError(f"parameter 'scenario_file': {exc}") from None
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


# ---------------------------------------------------------------------------
# Node runtime shared by the graph nodes (issue 3): exit status, parameter
# errors, input checking, flow-control acks, /diagnostics.  No rclpy import at
# module level beyond the QoS above.

TOPIC_REPLAY_GYRO = "/ssins/replay/gyro"          # sensor_msgs/Imu: additive drift rad/s per sample (replay)

EXIT_OK, EXIT_RUNTIME_ERROR, EXIT_PARAMETER_ERROR = 0, 1, 2


class NodeParameterError(ValueError):
    """A node parameter is invalid; the message names it.  ``run_node`` exits with status 2."""


class NodeRuntimeError(RuntimeError):
    """A node cannot go on (e.g. a consumer never appeared); ``run_node`` exits with status 1."""


def run_node(factory, args=None, name="ssins"):
    """Common ``main``: init, build the node, spin, clean shutdown; returns the exit status.

    ``factory()`` builds the node; a node with a ``run()`` method runs its own
    loop (its return value is the exit status), others are spun.  A node may
    define ``on_shutdown()`` (final diagnostics, files), called before it is
    destroyed, also after SIGINT/SIGTERM (rclpy's handlers shut the context
    down first: publishing may then fail, ``context.ok()`` tells).

    Exit status: 0 normal end or SIGINT/SIGTERM; 2 parameter/scenario error
    (logged, no traceback); 1 ``NodeRuntimeError``.
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    status = EXIT_OK
    try:
        node = factory()
        if hasattr(node, "run"):
            status = node.run() or EXIT_OK
        else:
            Spinner(node).spin()
    except (scenario_mod.ScenarioError, NodeParameterError, ParameterException) as exc:
        _logger(node, name).error(f"parameter error: {exc}")
        status = EXIT_PARAMETER_ERROR
    except NodeRuntimeError as exc:
        _logger(node, name).error(str(exc))
        status = EXIT_RUNTIME_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise           # a real bug: keep the traceback
        # otherwise a publish raced with the signal-triggered shutdown: a clean stop
    finally:
        if node is not None:
            try:
                if hasattr(node, "on_shutdown"):
                    node.on_shutdown()
            except Exception:           # noqa: BLE001 - best effort at shutdown
                pass
            node.destroy_node()
        rclpy.try_shutdown()
    return status


class Spinner:
    """A single-threaded executor that drains subscriptions directly (about 10x cheaper per message).

    rclpy's ``spin_once`` costs some 0.3 ms per callback (it rebuilds the wait
    set); at hundreds of IMU samples per second per node that is the
    bottleneck.  ``wait(timeout)`` blocks in the executor until something is
    ready (a message, a timer, a signal) and runs that one callback, then
    ``drain()`` takes every queued message of every subscription of the node
    and calls its callback, in subscription order.  Timers only run through
    the executor.
    """

    def __init__(self, node):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.subscription import Subscription
        self.node = node
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._message_only = Subscription.CallbackType.MessageOnly

    def drain(self, limit=100000):
        """Run the callbacks of all queued messages (at most ``limit``); returns how many ran."""
        from rclpy.exceptions import InvalidHandle
        n = 0
        for sub in list(self.node.subscriptions):
            while n < limit:
                try:
                    with sub.handle:
                        info = sub.handle.take_message(sub.msg_type, sub.raw)
                except InvalidHandle:
                    break
                if info is None:
                    break
                n += 1
                if getattr(sub, "_callback_type", self._message_only) is self._message_only:
                    sub.callback(info[0])
                else:
                    sub.callback(*info)
        return n

    def wait(self, timeout_sec):
        """Block up to ``timeout_sec`` for work, run it, then drain; returns the messages drained."""
        self.executor.spin_once(timeout_sec=timeout_sec)
        return self.drain()

    def spin(self):
        while self.node.context.ok():
            self.wait(0.5)


def _logger(node, name):
    import rclpy.logging
    return node.get_logger() if node is not None else rclpy.logging.get_logger(name)


def declare(node, name, default, check=None, what=""):
    """Declare a parameter and return its value; ``check(value)`` False -> NodeParameterError."""
    value = node.declare_parameter(name, default).value
    if check is not None and not check(value):
        raise NodeParameterError(f"parameter '{name}': {what or 'invalid value'}, got {value!r}")
    return value


def stamp_ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class InputGuard:
    """Checks incoming messages; bad ones are dropped with a throttled warning and counted.

    ``check(topic, stamp, *arrays)`` is False for non-finite values, a stamp
    before t = 0, or a stamp not after the last accepted one on that topic
    (duplicate / out of order).  Warnings name the topic and the problem and
    are throttled per (topic, problem) to one every ``throttle_s`` wall seconds.
    """

    def __init__(self, node, throttle_s=5.0):
        import collections
        self._node = node
        self._throttle = throttle_s
        self._last_warn = {}
        self._last_ns = {}
        self.counts = collections.Counter()      # (topic, problem) -> dropped

    def finite(self, topic, *arrays):
        """Only the NaN/inf check (for nodes that check the stamp order themselves)."""
        return True if all_finite(*arrays) else self.drop(topic, "non-finite value (NaN/inf)")

    def check(self, topic, stamp, *arrays):
        if not all_finite(*arrays):
            return self.drop(topic, "non-finite value (NaN/inf)")
        ns = stamp_ns(stamp)
        if ns <= 0:
            return self.drop(topic, "stamp not after t = 0")
        last = self._last_ns.get(topic)
        if last is not None and ns <= last:
            return self.drop(topic, "duplicate stamp" if ns == last else "out-of-order stamp",
                             f" ({ns * 1e-9:.6f} s after {last * 1e-9:.6f} s)")
        self._last_ns[topic] = ns
        return True

    def drop(self, topic, problem, detail=""):
        """Count and report a dropped message; returns False."""
        self.counts[(topic, problem)] += 1
        self.warn(topic, f"dropped message: {problem}", detail,
                  f" [{self.counts[(topic, problem)]} dropped so far]")
        return False

    def warn(self, topic, problem, detail="", suffix=""):
        """A warning about input on ``topic``, throttled per (topic, problem)."""
        import time
        key = (topic, problem)
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) >= self._throttle:
            self._last_warn[key] = now
            self._node.get_logger().warning(f"{topic}: {problem}{detail}{suffix}")

    @property
    def total(self):
        return sum(self.counts.values())

    def diagnostic_values(self):
        """{'dropped': total, 'dropped <topic>: <problem>': n, ...}"""
        out = {"dropped": self.total}
        for (topic, problem), n in sorted(self.counts.items()):
            out[f"dropped {topic}: {problem}"] = n
        return out


class FlowAcker:
    """Consumer side of the sensor simulator's credit window (see sensor_simulator).

    ``done(stamp)`` records that the IMU sample ending at ``stamp`` (or the
    output derived from it) is completely processed; an ack (std_msgs/Header,
    frame_id = node name, stamp = that stamp) is published every ``ack_every``
    calls, and a steady-clock timer flushes the latest one after
    ``flush_s`` (so the last sample of a run is always acked).  Before the
    first ``done`` the timer publishes a *hello* ack (stamp 0, sample index -1)
    every ``hello_s`` once every subscription in ``inputs`` has a matched
    publisher: the simulator starts only when every consumer said hello.
    """

    def __init__(self, node, inputs=(), ack_every=1, flush_s=0.1, hello_s=0.25):
        from rclpy.clock import Clock, ClockType
        from std_msgs.msg import Header
        self._node = node
        self._inputs = list(inputs)
        self._every = max(1, int(ack_every))
        self._msg = Header()
        self._msg.frame_id = node.get_name()
        self._pub = node.create_publisher(Header, TOPIC_ACK, DATA_QOS)
        self._done = None        # (sec, nanosec) of the latest processed sample
        self._acked = None
        self._pending = 0
        self._hello_s = hello_s
        self._since_hello = 1e9
        self._flush_s = flush_s
        self._timer = node.create_timer(flush_s, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.acks_sent = 0

    def done(self, stamp, force=False):
        self._done = (stamp.sec, stamp.nanosec)
        self._pending += 1
        if force or self._pending >= self._every:
            self._publish(self._done)

    def _publish(self, sec_nsec):
        self._msg.stamp.sec, self._msg.stamp.nanosec = sec_nsec
        self._pub.publish(self._msg)
        self._acked = sec_nsec
        self._pending = 0
        self.acks_sent += 1

    def _tick(self):
        if self._done is None:
            self._since_hello += self._flush_s
            if self._since_hello >= self._hello_s and \
                    all(sub.get_publisher_count() > 0 for sub in self._inputs):
                self._since_hello = 0.0
                self._publish((0, 0))
        elif self._done != self._acked:
            self._publish(self._done)


def diagnostic_array(node, name, values, level=None, message="OK"):
    """A DiagnosticArray with one DiagnosticStatus (hardware_id 'ssins'); values: dict key -> value.

    Floats are given with repr() (full precision), everything else with str().
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    status = DiagnosticStatus()
    status.level = DiagnosticStatus.OK if level is None else level
    status.name = name
    status.message = message
    status.hardware_id = "ssins"
    status.values = [KeyValue(key=str(k), value=repr(float(v)) if isinstance(v, float) else str(v))
                     for k, v in values.items()]
    arr.status = [status]
    return arr
