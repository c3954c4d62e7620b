"""``bag_recorder``: record the node graph into a rosbag2 bag (mcap or sqlite3) with the package's writer.

Raw (CDR) subscriptions straight into the bag; bag time = header stamp (sim time).  It records
what the run published and only that: a message on a sample-stamped topic with NaN/inf, a stamp
off the sample grid, a duplicate or out-of-order stamp is refused by the nodes' own input guard
(counted by topic and reason, in ``<bag>.counts.json`` and the bag's custom_data, never written);
publishers that are not the run's own are found with the ``/ssins/run`` roster and reported.
Crash safety: the bag is flushed every ``flush_s`` (1 s) of wall time, so a SIGKILL loses at most
the messages of the last second; ``ssins bag repair`` rebuilds the index.  In lockstep it is a
consumer of the credit window (the nodes' acker: every ``ack_every`` recorded IMU messages, hello once
every publisher in the graph is matched); the ack of the scenario's last sample waits until every
``complete_topics`` topic is recorded up to it.  ``lockstep_topics`` (a user's output topics,
``ssins graph``'s ``lockstep_on``): recorded, and acked for as the consumer ``lockstep:/the/topic``
with the stamp of each message, so that the simulator does not run more than its window ahead of
that topic; the last sample is acked for it once the topic's next message (at its observed period)
would fall after the end.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import time
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..bags import cdr
from ..bags.errors import BagError
from ..bags.runbag import FOREIGN_KEY, REJECTED_KEY, RUN_ID_KEY, SCENARIO_KEY, TAINTED_KEY, counts_path
from ..bags.typestore import leading_stamp
from ..bags.writer import BagWriter
from . import contract as t
from .adapters import cdr_frame_id, cdr_stamp_ns, index_of_ns
from .guard import InputGuard
from .lockstep import FlowAcker
from .params import (
    FRAME_PARAMS,
    RUN_ID,
    RUN_MEMBERS,
    RUN_PARAMS,
    NodeParameterError,
    Param,
    check_unknown_parameters,
    declare,
    declare_all,
    declare_frames,
    explicit_parameters,
)
from .process import EXIT_OK, NodeRuntimeError, Stopped, process_args, run_node, stop_requested, stop_signal_name
from .provenance import HeldStart
from .roster import RunRoster
from .spinner import Spinner, steady_clock

if TYPE_CHECKING:
    from collections.abc import Sequence

NODE_NAME = t.RECORDER
STORAGES = ("mcap", "sqlite3")
TICK_S = 0.05
DRAIN_QUIET_S = 0.3         # after a stop signal: drain until this long without a message (at most drain_s)
#: every graph topic but the internal flow control (acks, end of stream): recorded when asked for
DEFAULT_TOPICS = [x for x in t.TOPIC_TYPES if x not in t.FLOW_TOPICS]
#: topics stamped with IMU sample stamps up to the last one: recorded completely before the final ack
DEFAULT_COMPLETE_TOPICS = [x for x in t.SAMPLE_STAMPED_TOPICS if x not in (t.TOPIC_IMU, t.TOPIC_REPLAY_GYRO)]
#: topics the standard graph publishes from the start: wait for a matched publisher before hello
#: (the platform topics only exist with a ``platform:`` scenario: matched when the simulator has them)
DEFAULT_WAIT_FOR = [x for x in DEFAULT_TOPICS
                    if x not in (t.TOPIC_SCENARIO, t.TOPIC_REPLAY_GYRO, t.TOPIC_RUN, *t.PLATFORM_TOPICS)]
#: taken even when not recorded: the acks follow the IMU stream, the checks and the final ack the scenario
TAKEN_TOPICS = (t.TOPIC_IMU, t.TOPIC_SCENARIO)
#: the checked types: their float64 fields follow each other (offsets from bags/cdr.py)
_PAYLOAD = (t.IMU, t.VECTOR3_STAMPED, t.NAVSATFIX)
OWN_PARAMS = (
    Param("output", "", "the bag to write (a rosbag2 directory)", bool, "the bag path is required"),
    Param("storage", "mcap", "rosbag2 storage", choices=STORAGES),
    Param("topics", DEFAULT_TOPICS, "topics to record", bool, "is empty: nothing to record"),
    Param("ack_every", 20, "lockstep: one ack per this many recorded IMU messages", lambda v: v >= 1,
          "must be >= 1"),
    Param("drain_s", 1.0, "after a stop signal, take what is in flight for at most this long", lambda v: v >= 0,
          "must be >= 0"),
    Param("idle_ack_s", 0.05, "lockstep: ack the last recorded sample after this long without traffic",
          lambda v: v > 0, "must be > 0"),
    Param("complete_topics", DEFAULT_COMPLETE_TOPICS, "topics recorded up to the last sample before its ack"),
    Param("final_timeout_s", 10.0, "wait this long for complete_topics before acking the last sample",
          lambda v: v > 0, "must be > 0"),
    Param("poll_s", 0.005, "sleep between two takes of the queued messages", lambda v: 0 < v <= 0.1,
          "must be in (0, 0.1] s"),
    Param("wait_for", DEFAULT_WAIT_FOR, "topics that need a matched publisher before the hello ack"),
    Param("ready_timeout_s", 10.0, "say hello after this long even with unmatched publishers", lambda v: v > 0,
          "must be > 0"),
    Param("flush_s", 1.0, "flush the bag every this many wall seconds (crash safety)", lambda v: 0 < v <= 60,
          "must be in (0, 60] s"),
    Param("record_nodes", [""], "nodes (e.g. a user's, beside the graph) whose published topics are recorded too, "
          "as they appear"),
    Param("lockstep_topics", [""], "lockstep: topics (header-stamped) recorded and acked for as the consumer "
          "lockstep:TOPIC, message by message (a user's node in lockstep without acks of its own)"),
)
PARAMS = OWN_PARAMS + FRAME_PARAMS + RUN_PARAMS


def message_class(msgtype: str) -> Any:
    """'sensor_msgs/msg/Imu' -> the rclpy message class."""
    import importlib
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


@lru_cache(maxsize=64)
def _float64s(msgtype: str, frame_id_len: int, little: bool) -> tuple[int, struct.Struct]:
    pos, count = cdr.float64_span(msgtype, frame_id_len)
    return pos, struct.Struct(f"{'<' if little else '>'}{count}d")


def finite_payload(msgtype: str, data: bytes | bytearray | memoryview) -> bool:
    """Whether the float64 fields of a serialized Imu / Vector3Stamped / NavSatFix are all finite (one
    struct unpack and ``math.isfinite``: 4 us an IMU message, numpy's frombuffer and isfinite 11 us)."""
    if msgtype not in _PAYLOAD:
        return True
    try:
        pos, layout = _float64s(msgtype, cdr.frame_id_bytes(data), data[1] == 1)
        return all(map(math.isfinite, layout.unpack_from(data, pos)))
    except (ValueError, IndexError, struct.error):
        return False


class TopicAcks:
    """The acks for one followed topic (consumer ``lockstep:TOPIC``): each message's stamp, and the end."""

    def __init__(self, acker: FlowAcker) -> None:
        self.acker = acker
        self.last_ns: int | None = None
        self.period_ns: int | None = None

    def seen(self, ns: int) -> None:
        if self.last_ns is not None and ns > self.last_ns:
            self.period_ns = ns - self.last_ns
        if self.last_ns is None or ns > self.last_ns:
            self.last_ns = ns
            self.acker.done(ns)

    def complete(self, final_ns: int) -> bool:
        """Whether the topic has all it will have up to the last sample (its next message would come after)."""
        return self.last_ns is not None and (self.last_ns >= final_ns or (
            self.period_ns is not None and self.last_ns + self.period_ns > final_ns))


class BagRecorder(Node):
    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        if "use_sim_time" not in explicit_parameters(NODE_NAME, process_args()):
            self.set_parameters([Parameter("use_sim_time", value=True)])
        p = declare_all(self, OWN_PARAMS)
        frames = declare_frames(self)
        self.ack_every = p["ack_every"]
        self.drain_s = p["drain_s"]
        self.final_timeout = p["final_timeout_s"]
        self.poll_s = p["poll_s"]
        self.wait_for = [x for x in p["wait_for"] if x]
        self.ready_timeout = p["ready_timeout_s"]
        self.flush_s = p["flush_s"]
        self.idle_ack_s = p["idle_ack_s"]
        run_id = declare(self, RUN_ID)
        declare(self, RUN_MEMBERS)             # the roster takes it (users' nodes of the run)
        check_unknown_parameters(self, process_args())
        try:
            self.bag = BagWriter(p["output"], p["storage"]).open()
        except BagError as exc:
            raise NodeParameterError(f"parameter 'output': {exc}") from None
        topics, complete, storage = p["topics"], p["complete_topics"], p["storage"]
        self.record_nodes = [x.lstrip("/") for x in p["record_nodes"] if x]
        self.lockstep_topics = [x for x in dict.fromkeys(p["lockstep_topics"]) if x]
        self.topic_acks = {}             # followed topic -> TopicAcks, once subscribed and the recorder is ready
        self._next_discovery = 0.0
        # the run's own messages only: the sample grid and the end are set from /ssins/scenario
        self.guard = InputGuard(self, verb="refused a message (not the run's own, not recorded)")
        self.own_stream = self.guard.own_stream
        self.guard.on_foreign_message = self._mark_tainted
        for topic, frame in frames.by_topic.items():
            self.guard.expect_frame(topic, frame)
        self._tracked = {x: 0 for x in complete if x}
        self._subs = {}
        self._holds = []                 # HeldStart of each sample-stamped topic: first messages held while in doubt
        self._pending = []
        self.acker = None                # the lockstep acker, once every publisher in the graph is matched
        self._stopping = False
        self._last_imu = None            # stamp (ns) of the last IMU message recorded
        self._last_index = None          # scenario's last sample index, once /ssins/scenario is in
        self._dt = None
        self._last_rx = time.monotonic()
        self._final = None
        self._final_since = None
        self._t_start = self._last_flush = time.monotonic()
        self.write_error = None
        for topic in dict.fromkeys(topics + [x for x in self.lockstep_topics if x not in topics]):
            msgtype = t.TOPIC_TYPES.get(topic)
            if msgtype is None:
                self._pending.append(topic)
            else:
                self._subscribe(topic, msgtype)
        for topic in TAKEN_TOPICS:      # taken, not recorded, when left out of 'topics'
            if topic not in self._subs:
                self._subscribe(topic, t.TOPIC_TYPES[topic], record=False)
        if self._pending:
            self.get_logger().info(f"waiting for the type of {self._pending} in the ROS graph")
        self.roster = RunRoster(self, run_id, watch=[x for x in self._subs if x in t.PUBLISHERS],
                                on_foreign=self._on_foreign)
        self.roster.announce()
        self.bag.set_custom_data(RUN_ID_KEY, run_id)
        self.create_timer(TICK_S, self._on_tick, clock=steady_clock())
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
        elif topic in self.lockstep_topics:
            if not leading_stamp(msgtype):
                raise NodeParameterError(f"parameter 'lockstep_topics': {topic} has type {msgtype}, without a "
                                         "header stamp to follow")
            cb = self._followed_cb(conn, topic)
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
        except (BagError, OSError) as exc:      # a full disk, say: stop with status 1, what was flushed kept
            self.write_error = f"writing {conn.topic} to {self.bag.path} failed: {_describe_os_error(exc)}"
            raise Stopped() from None
        self._last_rx = time.monotonic()

    @property
    def rejected(self) -> dict[str, dict[str, int]]:
        """{topic: {reason: count}} of the refused messages."""
        out: dict[str, dict[str, int]] = {}
        for (topic, reason), n in sorted(self.guard.counts.items()):
            out.setdefault(topic, {})[reason] = n
        return out

    def _accept_sample(self, topic, msgtype, data, seq=None):
        """The stamp (ns) of a message on a sample-stamped topic if it is the run's own, else None (refused:
        unreadable, NaN/inf, frame, grid, then whose it is by the publisher's sequence, then the order)."""
        try:
            ns = cdr_stamp_ns(data)
            frame = cdr_frame_id(data).decode("utf-8", "replace")
        except (ValueError, IndexError, struct.error):       # a runt message
            self.guard.drop(topic, "unreadable message")
            return None
        if not finite_payload(msgtype, data):
            self.guard.drop(topic, "non-finite value (NaN/inf)")
            return None
        return ns if self.guard.check_parts(topic, ns, frame, seq=seq) else None

    def _sample_cb(self, conn, topic, msgtype):
        is_imu = topic == t.TOPIC_IMU
        tracked = self._tracked if topic in self._tracked else None

        def take(data, info):
            ns = self._accept_sample(topic, msgtype, data, info.get("publication_sequence_number"))
            if ns is None:
                return
            self._write(conn, ns, data)
            if is_imu:
                self._on_imu(ns)
            elif tracked is not None:
                if ns > tracked[topic]:
                    tracked[topic] = ns
                if self._final is not None:
                    self._try_final()
        # a copy in before the run's first message must not anchor the run's sequence (provenance.StartHold)
        held = HeldStart(topic, take, lambda: self.roster.crowded(topic), lambda: self.own_stream, cdr_stamp_ns)
        self._holds.append(held)
        return held

    def _stamped_cb(self, conn):
        def cb(data):
            try:
                ns = cdr_stamp_ns(data)
            except (ValueError, IndexError, struct.error):
                self.guard.drop(conn.topic, "unreadable message")
                return
            self._write(conn, ns, data)
        return cb

    def _followed_cb(self, conn, topic):
        write = self._stamped_cb(conn)

        def cb(data):
            write(data)
            acks = self.topic_acks.get(topic)
            if acks is not None and not self._stopping:
                try:            # noqa: SIM105 -- per message: cheaper than entering contextlib.suppress
                    acks.seen(cdr_stamp_ns(data))
                except (ValueError, IndexError, struct.error):
                    pass                # counted by the write above
                if self._final is not None:
                    self._try_final()
        return cb

    def _follow_topics(self):
        """Ackers for the followed topics once subscribed (the recorder's own acker first: one publisher)."""
        for topic in self.lockstep_topics:
            sub = self._subs.get(topic)
            if sub is not None and topic not in self.topic_acks:
                self.topic_acks[topic] = TopicAcks(FlowAcker(
                    self, ack_every=self.ack_every, flush_s=self.idle_ack_s, name=f"lockstep:{topic}",
                    ready=sub.get_publisher_count, publisher=self.acker.publisher))
                self.get_logger().info(f"lockstep: following {topic} (acks as lockstep:{topic})")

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
            self._last_index = scn.n_samples - 1
            self.guard.set_grid(self._dt, scn.n_samples)
        return cb

    def _on_imu(self, ns):
        self._last_imu = ns
        if self._last_index is not None and self._dt and index_of_ns(ns, self._dt) >= self._last_index:
            self._final, self._final_since = ns, time.monotonic()
            self._try_final()
        elif self.acker is not None and not self._stopping:
            self.acker.done(ns)

    def _mark_tainted(self):
        """The bag's custom data says which topics had foreign messages over which span (runbag.TAINTED_KEY);
        those were refused: what is recorded is the run's own."""
        spans = self.own_stream.foreign_span.values()
        self.bag.set_custom_data(TAINTED_KEY, yaml.safe_dump({
            "topics": sorted(self.own_stream.foreign), "first_ns": min(a for a, _ in spans),
            "last_ns": max(b for _, b in spans), "refused": dict(self.own_stream.foreign),
            "reason": "foreign messages on the run's topics (publication sequence); refused, not recorded"}))
        if self.own_stream.foreign and not self.roster.foreign:
            self.roster.foreign["foreign messages on " + ", ".join(sorted(self.own_stream.foreign))] = time.time()
            self._on_foreign(None)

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

    def _check_ready(self):
        """The acker (its hello: an ack with stamp 0) once every publisher in the graph is matched, so that
        no message is published before the recorder can take it; after ``ready_timeout_s`` anyway.  Its ack
        publisher appears only then: a consumer the simulator discovers but never hears from would be
        taken as ready after a few seconds."""
        missing = self._unmatched()
        late = time.monotonic() - self._t_start > self.ready_timeout
        if missing and not late and self._last_imu is None:
            return
        if missing:
            self.get_logger().warning(f"ready after {time.monotonic() - self._t_start:.1f} s without a matched "
                                      f"publisher on {missing}; messages published on them before matching "
                                      "are lost")
        self.acker = FlowAcker(self, ack_every=self.ack_every, flush_s=self.idle_ack_s, ready=lambda: True)
        self.roster.announce()                   # now with the ack publisher
        self.get_logger().info(f"ready after {time.monotonic() - self._t_start:.2f} s")

    def _try_final(self):
        """Ack the last sample once every ``complete_topics`` topic with a publisher is recorded up to it
        (the simulator exits on this ack); gives up after ``final_timeout_s``."""
        final_ns = self._final
        lagging = [x for x, ns in self._tracked.items() if ns < final_ns and x in self._subs
                   and (self.bag.counts.get(x) or self._subs[x].get_publisher_count())]
        lagging += [x for x in self.lockstep_topics if x not in self.topic_acks or
                    not self.topic_acks[x].complete(final_ns)]
        if lagging:
            if time.monotonic() - self._final_since < self.final_timeout:
                return
            self.get_logger().warning(f"last sample: {lagging} not recorded up to t = {final_ns * 1e-9:.6f} s "
                                      f"after {self.final_timeout:g} s; acknowledging anyway")
        self._final_since = None
        self._final = None
        if self.acker is None:          # data before our hello (we are not in 'consumers'?)
            self._check_ready()
        if not self._stopping:
            self.acker.done(final_ns, force=True)
            for acks in self.topic_acks.values():
                acks.acker.done(final_ns, force=True)

    def _on_tick(self):
        for held in self._holds:
            held.poll()
        if self._final is not None:
            self._try_final()
        if self._pending:
            self._resolve_pending()
        if self.record_nodes and time.monotonic() >= self._next_discovery:
            self._next_discovery = time.monotonic() + 0.5
            self._discover_node_topics()
        if self.acker is None:
            self._check_ready()
        if self.acker is not None and len(self.topic_acks) < len(self.lockstep_topics):
            self._follow_topics()

    def _discover_node_topics(self):
        """The topics the ``record_nodes`` publish, recorded from when they appear (their types from the graph)."""
        for name in self.record_nodes:
            ns, _, base = name.rpartition("/")
            try:
                published = self.get_publisher_names_and_types_by_node(base, "/" + ns)
            except Exception:       # noqa: BLE001 - NodeNameNonExistentError: not (yet) in the graph
                continue
            for topic, types in published:
                if topic in self._subs or topic in self._pending or topic in ("/rosout", "/parameter_events") \
                        or not types:
                    continue
                self.get_logger().info(f"{topic} ({types[0]}, from {name}): recorded from now on")
                self._subscribe(topic, types[0])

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
                raise Stopped() from None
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
    def attach(self, spinner: Spinner) -> None:
        """In an in-process graph (graph/inprocess.py): spun by ``spinner``'s executor, flushed on a timer
        (what :meth:`run` does in a process of its own)."""
        self._spin = spinner
        self.create_timer(self.flush_s, self._flush_if_due, clock=steady_clock())

    def run(self) -> int:
        self._spin = Spinner(self, poll_s=self.poll_s)
        try:
            while not stop_requested():
                self._spin.wait(0.1)
                self._flush_if_due()
        except Stopped:
            if self.write_error:
                raise NodeRuntimeError(self.write_error) from None
            raise
        return EXIT_OK

    def on_shutdown(self) -> str | None:
        """After a stop signal: take what is still in flight until DRAIN_QUIET_S of quiet (at most drain_s), close."""
        self._stopping = True
        if stop_requested():
            self.get_logger().info(f"{stop_signal_name()}: closing the bag")
        spin = getattr(self, "_spin", None)
        if spin is not None and self.write_error is None:
            t_end = time.monotonic() + self.drain_s
            self._last_rx = time.monotonic()
            try:        # quiet means: a drain found nothing, DRAIN_QUIET_S after the last message
                while time.monotonic() < t_end:
                    if spin.wait(0.02) == 0 and time.monotonic() - self._last_rx >= DRAIN_QUIET_S:
                        break
            except Stopped:
                pass
        if self.write_error is None:
            with contextlib.suppress(Stopped):
                for held in self._holds:
                    held.poll(force=True)
        return self.close()

    def close(self) -> str | None:
        """Close the bag and write its counts; a write failure here is returned as one line (exit status 1)."""
        reported = self.write_error         # a write failure while recording already ended the node
        if self.rejected:
            self.bag.set_custom_data(REJECTED_KEY, yaml.safe_dump(self.rejected))
        try:
            counts = self.bag.close()
        except (BagError, OSError) as exc:  # the bag stays as last flushed: `ssins bag repair` rebuilds its index
            self.write_error = self.write_error or (str(exc) if isinstance(exc, BagError) else
                                                    f"closing {self.bag.path} failed: {_describe_os_error(exc)}")
            counts = self.bag.counts
        out = {"bag": str(self.bag.path), "storage": self.bag.storage, "counts": counts,
               "total": int(sum(counts.values())), "rejected": self.rejected,
               "foreign": list(self.roster.foreign), "run_id": self.roster.run_id}
        path = counts_path(self.bag.path)
        try:
            path.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
        except OSError as exc:
            path.unlink(missing_ok=True)
            self.write_error = self.write_error or f"writing {path} failed: {_describe_os_error(exc)}"
        width = max(len(x) for x in counts) if counts else 0
        lines = "\n".join(f"  {x:<{width}} {n}" for x, n in counts.items())
        refused = sum(sum(v.values()) for v in self.rejected.values())
        self.get_logger().info(f"bag {self.bag.path} closed, {sum(counts.values())} messages"
                               f"{f', {refused} refused' if refused else ''}:\n{lines}")
        return None if self.write_error == reported else self.write_error


def _describe_os_error(exc):
    """'No space left on device (errno 28)' for an OSError (also one a BagError wraps), else its text."""
    cause = exc if isinstance(exc, OSError) else exc.__cause__ or exc.__context__
    if isinstance(cause, OSError) and cause.errno:
        return f"{cause.strerror or cause} (errno {cause.errno})"
    return f"{type(exc).__name__}: {exc}"


def main(args: Sequence[str] | None = None) -> int:
    return run_node(BagRecorder, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
