"""``bag_recorder``: record the node graph into a rosbag2 bag (mcap or sqlite3) with rosbags.

Parameters
----------
``output`` (string, required)
    Bag path.  A rosbag2 bag is a directory: ``<output>/metadata.yaml`` and
    ``<output>/<name>.mcap`` (or ``.db3``).  It must not exist yet.
``storage`` (string, ``"mcap"``)
    ``"mcap"`` or ``"sqlite3"``.  Both are written as rosbag2 bag version 9
    (the version ROS 2 Jazzy's rosbag2 writes; rosbags supports 8 and 9).
``topics`` (string array)
    Default: every topic of the topic contract (:mod:`.common`, including
    ``/ssins/replay/gyro`` of a raw-data replay run) plus ``/clock``.  A topic outside the contract is subscribed once its type
    appears in the ROS graph.
``ack_every`` (int, 20)
    Flow control: a std_msgs/Header on ``/ssins/flow/ack`` (frame_id = node
    name, stamp = last IMU stamp written) after every ``ack_every`` IMU
    messages; for the scenario's last sample (from ``/ssins/scenario``) as soon
    as the end handshake below allows, and after ``idle_ack_s`` (0.05 s) without IMU traffic if samples are
    unacknowledged (so any window size works, and a run without a scenario ends).
``wait_for`` (string array; default: every default topic but /ssins/scenario)
    and ``ready_timeout_s`` (10): start handshake.  The recorder is a consumer
    of the sensor simulator's credit window; it creates its ack publisher and
    says *hello* (an ack with stamp 0, repeated every 0.25 s until the first
    IMU message) only once every publisher it discovered on a recorded topic,
    and at least one on each ``wait_for`` topic, is matched with its
    subscription - so nothing the graph publishes can be missed because the
    recorder was not connected yet.  After ``ready_timeout_s`` it says hello
    anyway (warning naming the unmatched topics).
``complete_topics`` (string array) and ``final_timeout_s`` (10): end handshake.
    The ack of the scenario's last sample (on which the simulator exits and
    the launcher stops the graph) waits until every one of these topics
    (default: all the topics stamped with IMU sample times) that has a
    publisher is recorded up to the last sample's stamp - a message still in
    flight or awaiting a DDS repair in the recorder would otherwise be lost
    when its publisher goes away.  After ``final_timeout_s`` it acks anyway
    (warning naming the incomplete topics).
``use_sim_time`` (bool, true by default here, unlike other nodes)
``executor`` (string, ``"poll"``) and ``poll_s`` (0.005)
    ``"poll"``: every ``poll_s`` take every queued message of every
    subscription directly (no wait set, one wake-up per batch instead of per
    message; timers/services via a non-blocking SingleThreadedExecutor spin
    every 50 ms) - in the full graph on 2 CPUs about 110 us of CPU per IMU
    sample against 155 us with ``"events"``
    (rclpy.experimental.EventsExecutor, the cheapest per-message executor:
    about 3x less than) ``"single"`` (SingleThreadedExecutor).
``drain_s`` (1.0): at most this long taking in-flight messages after a stop signal.

Recording
---------
* Subscriptions are raw (``raw=True``): the CDR bytes go into the bag as
  they came off the wire, no deserialisation or re-serialisation.
* Bag timestamp of a message: its header stamp (sim time) when its type
  starts with a ``std_msgs/Header`` (Imu, Vector3Stamped, NavSatFix,
  DiagnosticArray, and the ack, which *is* a Header) or a
  ``builtin_interfaces/Time`` (rosgraph_msgs/Clock: the clock value), read
  straight from the CDR bytes; otherwise (std_msgs/String on
  ``/ssins/scenario``) the receive time on the node clock, i.e. sim time
  with ``use_sim_time`` (0 before the first ``/clock``).
* QoS: :data:`.common.DATA_QOS` (reliable, KEEP_LAST 5000) for every topic,
  :data:`.common.LATCHED_QOS` for ``/ssins/scenario`` (so the latched
  scenario is received even when the recorder starts late).  An
  incompatible publisher is logged.
* The scenario: the ``/ssins/scenario`` messages are recorded, and the last
  one is also stored in the bag metadata (``custom_data["ssins.scenario"]``,
  rosbag2 custom data: ``metadata.yaml`` and, for mcap, the mcap metadata
  record), so a run can be reproduced from the bag alone.
* On SIGINT/SIGTERM (own handlers, rclpy's are disabled) the node stops
  acknowledging, keeps taking messages already in flight until 0.1 s of
  quiet (at most ``drain_s``), then closes the bag (index, summary,
  metadata.yaml): every message received is in the closed bag.  Counts per
  topic are logged and written to ``<output>.counts.json``.  (A recorder
  killed with SIGKILL leaves an unclosed bag: rosbags cannot read it.  Under
  ``ssins graph`` the nodes get SIGTERM if the launcher dies.)
* Exit status: 0 after a signal or the end; 2 for bad parameters / an
  unusable output path (one line ``bag_recorder: error: ...``, no bag left
  behind); 1 if writing failed (the bag is still closed).
"""

