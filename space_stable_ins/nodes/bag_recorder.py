"""``bag_recorder``: record the node graph into a rosbag2 bag (mcap or sqlite3) with the package's writer.

Raw (CDR) subscriptions straight into the bag; bag time = header stamp (sim time).  It records
what the run published and only that: a message on a sample-stamped topic with NaN/inf, a stamp
off the sample grid, a duplicate or out-of-order stamp is refused (counted by topic and reason,
reported on ``/diagnostics``, in ``<bag>.counts.json`` and the bag's custom_data, never written);
publishers that are not the run's own are found with the ``/ssins/run`` roster and reported.
Crash safety: the bag is flushed every ``flush_s`` (1 s) of wall time, so a SIGKILL loses at most
the messages of the last second; ``ssins bag repair`` rebuilds the index.  In lockstep it is a
consumer of the credit window (acks every ``ack_every`` recorded IMU messages); the ack of the
scenario's last sample waits until every ``complete_topics`` topic is recorded up to it.
"""

import json
import time

import numpy as np
import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..bags import cdr
from ..bags.errors import BagError
from ..bags.runbag import FOREIGN_KEY, REJECTED_KEY, RUN_ID_KEY, SCENARIO_KEY, counts_path
from ..bags.typestore import leading_stamp
from ..bags.writer import BagWriter
from . import contract as t
from . import runtime as rt
from .adapters import cdr_frame_id, cdr_stamp_ns, index_of_ns, on_grid

NODE_NAME = t.RECORDER
STORAGES = ("mcap", "sqlite3")
TICK_S = 0.05
HELLO_S = 0.25
DRAIN_QUIET_S = 0.3         # after a stop signal: drain until this long without a message (at most drain_s)
DEFAULT_TOPICS = list(t.TOPIC_TYPES)
#: topics stamped with IMU sample stamps up to the last one: recorded completely before the final ack
DEFAULT_COMPLETE_TOPICS = [x for x in t.SAMPLE_STAMPED_TOPICS if x not in (t.TOPIC_IMU, t.TOPIC_REPLAY_GYRO)]
#: topics the standard graph publishes from the start: wait for a matched publisher before hello
#: (the platform topics only exist with a ``platform:`` scenario: matched when the simulator has them)
DEFAULT_WAIT_FOR = [x for x in DEFAULT_TOPICS
                    if x not in (t.TOPIC_SCENARIO, t.TOPIC_REPLAY_GYRO, t.TOPIC_RUN) + t.PLATFORM_TOPICS]
#: taken even when not recorded: the acks follow the IMU stream, the checks and the final ack the scenario
FLOW_TOPICS = (t.TOPIC_IMU, t.TOPIC_SCENARIO)
#: the checked types: their float64 fields follow each other (offsets from bags/cdr.py)
_PAYLOAD = (t.IMU, t.VECTOR3_STAMPED, t.NAVSATFIX)


def message_class(msgtype):
    """'sensor_msgs/msg/Imu' -> the rclpy message class."""
    import importlib
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def finite_payload(msgtype, data):
    """Whether the float64 fields of a serialized Imu / Vector3Stamped / NavSatFix are all finite."""
    if msgtype not in _PAYLOAD:
        return True
    try:
        pos, count = cdr.float64_span(msgtype, cdr.frame_id_bytes(data))
        v = np.frombuffer(data, "<f8" if data[1] == 1 else ">f8", count=count, offset=pos)
    except (ValueError, IndexError):
        return False
    return bool(np.isfinite(v).all())