import importlib
import json
import signal
import struct
import sys
import time
from pathlib import Path

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from . import common as c

NODE_NAME = "bag_recorder"
TOPIC_CLOCK = "/clock"

#: topic -> ROS 2 message type of the topic contract (nodes/common.py) and /clock
TOPIC_TYPES = {
    c.TOPIC_IMU: "sensor_msgs/msg/Imu",
    c.TOPIC_GIMBAL_ANGLES: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_GIMBAL_COMMAND: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_NAV_FIX: "sensor_msgs/msg/NavSatFix",
    c.TOPIC_NAV_VELOCITY: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_NAV_ATTITUDE: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_TRUTH_FIX: "sensor_msgs/msg/NavSatFix",
    c.TOPIC_TRUTH_VELOCITY: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_TRUTH_ATTITUDE: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_ERROR_POSITION: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_ERROR_ANALYTIC: "geometry_msgs/msg/Vector3Stamped",
    c.TOPIC_ACK: "std_msgs/msg/Header",
    c.TOPIC_SCENARIO: "std_msgs/msg/String",
    c.TOPIC_DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    TOPIC_CLOCK: "rosgraph_msgs/msg/Clock",
}
if hasattr(c, "TOPIC_REPLAY_GYRO"):          # raw-data replay (bag_replay -> sensor_simulator), when run
    TOPIC_TYPES[c.TOPIC_REPLAY_GYRO] = "sensor_msgs/msg/Imu"
DEFAULT_TOPICS = list(TOPIC_TYPES)
STORAGES = ("mcap", "sqlite3")
BAG_VERSION = 9
CUSTOM_SCENARIO_KEY = "ssins.scenario"
IDLE_ACK_S = 0.05
TICK_S = 0.05
HELLO_S = 0.25
#: topics stamped with IMU sample stamps up to the last one: recorded completely before the final ack
DEFAULT_COMPLETE_TOPICS = [c.TOPIC_GIMBAL_ANGLES, c.TOPIC_GIMBAL_COMMAND, c.TOPIC_TRUTH_FIX,
                           c.TOPIC_TRUTH_VELOCITY, c.TOPIC_TRUTH_ATTITUDE, c.TOPIC_NAV_FIX,
                           c.TOPIC_NAV_VELOCITY, c.TOPIC_NAV_ATTITUDE, c.TOPIC_ERROR_POSITION,
                           c.TOPIC_ERROR_ANALYTIC, TOPIC_CLOCK]
#: topics the standard graph publishes from the start: wait for a matched publisher before hello
DEFAULT_WAIT_FOR = [t for t in DEFAULT_TOPICS
                    if t not in (c.TOPIC_SCENARIO, getattr(c, "TOPIC_REPLAY_GYRO", None))]


class RecorderError(Exception):
    """Bad parameters or an unusable output path; the message says which."""


def counts_path(output):
    """``<output>.counts.json``, next to the bag directory."""
    p = Path(output)
    return p.with_name(p.name + ".counts.json")


def project_typestore():
    """rosbags typestore: ``space_stable_ins.bags.typestore.get_typestore()`` (ROS2_JAZZY plus the
    package's msg_defs), else plain ROS2_JAZZY."""
    try:
        from ..bags.typestore import get_typestore as project
        return project()
    except Exception:       # noqa: BLE001 - a missing/broken bags module must not stop recording
        from rosbags.typesys import Stores, get_typestore
        return get_typestore(Stores.ROS2_JAZZY)


def stamp_offset(typestore, msgtype):
    """Byte offset of the leading Time in the CDR of ``msgtype`` (4), or None without one."""
    try:
        fields = typestore.fielddefs[msgtype][1]
    except KeyError:
        return None
    if msgtype in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
        return 4
    if fields and fields[0][1][0].name == "NAME" and fields[0][1][1] in (
            "std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
        return 4
    return None


def rosbags_qos(qos):
    """rclpy QoSProfile -> rosbags Qos for the bag's offered_qos_profiles."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    zero = QosTime(0, 0)
    return Qos(history=QosHistory.KEEP_ALL if qos.history == HistoryPolicy.KEEP_ALL else QosHistory.KEEP_LAST,
               depth=int(qos.depth),
               reliability=QosReliability.RELIABLE if qos.reliability == ReliabilityPolicy.RELIABLE
               else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL
               if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL else QosDurability.VOLATILE,
               deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


def message_class(msgtype):
    """'sensor_msgs/msg/Imu' -> the rclpy message class."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class BagSink:
    """The bag file side (no ROS): open, add topics, write raw CDR, close with counts.

    Bag errors at open are raised as :class:`RecorderError` with the path.
    """

    def __init__(self, output, storage="mcap", typestore=None):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError
        if not isinstance(output, str) or not output.strip():
            raise RecorderError("parameter 'output' (bag path) is required")
        if "\0" in output:
            raise RecorderError(f"output path {output!r} contains a NUL byte")
        if storage not in STORAGES:
            raise RecorderError(f"parameter 'storage' must be one of {list(STORAGES)}, got {storage!r}")
        path = Path(output).expanduser()
        if path.name in ("", ".", ".."):
            raise RecorderError(f"output path {output!r} names no bag (ends in {path.name!r})")
        if path.exists():
            raise RecorderError(f"output {str(path)!r} exists already; rosbag2 bags are new directories, "
                                "not overwritten")
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise RecorderError(f"output {str(path)!r}: {str(parent)!r} is not a directory")
        self.path = path
        self.storage = storage
        self.typestore = typestore or project_typestore()
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(path, version=BAG_VERSION, storage_plugin=plugin)
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise RecorderError(f"cannot create bag {str(path)!r}: {exc}") from None
        self.counts = {}
        self.connections = {}
        self.closed = False

    def add_topic(self, topic, msgtype, qos=None):
        conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore,
                                           offered_qos_profiles=[rosbags_qos(qos)] if qos else ())
        self.connections[topic] = conn
        self.counts[topic] = 0
        return conn

    def writer_write(self):
        """The bound write(connection, timestamp_ns, data) of the rosbags writer."""
        return self._writer.write

    def set_custom(self, key, value):
        self._writer.set_custom_data(key, value)

    def close(self):
        """Close the bag (index, metadata.yaml) and write ``<output>.counts.json``; returns the counts."""
        if self.closed:
            return self.counts
        self.closed = True
        self._writer.close()
        out = {"bag": str(self.path), "storage": self.storage, "counts": dict(self.counts),
               "total": int(sum(self.counts.values()))}
        counts_path(self.path).write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
        return self.counts