class BagRecorder(Node):
    def __init__(self):
        super().__init__(NODE_NAME)
        if "use_sim_time" not in getattr(self, "_parameter_overrides", {}):
            self.set_parameters([Parameter("use_sim_time", value=True)])
        output = rt.declare(self, "output", "")
        storage = rt.declare_choice(self, "storage", "mcap", STORAGES)
        topics = rt.declare(self, "topics", DEFAULT_TOPICS, bool, "is empty: nothing to record")
        self.ack_every = rt.declare(self, "ack_every", 20, lambda v: v >= 1, "must be >= 1")
        self.drain_s = rt.declare(self, "drain_s", 1.0, lambda v: v >= 0, "must be >= 0")
        self.idle_ack_s = rt.declare(self, "idle_ack_s", 0.05, lambda v: v > 0, "must be > 0")
        complete = rt.declare(self, "complete_topics", DEFAULT_COMPLETE_TOPICS)
        self.final_timeout = rt.declare(self, "final_timeout_s", 10.0, lambda v: v > 0, "must be > 0")
        self.poll_s = rt.declare(self, "poll_s", 0.005, lambda v: 0 < v <= 0.1, "must be in (0, 0.1] s")
        self.wait_for = [x for x in rt.declare(self, "wait_for", DEFAULT_WAIT_FOR) if x]
        self.ready_timeout = rt.declare(self, "ready_timeout_s", 10.0, lambda v: v > 0, "must be > 0")
        self.flush_s = rt.declare(self, "flush_s", 1.0, lambda v: 0 < v <= 60, "must be in (0, 60] s")
        run_id = rt.declare_run_id(self)
        rt.check_unknown_parameters(self)
        if not output:
            raise rt.NodeParameterError("parameter 'output' (the bag path) is required")
        try:
            self.bag = BagWriter(output, storage).open()
        except BagError as exc:
            raise rt.NodeParameterError(f"parameter 'output': {exc}") from None
        self.rejected = {}               # topic -> {reason: count}
        self._frames = {x: f.encode() for x, f in t.TOPIC_FRAMES.items()}
        self._last_ns = {}               # topic -> last recorded stamp (sample-stamped topics)
        self._tracked = {x: 0 for x in complete if x}
        self._subs = {}
        self._pending = []
        self._ack_pub = None
        self._ack_msg = message_class("std_msgs/msg/Header")()
        self._ack_msg.frame_id = self.get_name()
        self._stopping = False
        self._imu_since_ack = 0
        self._imu_since_tick = 0
        self._quiet_ticks = 0
        self._last_imu = None            # (sec, nanosec) of the last IMU message recorded
        self._last_index = None          # scenario's last sample index, once /ssins/scenario is in
        self._dt = None
        self._last_rx = time.monotonic()
        self._final = None
        self._final_since = None
        self._t_start = self._last_flush = time.monotonic()
        self._ready = False
        self._last_hello = -1e9
        self.write_error = None
        for topic in dict.fromkeys(topics):
            msgtype = t.TOPIC_TYPES.get(topic)
            if msgtype is None:
                self._pending.append(topic)
            else:
                self._subscribe(topic, msgtype)
        for topic in FLOW_TOPICS:       # taken, not recorded, when left out of 'topics'
            if topic not in self._subs:
                self._subscribe(topic, t.TOPIC_TYPES[topic], record=False)
        if self._pending:
            self.get_logger().info(f"waiting for the type of {self._pending} in the ROS graph")
        self.roster = rt.RunRoster(self, run_id, watch=[x for x in self._subs if x in t.PUBLISHERS],
                                   on_foreign=self._on_foreign)
        self.roster.announce()
        self.bag.set_custom_data(RUN_ID_KEY, run_id)
        self.create_timer(TICK_S, self._on_tick, clock=rt._steady_clock())
        self.get_logger().info(f"recording {len(self.bag.connections)} topics to {self.bag.path} "
                               f"({storage}), flushed every {self.flush_s:g} s, ack every {self.ack_every} "
                               f"IMU messages; waiting for publishers on {self.wait_for}")

    # -- subscriptions -------------------------------------------------------
    def _subscribe(self, topic, msgtype, record=True):
        from rclpy.event_handler import SubscriptionEventCallbacks
        qos = t.qos_for(topic)
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().error(f"{topic}: message type {msgtype} is not importable; not recorded")
            return
        conn = self.bag.add_topic(topic, msgtype, qos) if record else None
        if topic == t.TOPIC_SCENARIO:
            cb = self._scenario_cb(conn)
        elif topic in t.SAMPLE_STAMPED_TOPICS:
            cb = self._sample_cb(conn, topic, msgtype)
        elif leading_stamp(msgtype):
            cb = self._stamped_cb(conn)
        else:
            cb = self._received_cb(conn)

        def incompatible(event, topic=topic):
            self.get_logger().warning(f"{topic}: a publisher's QoS is incompatible with the recorder's "
                                      f"(policy {event.last_policy_kind}); its messages are not recorded")
        self._subs[topic] = self.create_subscription(
            cls, topic, cb, qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=incompatible))

    def _write(self, conn, ns, data):
        if conn is None:                # a flow topic taken for the acks and checks only
            return
        try:
            self.bag.write(conn, ns, data)
        except Exception as exc:       # noqa: BLE001 - a full disk, say: stop with status 1, bag closed
            self.write_error = f"writing {conn.topic} failed: {type(exc).__name__}: {exc}"
            raise rt.Stopped() from None
        self._last_rx = time.monotonic()

    def refuse(self, topic, reason):
        per = self.rejected.setdefault(topic, {})
        per[reason] = per.get(reason, 0) + 1
        if per[reason] == 1:
            self.get_logger().warning(f"{topic}: refused a message ({reason}): not the run's own, not recorded")

    def _check_sample(self, topic, msgtype, data):
        """The reason a message on a sample-stamped topic is not the run's own, or None."""
        try:
            ns = cdr_stamp_ns(data)
        except Exception:       # noqa: BLE001 - struct.error, IndexError: a runt message
            return None, "unreadable message"
        frame = self._frames.get(topic)
        if frame is not None and cdr_frame_id(data) != frame:
            return ns, "wrong frame_id"
        if not finite_payload(msgtype, data):
            return ns, "non-finite value (NaN/inf)"
        if self._dt is not None:
            if not on_grid(ns, self._dt):
                return ns, "stamp not on the sample grid"
            if self._last_index is not None and index_of_ns(ns, self._dt) > self._last_index:
                return ns, "stamp after the scenario's last sample"
        elif ns <= 0:
            return ns, "stamp not after t = 0"
        last = self._last_ns.get(topic)
        if last is not None and ns <= last:
            return ns, "duplicate stamp" if ns == last else "out-of-order stamp"
        return ns, None

    def _sample_cb(self, conn, topic, msgtype):
        is_imu = topic == t.TOPIC_IMU
        tracked = self._tracked if topic in self._tracked else None

        def cb(data):
            ns, problem = self._check_sample(topic, msgtype, data)
            if problem:
                self.refuse(topic, problem)
                return
            self._write(conn, ns, data)
            self._last_ns[topic] = ns
            if is_imu:
                self._on_imu(ns)
            elif tracked is not None:
                if ns > tracked[topic]:
                    tracked[topic] = ns
                if self._final is not None:
                    self._try_final()
        return cb

    def _stamped_cb(self, conn):
        def cb(data):
            try:
                ns = cdr_stamp_ns(data)
            except Exception:       # noqa: BLE001
                self.refuse(conn.topic, "unreadable message")
                return
            self._write(conn, ns, data)
        return cb

    def _received_cb(self, conn):
        clock = self.get_clock()

        def cb(data):
            self._write(conn, clock.now().nanoseconds, data)
        return cb

    def _scenario_cb(self, conn):
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String
        clock = self.get_clock()

        def cb(data):
            self._write(conn, clock.now().nanoseconds, data)
            try:
                text = deserialize_message(data, String).data
                from ..core import scenario as scenario_mod
                scn = scenario_mod.loads(text)
            except Exception as exc:    # noqa: BLE001 - recorded anyway
                self.get_logger().warning(f"{t.TOPIC_SCENARIO}: scenario not understood ({exc}); the sample "
                                          "stamps are not checked against its grid")
                return
            self.bag.set_custom_data(SCENARIO_KEY, text)
            self._dt = 1.0 / scn.imu_rate
            self._last_index = scn.n_nav * scn.samples_per_nav - 1
        return cb

    def _on_imu(self, ns):
        self._last_imu = divmod(ns, 1_000_000_000)
        self._imu_since_tick += 1
        self._imu_since_ack += 1
        if self._last_index is not None and self._dt and index_of_ns(ns, self._dt) >= self._last_index:
            self._final, self._final_since = self._last_imu, time.monotonic()
            self._try_final()
        elif self._imu_since_ack >= self.ack_every:
            self._ack()

    def _on_foreign(self, description):
        self.bag.set_custom_data(FOREIGN_KEY, yaml.safe_dump(list(self.roster.foreign)))

    # -- flow control ----------------------------------------------------------
    def _unmatched(self):
        """Recorded topics whose publishers are not all matched yet (``wait_for``: at least one)."""
        out = []
        for topic, sub in self._subs.items():
            need = max(self.count_publishers(topic), 1 if topic in self.wait_for else 0)
            if sub.get_publisher_count() < need:
                out.append(topic)
        return out + [x for x in self.wait_for if x not in self._subs]

    def _check_ready(self, force=False):
        """Say hello (an ack with stamp 0) once every publisher in the graph is matched, so that no
        message is published before the recorder can take it; after ``ready_timeout_s`` anyway."""
        from std_msgs.msg import Header
        if not self._ready:
            missing = self._unmatched()
            late = time.monotonic() - self._t_start > self.ready_timeout
            if missing and not late and not force:
                return
            if missing and late:
                self.get_logger().warning(f"ready after {self.ready_timeout:g} s without a matched publisher "
                                          f"on {missing}; messages published on them before matching are lost")
            self._ready = True
            self._ack_pub = self.create_publisher(Header, t.TOPIC_ACK, t.DATA_QOS)
            self.roster.announce()                   # now with the ack publisher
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
        """Ack the last sample once every ``complete_topics`` topic with a publisher is recorded up to it
        (the simulator exits on this ack); gives up after ``final_timeout_s``."""
        final_ns = self._final[0] * 1_000_000_000 + self._final[1]
        lagging = [x for x, ns in self._tracked.items() if ns < final_ns and x in self._subs
                   and (self.bag.counts.get(x) or self._subs[x].get_publisher_count())]
        if lagging:
            if time.monotonic() - self._final_since < self.final_timeout:
                return
            self.get_logger().warning(f"last sample: {lagging} not recorded up to t = {final_ns * 1e-9:.6f} s "
                                      f"after {self.final_timeout:g} s; acknowledging anyway")
        self._final_since = None
        self._ack()
        self._final = None

    def _on_tick(self):
        self._quiet_ticks = self._quiet_ticks + 1 if self._imu_since_tick == 0 else 0
        if self._final is not None:
            self._try_final()
        elif self._quiet_ticks * TICK_S >= self.idle_ack_s and self._imu_since_ack > 0:
            self._ack()            # traffic stopped with samples unacknowledged
        self._imu_since_tick = 0
        if self._pending:
            self._resolve_pending()
        if not self._ready or self._last_imu is None:
            self._check_ready()

    def _flush_if_due(self):
        """Crash safety: flush once ``flush_s`` (less one poll) has passed, checked after every poll, so
        a SIGKILL loses at most the last ``flush_s`` of messages."""
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s - self.poll_s:
            self._last_flush = now
            try:
                flushed = self.bag.flush()
            except BagError as exc:     # a full disk, say (one line naming the file and the errno)
                self.write_error = f"flushing the bag failed: {exc}"
                raise rt.Stopped() from None
            if not flushed and not getattr(self, "_flush_warned", False):
                self._flush_warned = True
                self.get_logger().warning("this rosbags version gives no flush: the bag is not crash-safe")

    def _resolve_pending(self):
        known = dict(self.get_topic_names_and_types())
        for topic in list(self._pending):
            types = known.get(topic)
            if types:
                self._pending.remove(topic)
                self.get_logger().info(f"{topic}: type {types[0]}")
                self._subscribe(topic, types[0])

    # -- run and shutdown ------------------------------------------------------
    def run(self):
        self._spin = rt.Spinner(self, poll_s=self.poll_s, tick_s=TICK_S)
        try:
            while not rt.stop_requested():
                self._spin.wait(0.1)
                self._flush_if_due()
        except rt.Stopped:
            if self.write_error:
                raise rt.NodeRuntimeError(self.write_error) from None
            raise
        return rt.EXIT_OK

    def on_shutdown(self):
        """After a stop signal: take what is still in flight until DRAIN_QUIET_S of quiet (at most drain_s), close."""
        self._stopping = True
        if rt.stop_requested():
            self.get_logger().info(f"{rt.stop_signal_name()}: closing the bag")
        spin = getattr(self, "_spin", None)
        if spin is not None and self.write_error is None:
            t_end = time.monotonic() + self.drain_s
            self._last_rx = time.monotonic()
            try:        # quiet means: a drain found nothing, DRAIN_QUIET_S after the last message
                while time.monotonic() < t_end:
                    if spin.wait(0.02) == 0 and time.monotonic() - self._last_rx >= DRAIN_QUIET_S:
                        break
            except rt.Stopped:
                pass
        self.close()

    def close(self):
        if self.rejected:
            self.bag.set_custom_data(REJECTED_KEY, yaml.safe_dump(self.rejected))
        try:
            counts = self.bag.close()
        except BagError as exc:         # a write failed before: the bag stays as flushed (ssins bag repair)
            self.write_error = self.write_error or str(exc)
            counts = self.bag.counts
        out = {"bag": str(self.bag.path), "storage": self.bag.storage, "counts": counts,
               "total": int(sum(counts.values())), "rejected": self.rejected,
               "foreign": list(self.roster.foreign), "run_id": self.roster.run_id}
        counts_path(self.bag.path).write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
        width = max(len(x) for x in counts) if counts else 0
        lines = "\n".join(f"  {x:<{width}} {n}" for x, n in counts.items())
        refused = sum(sum(v.values()) for v in self.rejected.values())
        self.get_logger().info(f"bag {self.bag.path} closed, {sum(counts.values())} messages"
                               f"{f', {refused} refused' if refused else ''}:\n{lines}")
        return counts


def main(args=None):
    return rt.run_node(BagRecorder, args=args, name=NODE_NAME)


if __name__ == "__main__":
    raise SystemExit(main())