class BagRecorder(Node):
    def __init__(self):
        super().__init__(NODE_NAME)
        if "use_sim_time" not in getattr(self, "_parameter_overrides", {}):
            self.set_parameters([Parameter("use_sim_time", value=True)])
        self.declare_parameter("output", "")
        self.declare_parameter("storage", "mcap")
        self.declare_parameter("topics", DEFAULT_TOPICS)
        self.declare_parameter("ack_every", 20)
        self.declare_parameter("drain_s", 1.0)
        self.declare_parameter("idle_ack_s", IDLE_ACK_S)
        self.declare_parameter("complete_topics", DEFAULT_COMPLETE_TOPICS)
        self.declare_parameter("final_timeout_s", 10.0)
        self.declare_parameter("executor", "poll")
        self.declare_parameter("poll_s", 0.005)
        self.declare_parameter("wait_for", DEFAULT_WAIT_FOR)
        self.declare_parameter("ready_timeout_s", 10.0)
        output = self.get_parameter("output").value
        storage = self.get_parameter("storage").value
        self._topics = topics = list(self.get_parameter("topics").value or [])
        self.ack_every = int(self.get_parameter("ack_every").value)
        if self.ack_every < 1:
            raise RecorderError(f"parameter 'ack_every' must be >= 1, got {self.ack_every}")
        if not topics:
            raise RecorderError("parameter 'topics' is empty: nothing to record")
        self.executor_kind = self.get_parameter("executor").value
        if self.executor_kind not in EXECUTORS:
            raise RecorderError(f"parameter 'executor' must be one of {list(EXECUTORS)}, "
                                f"got {self.executor_kind!r}")
        self._idle_ack_s = float(self.get_parameter("idle_ack_s").value)
        if not self._idle_ack_s > 0:
            raise RecorderError(f"parameter 'idle_ack_s' must be > 0, got {self._idle_ack_s}")
        poll_s = float(self.get_parameter("poll_s").value)
        if not 0 < poll_s <= 0.1:
            raise RecorderError(f"parameter 'poll_s' must be in (0, 0.1] s, got {poll_s}")
        self.sink = BagSink(output, storage)       # last check; the bag exists from here on
        try:
            self._setup()
        except BaseException:
            self.sink.close()
            raise

    def _setup(self):
        self._write = self.sink.writer_write()
        self._counts = self.sink.counts
        self._ack_pub = None             # created once ready (see _check_ready)
        self._ack_msg = message_class("std_msgs/msg/Header")()
        self._ack_msg.frame_id = self.get_name()
        self._stopping = False
        self._imu_since_ack = 0
        self._imu_since_tick = 0
        self._last_imu = None            # (sec, nanosec) of the last IMU message written
        self._last_index = None          # scenario's last sample index, once /ssins/scenario is in
        self._dt = None
        self._last_rx = time.monotonic()
        self._pending = []               # topics outside the contract whose type is not known yet
        self._subs = {}                  # topic -> rclpy Subscription
        self._tracked = {t: 0 for t in (self.get_parameter("complete_topics").value or []) if t}
        self._final = None               # stamp of the scenario's last sample, once written
        self._final_since = None
        self._final_timeout = float(self.get_parameter("final_timeout_s").value)
        self._wait_for = [t for t in (self.get_parameter("wait_for").value or []) if t]
        self._ready_timeout = float(self.get_parameter("ready_timeout_s").value)
        self._t_start = time.monotonic()
        self._ready = False
        self._last_hello = -1e9
        for topic in dict.fromkeys(self._topics):
            msgtype = TOPIC_TYPES.get(topic)
            if msgtype is None:
                self._pending.append(topic)
            else:
                self._subscribe(topic, msgtype)
        if self._pending:
            self.get_logger().info(f"waiting for the type of {self._pending} in the ROS graph")
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._idle_ticks = max(1, int(round(self._idle_ack_s / TICK_S)))
        self._quiet_ticks = 0
        self._timer = self.create_timer(TICK_S, self._on_tick, clock=steady)
        self.get_logger().info(f"recording {len(self.sink.connections)} topics to {self.sink.path} "
                               f"({self.sink.storage}), ack every {self.ack_every} IMU messages, "
                               f"executor {self.executor_kind}")

    # -- subscriptions -------------------------------------------------------
    def _subscribe(self, topic, msgtype):
        from rclpy.event_handler import SubscriptionEventCallbacks
        qos = c.LATCHED_QOS if topic == c.TOPIC_SCENARIO else c.DATA_QOS
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().error(f"{topic}: message type {msgtype} is not importable; not recorded")
            return
        conn = self.sink.add_topic(topic, msgtype, qos)
        off = stamp_offset(self.sink.typestore, msgtype)
        if topic == c.TOPIC_IMU:
            cb = self._imu_cb(conn)
        elif topic == c.TOPIC_SCENARIO:
            cb = self._scenario_cb(conn)
        elif off is not None:
            cb = self._stamped_cb(conn, topic)
        else:
            cb = self._received_cb(conn, topic)

        def incompatible(event, topic=topic):
            self.get_logger().warning(f"{topic}: a publisher's QoS is incompatible with the recorder's "
                                      f"(policy {event.last_policy_kind}); its messages are not recorded")
        self._subs[topic] = self.create_subscription(
            cls, topic, cb, qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=incompatible))

    @staticmethod
    def _stamp(data):
        """(sec, nanosec) of the leading Time of CDR ``data``."""
        return struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)

    def _stamped_cb(self, conn, topic):
        write, counts, stamp, mono = self._write, self._counts, self._stamp, time.monotonic
        if topic in self._tracked:
            tracked = self._tracked

            def cb(data):
                sec, nsec = stamp(data)
                ns = sec * 1_000_000_000 + nsec
                write(conn, ns, data)
                counts[topic] += 1
                self._last_rx = mono()
                if ns > tracked[topic]:
                    tracked[topic] = ns
                if self._final is not None:
                    self._try_final()
            return cb

        def cb(data):
            sec, nsec = stamp(data)
            write(conn, sec * 1_000_000_000 + nsec, data)
            counts[topic] += 1
            self._last_rx = mono()
        return cb

    def _received_cb(self, conn, topic):
        write, counts, clock = self._write, self._counts, self.get_clock()

        def cb(data):
            write(conn, clock.now().nanoseconds, data)
            counts[topic] += 1
            self._last_rx = time.monotonic()
        return cb

    def _imu_cb(self, conn):
        write, counts, topic = self._write, self._counts, c.TOPIC_IMU
        every = self.ack_every

        def cb(data):
            sec, nsec = self._stamp(data)
            write(conn, sec * 1_000_000_000 + nsec, data)
            counts[topic] += 1
            self._last_imu = (sec, nsec)
            self._imu_since_tick += 1
            self._last_rx = time.monotonic()
            n = self._imu_since_ack + 1
            if self._last_index is not None and round((sec + nsec * 1e-9) / self._dt) - 1 >= self._last_index:
                self._imu_since_ack = n
                self._final, self._final_since = (sec, nsec), time.monotonic()
                self._try_final()
            elif n >= every:
                self._ack()
            else:
                self._imu_since_ack = n
        return cb

    def _scenario_cb(self, conn):
        from std_msgs.msg import String
        from rclpy.serialization import deserialize_message
        clock, topic = self.get_clock(), c.TOPIC_SCENARIO

        def cb(data):
            self._write(conn, clock.now().nanoseconds, data)
            self._counts[topic] += 1
            try:
                text = deserialize_message(data, String).data
            except Exception as exc:    # noqa: BLE001 - recorded anyway
                self.get_logger().warning(f"{topic}: cannot decode the scenario: {exc}")
                return
            self.sink.set_custom(CUSTOM_SCENARIO_KEY, text)
            try:
                from ..core import scenario as scenario_mod
                scn = scenario_mod.loads(text)
                self._dt = 1.0 / scn.imu_rate
                self._last_index = int(round(scn.duration * scn.imu_rate)) - 1
            except Exception as exc:    # noqa: BLE001
                self.get_logger().warning(f"{topic}: scenario not understood ({exc}); "
                                          "the last sample is acknowledged by the idle timer")
        return cb

    # -- flow control ----------------------------------------------------------
    def _unmatched(self):
        """Recorded topics whose publishers are not all matched yet (``wait_for``: at least one)."""
        out = []
        for topic, sub in self._subs.items():
            matched = sub.get_publisher_count()
            need = max(self.count_publishers(topic), 1 if topic in self._wait_for else 0)
            if matched < need:
                out.append(topic)
        out += [t for t in self._wait_for if t not in self._subs]
        return out

    def _check_ready(self, force=False):
        """Announce the recorder (create the ack publisher, hello acks) once its inputs are matched.

        The sensor simulator starts when every consumer said hello (an ack with
        stamp 0); holding the hello back until every publisher in the graph
        (and at least one on each ``wait_for`` topic) is matched with the
        recorder's subscriptions means no message is published before the
        recorder can receive it.  After ``ready_timeout_s`` it says hello anyway.
        """
        if not self._ready:
            missing = self._unmatched()
            late = time.monotonic() - self._t_start > self._ready_timeout
            if missing and not late and not force:
                return
            if missing and late:
                self.get_logger().warning(f"ready after {self._ready_timeout:g} s without a matched publisher on "
                                          f"{missing}; messages published on them before matching are lost")
            self._ready = True
            from std_msgs.msg import Header
            self._ack_pub = self.create_publisher(Header, c.TOPIC_ACK, c.DATA_QOS)
            self.get_logger().info(f"ready after {time.monotonic() - self._t_start:.2f} s")
        if self._last_imu is None and time.monotonic() - self._last_hello >= HELLO_S:
            self._last_hello = time.monotonic()
            self._ack_msg.stamp.sec = self._ack_msg.stamp.nanosec = 0
            self._ack_pub.publish(self._ack_msg)

    def _ack(self):
        self._imu_since_ack = 0
        if self._stopping or self._last_imu is None:
            return
        if self._ack_pub is None:        # data before our hello (we are not in 'consumers'?)
            self._check_ready(force=True)
        st = self._ack_msg.stamp
        st.sec, st.nanosec = self._last_imu
        self._ack_pub.publish(self._ack_msg)

    def _try_final(self):
        """Ack the scenario's last sample once every ``complete_topics`` topic that has a publisher
        is recorded up to its stamp: the simulator exits on this ack, and the stamped outputs
        of the other nodes for the last samples must not be in flight (or awaiting a DDS
        repair) in the recorder when the graph is stopped.  Gives up after ``final_timeout_s``."""
        final_ns = self._final[0] * 1_000_000_000 + self._final[1]
        lagging = [t for t, ns in self._tracked.items() if ns < final_ns and t in self._subs
                   and (self._counts[t] or self._subs[t].get_publisher_count())]
        if lagging:
            if time.monotonic() - self._final_since < self._final_timeout:
                return
            self.get_logger().warning(f"last sample: {lagging} not recorded up to t = {final_ns * 1e-9:.6f} s "
                                      f"after {self._final_timeout:g} s; acknowledging anyway")
        self._final_since = None
        self._ack()
        self._final = None

    def _on_tick(self):
        self._quiet_ticks = self._quiet_ticks + 1 if self._imu_since_tick == 0 else 0
        if self._final is not None:
            self._try_final()
        elif self._quiet_ticks >= self._idle_ticks and self._imu_since_ack > 0:
            self._ack()            # traffic stopped with samples unacknowledged
        self._imu_since_tick = 0
        if self._pending:
            self._resolve_pending()
        if not self._ready or self._last_imu is None:
            self._check_ready()

    def _resolve_pending(self):
        known = dict(self.get_topic_names_and_types())
        for topic in list(self._pending):
            types = known.get(topic)
            if types:
                self._pending.remove(topic)
                self.get_logger().info(f"{topic}: type {types[0]}")
                self._subscribe(topic, types[0])

    # -- shutdown --------------------------------------------------------------
    def drain(self, executor, max_s):
        """After a stop request: take what is still in flight until 0.1 s of quiet (at most max_s)."""
        self._stopping = True
        t_end = time.monotonic() + max_s
        self._last_rx = time.monotonic()
        while time.monotonic() < t_end and time.monotonic() - self._last_rx < 0.1:
            executor.spin_once(timeout_sec=0.02)

    def close(self):
        counts = self.sink.close()
        width = max(len(t) for t in counts) if counts else 0
        lines = "\n".join(f"  {t:<{width}} {n}" for t, n in counts.items())
        self.get_logger().info(f"bag {self.sink.path} closed, {sum(counts.values())} messages:\n{lines}")
        return counts


class PollingExecutor:
    """No wait set per message: every ``poll_s`` take every queued message of every subscription
    (raw CDR, straight to the callback); timers and services through a SingleThreadedExecutor
    spun without blocking every ``TICK_S``.

    Under a saturated CPU this is the cheapest way to receive: the recorder's main thread is
    woken ~1/poll_s times a second instead of once per message, and takes batches.  The latency
    it adds (<= poll_s, default 5 ms = 10 samples at 2 kHz) is far inside the credit window
    (200 samples).
    """

    def __init__(self, poll_s=0.005):
        self.inner = rclpy.executors.SingleThreadedExecutor()
        self.nodes = []
        self.poll_s = poll_s
        self._next_tick = 0.0

    def add_node(self, node):
        self.inner.add_node(node)
        self.nodes.append(node)

    def drain(self):
        n = 0
        for node in self.nodes:
            for sub in list(node.subscriptions):
                take, mtype, raw, cb = sub.handle.take_message, sub.msg_type, sub.raw, sub.callback
                with sub.handle:
                    while True:
                        info = take(mtype, raw)
                        if info is None:
                            break
                        cb(info[0])
                        n += 1
        return n

    def spin_once(self, timeout_sec=None):
        n = self.drain()
        now = time.monotonic()
        if now >= self._next_tick:
            self._next_tick = now + TICK_S
            self.inner.spin_once(timeout_sec=0)
        if not n:
            time.sleep(min(self.poll_s, timeout_sec if timeout_sec is not None else self.poll_s))

    def shutdown(self):
        self.inner.shutdown()


EXECUTORS = ("poll", "events", "single")


def make_executor(kind, poll_s=0.005):
    """``poll``: :class:`PollingExecutor`, ``events``: rclpy.experimental.EventsExecutor,
    ``single``: SingleThreadedExecutor (also when EventsExecutor is not available)."""
    if kind == "poll":
        return PollingExecutor(poll_s)
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:
            pass
    return rclpy.executors.SingleThreadedExecutor()


def main(args=None):
    stop = []

    def on_signal(signum, _frame):
        stop.append(signum)

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    rc = 0
    try:
        try:
            node = BagRecorder()
        except (RecorderError, ParameterException) as exc:
            print(f"{NODE_NAME}: error: {exc}", file=sys.stderr, flush=True)
            return 2
        executor = make_executor(node.executor_kind, float(node.get_parameter("poll_s").value))
        executor.add_node(node)
        try:
            spin_once = executor.spin_once
            while not stop:             # our signal handlers: nothing else shuts the context down
                spin_once(timeout_sec=0.1)
            if stop:
                node.get_logger().info(f"{signal.Signals(stop[0]).name}: closing the bag")
            node.drain(executor, float(node.get_parameter("drain_s").value))
        except Exception as exc:        # noqa: BLE001 - close the bag whatever happened
            print(f"{NODE_NAME}: error while recording: {type(exc).__name__}: {exc}", file=sys.stderr)
            rc = 1
        finally:
            node.close()
            executor.shutdown()
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return rc


if __name__ == "__main__":
    sys.exit(main())
