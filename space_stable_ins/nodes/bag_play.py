"""``bag_play`` node: publish a recorded bag's topics in bag order, to re-run nodes against a stream.

The comparison workflow without re-simulating: record once, then run a modified mechanization
(ours with other parameters, or a user's node) against the same IMU stream.  The serialized
messages go out unchanged (raw publish; ``restamp``: header stamps set to the play clock).  The
options of ``ros2 bag play`` (Jazzy) are parameters here: topic selection (``topics``,
``exclude_topics``, ``regex``, ``exclude_regex``; remap with ``-r old:=new``), the window
(``start_offset_s``, ``playback_duration_s``, ``playback_until_s``), ``loop``, ``delay_s``,
``clock_hz``, ``start_paused`` with pause / resume / step (services ``~/pause`` ... and keys),
QoS overrides from a file and the read-ahead size.  ``pacing``: ``rate`` (bag time x ``rate``
against wall time; 0 = as fast as possible) or ``lockstep`` (the simulator's credit window on the
played ``/ssins/imu`` samples: nothing is dropped, the consumers ack as for the simulator).

Before its first message it waits until the subscribers matched (rate pacing: at least
``min_subscribers`` per played data topic, and the nodes named in ``wait_for_subscribers``;
lockstep: the consumers' hello).  At the end it prints a report of drops and gaps per topic,
and announces the end on ``/ssins/flow/end``.  docs/bag_play.md has the details and the
differences from ``ros2 bag play``.
"""

from __future__ import annotations

import os
import sys
import time
from typing import TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from ..bags import reader, runbag
from ..bags.errors import BagError
from ..bags.play import EMPTY, PlayClock, PlayReport, PlayWindow, ReadAhead, TopicFilter
from ..core import scenario as scenario_mod
from . import contract as t
from . import flow
from .adapters import cdr_stamp_ns, index_of_ns, ns_to_stamp, stamp_ns, with_cdr_stamp
from .bag_recorder import message_class
from .diagnostics import diagnostic_array
from .lockstep import CreditGate
from .params import (
    RUN_ID,
    RUN_MEMBERS,
    RUN_PARAMS,
    NodeParameterError,
    Param,
    check_unknown_parameters,
    declare,
    declare_all,
)
from .play_control import RATE_STEP, Keyboard, create_services
from .process import EXIT_OK, NodeRuntimeError, Stopped, process_args, run_node, stop_requested
from .qos_file import load_qos_overrides
from .roster import RunRoster
from .spinner import SLICE_S, Spinner, steady_clock
from .subscriber_wait import SubscriberWait

if TYPE_CHECKING:
    from collections.abc import Sequence

NODE_NAME = t.PLAY
#: what the downstream nodes (mechanization, error_monitor) take from a run: played by default
DEFAULT_TOPICS = [t.TOPIC_SCENARIO, t.TOPIC_IMU, t.TOPIC_GIMBAL_ANGLES, t.TOPIC_TRUTH_FIX,
                  t.TOPIC_TRUTH_VELOCITY, t.TOPIC_TRUTH_ATTITUDE]
#: of the default topics, those a bag may lack; no node of the graph takes them, so with the default list
#: the subscriber wait leaves them out (a hand-started mechanization + error_monitor is enough)
OPTIONAL_TOPICS = {t.TOPIC_SCENARIO, t.TOPIC_TRUTH_VELOCITY, t.TOPIC_TRUTH_ATTITUDE}
DEFAULT_CONSUMERS = [t.MECHANIZATION, t.MONITOR, t.RECORDER]
PACINGS = ("rate", "lockstep")
#: flow control and run identity belong to the live run, never to a played one
NEVER_PLAYED = {t.TOPIC_ACK: "flow control", t.TOPIC_END: "flow control (bag play announces its own end)",
                t.TOPIC_RUN: "run identity (bag play announces its own)"}
#: /clock: 100 Hz, so that a timer on sim time at the 10-Hz navigation rate fires within a tenth of
#: its period of its due time (ros2 bag play: none unless --clock, whose bare value is 40 Hz)
DEFAULT_CLOCK_HZ = 100.0
WAIT_HINT = ("start the nodes that take them, play fewer topics (--topics, --exclude-topics), wait only for "
             "named nodes (--wait-for NODE) or do not wait (--min-subscribers 0); as node parameters: topics, "
             "exclude_topics, wait_for_subscribers, min_subscribers, start_timeout_s")
END_LINGER_S = 2.0          # after the end message: wait this long at most for its subscribers to take it
QUIET_S, SPIN_S = 2e-3, 5e-4    # rate pacing: no callbacks this close to a due time; then busy-wait the last bit
DRAIN_S = 2e-3              # between messages, run the ready callbacks at most this often


def _distinct_names(v):
    """A list of distinct names (topics, nodes)."""
    return all(isinstance(x, str) for x in v) and len(set(v)) == len(v)


OWN_PARAMS = (
    Param("bag", "", "the bag to play (a rosbag2 directory, .mcap or .db3)", bool, "the bag to play is required"),
    Param("topics", list(DEFAULT_TOPICS), "topics to play ([''] : every topic, or only those `regex` matches)",
          _distinct_names, "expected a list of distinct topic names"),
    Param("exclude_topics", [""], "topics not to play", _distinct_names, "expected a list of distinct topic names"),
    Param("regex", "", "also play the topics whose whole name matches this regular expression"),
    Param("exclude_regex", "", "do not play the topics whose whole name matches this regular expression"),
    Param("pacing", "rate", "rate: bag time x rate against wall time; lockstep: the credit window", choices=PACINGS),
    Param("rate", 1.0, "rate pacing: bag time per wall time (0: as fast as possible)", lambda v: v >= 0,
          "must be >= 0 (0: as fast as possible)"),
    Param("loop", False, "rate pacing: start again at the window's start after its end, until stopped"),
    Param("start_offset_s", 0.0, "start this many seconds after the bag's first message", lambda v: v >= 0,
          "must be >= 0"),
    Param("playback_duration_s", -1.0, "play this many bag seconds from the start (< 0: no limit)"),
    Param("playback_until_s", -1.0, "play the messages up to this bag time, s (< 0: no limit)"),
    Param("playback_until_ns", -1, "the same in ns (exact; not together with playback_until_s)"),
    Param("delay_s", 0.0, "wait this long (wall s) before playing, at each loop", lambda v: v >= 0, "must be >= 0"),
    Param("clock_hz", DEFAULT_CLOCK_HZ, "/clock messages per second (rate pacing: of wall time; otherwise: of "
          "bag time); 0: none", lambda v: v >= 0, "must be >= 0 (0: no /clock)"),
    Param("start_paused", False, "start paused (resume: ~/resume, ~/toggle_paused or the space key)"),
    Param("keyboard_controls", True, "keys on the terminal (space, right arrow, up / down arrow)"),
    Param("qos_profile_overrides_path", "", "YAML file of QoS overrides per topic (rosbag2's format)"),
    Param("read_ahead_queue_size", 1000, "messages read ahead of the player", lambda v: v >= 1, "must be >= 1"),
    Param("restamp", False, "set header stamps to the play clock (default: the recorded stamps)"),
    Param("wait_for_subscribers", [""], "rate pacing: nodes that must have subscribed before the first message",
          _distinct_names, "expected a list of distinct node names"),
    Param("min_subscribers", 1, "rate pacing: matched subscribers each played data topic needs before the "
          "first message (0: do not wait)", lambda v: v >= 0, "must be >= 0"),
    Param("consumers", list(DEFAULT_CONSUMERS), "lockstep: the nodes whose acks gate the samples",
          lambda v: len(v) > 0 and len(set(v)) == len(v), "expected a non-empty list of distinct node names"),
    Param("window_samples", 200, "lockstep: samples out before the slowest consumer's ack", lambda v: v >= 1,
          "must be >= 1"),
    Param("start_timeout_s", 30.0, "wait this long for the subscribers (lockstep: the consumers)", lambda v: v > 0,
          "must be > 0"),
    Param("finish_timeout_s", t.FINISH_TIMEOUT_S, "wait this long for the last messages' acks", lambda v: v > 0,
          "must be > 0"),
)
PARAMS = OWN_PARAMS + RUN_PARAMS


class BagPlayNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        p = declare_all(self, OWN_PARAMS)
        self.bag = p["bag"]
        self.pacing = p["pacing"]
        self.rate = p["rate"] if self.pacing == "rate" else 0.0
        self.loop = p["loop"]
        self.delay = p["delay_s"]
        self.clock_hz = p["clock_hz"]
        self.restamp = p["restamp"]
        self.read_ahead = p["read_ahead_queue_size"]
        self.wait_names = [x for x in p["wait_for_subscribers"] if x]
        self.unwaited = OPTIONAL_TOPICS if p["topics"] == DEFAULT_TOPICS else set()
        self.min_subscribers = p["min_subscribers"]
        self.consumers = p["consumers"]
        self.start_timeout = p["start_timeout_s"]
        self.finish_timeout = p["finish_timeout_s"]
        run_id = declare(self, RUN_ID)
        declare(self, RUN_MEMBERS)             # the roster takes it (users' nodes of the run)
        check_unknown_parameters(self, process_args())
        if self.loop and self.pacing == "lockstep":
            raise NodeParameterError("parameter 'loop': lockstep consumers integrate one stream; loop with "
                                     "pacing rate")
        if p["playback_until_s"] >= 0 and p["playback_until_ns"] >= 0:
            raise NodeParameterError("parameters 'playback_until_s' and 'playback_until_ns': give one of them")
        until_ns = p["playback_until_ns"] if p["playback_until_ns"] >= 0 else (
            round(p["playback_until_s"] * 1e9) if p["playback_until_s"] >= 0 else -1)
        try:
            topics, _ = reader.bag_info(self.bag)
            first_ns, _ = reader.bag_times(self.bag)
        except BagError as exc:
            raise NodeParameterError(f"parameter 'bag': {exc}") from None
        self.window = PlayWindow.of(first_ns or 0, p["start_offset_s"], p["playback_duration_s"], until_ns)
        self.topics, not_played = self._select(topics, p)
        counts = {x: i.count for x, i in topics.items()}
        self.n_imu = counts.get(t.TOPIC_IMU, 0) if t.TOPIC_IMU in self.topics else 0
        if self.pacing == "lockstep" and not self.n_imu:
            raise NodeParameterError(f"pacing lockstep needs {t.TOPIC_IMU} among the played topics "
                                     "(its samples are the credit window's unit)")
        self.dt, self.first_index = None, 0
        if self.pacing == "lockstep":
            try:
                scn = scenario_mod.loads(runbag.scenario_text(self.bag))
            except (BagError, scenario_mod.ScenarioError) as exc:
                raise NodeParameterError(f"pacing lockstep needs the run's scenario in the bag: {exc}") from None
            self.dt = 1.0 / scn.imu_rate
        overrides = load_qos_overrides(p["qos_profile_overrides_path"]) if p["qos_profile_overrides_path"] else {}
        for x in sorted(set(overrides) - set(self.topics)):
            self.get_logger().warning(f"QoS override for {x}: not a played topic, not used")
        self.pubs, self.stamped, self.latched = {}, set(), set()
        for topic, msgtype in self.topics.items():
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                raise NodeParameterError(f"{topic}: message type {msgtype} is not available in this ROS "
                                         "install") from None
            fields = list(cls.get_fields_and_field_types().items())
            if fields and fields[0] == ("header", "std_msgs/Header"):
                self.stamped.add(topic)
            if t.qos_for(topic).durability == DurabilityPolicy.TRANSIENT_LOCAL:
                self.latched.add(topic)             # the run's scenario: sent first, whatever the window
            self.pubs[topic] = self.create_publisher(cls, topic, overrides.get(topic, t.qos_for(topic)))
        self.pub_clock = self.create_publisher(Clock, t.TOPIC_CLOCK, t.DATA_QOS) if self.clock_hz > 0 else None
        self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, t.DATA_QOS)
        self.pub_end = self.create_publisher(Header, t.TOPIC_END, t.qos_for(t.TOPIC_END))
        self.credit = flow.CreditWindow(self.consumers, p["window_samples"])
        self.sub_ack = self.create_subscription(Header, t.TOPIC_ACK, self._on_ack, t.DATA_QOS)
        self._foreign = []
        watch = [pub.topic_name for pub in self.pubs.values() if pub.topic_name in t.PUBLISHERS] + [t.TOPIC_ACK]
        self.roster = RunRoster(self, run_id, watch=watch, on_foreign=self._foreign.append)
        self.report = PlayReport(counts, list(self.topics), not_played)
        self.clock = PlayClock(self.window.start_ns, self.rate, paused=p["start_paused"])
        self._keyboard_wanted = p["keyboard_controls"]
        self.keyboard = None             # made by run (it changes the terminal's settings)
        self._control_services = create_services(self, self)
        self.roster.announce()
        self.played = dict.fromkeys(self.topics, 0)
        self.k = 0                       # IMU samples published
        self.last_imu_stamp = self.last_stamp = None
        self.lateness = flow.LatenessStats(1e-3)
        self._pending = None             # the message waiting for its time
        self._steps = 0                  # steps asked for while no message was pending
        self._drained_at = 0.0
        self._at_end = False             # the pass has no message left
        self._stop_asked = False
        self._next_clock = None
        self._clock_timer = None
        self._wall0 = None
        self._final_done = False
        self.get_logger().info(
            f"playing {self.bag}: " + ", ".join(
                f"{x}{'' if p.topic_name == x else ' -> ' + p.topic_name} ({counts[x]})" for x, p in self.pubs.items())
            + self._window_text() + f"; pacing {self.pacing}"
            + (f" (consumers {self.consumers}, window {p['window_samples']})" if self.pacing == "lockstep"
               else f" (rate {self.rate:g}{', as fast as possible' if self.rate == 0 else ''})")
            + (f"; loop, delay {self.delay:g} s" if self.loop else f"; delay {self.delay:g} s" if self.delay else "")
            + ("; restamp" if self.restamp else "")
            + (f"; /clock {self.clock_hz:g} Hz" if self.clock_hz else "; no /clock"))

    # -- set-up ------------------------------------------------------------------
    def _select(self, topics, p):
        """{topic: msgtype} to play (bag order of names) and {topic: why not} for the others."""
        explicit = [x for x in p["topics"] if x]
        try:
            filt = TopicFilter(explicit, p["regex"], [x for x in p["exclude_topics"] if x], p["exclude_regex"])
        except ValueError as exc:
            raise NodeParameterError(f"parameter {exc}") from None
        missing = [x for x in explicit if x not in topics and x not in OPTIONAL_TOPICS]
        if missing:
            raise NodeParameterError(
                f"parameter 'topics': {missing} not in {self.bag}; it has: "
                + ", ".join(f"{x} ({i.msgtype})" for x, i in sorted(topics.items())))
        never = dict(NEVER_PLAYED)
        if self.clock_hz > 0:
            never[t.TOPIC_CLOCK] = "bag play publishes its own /clock (clock_hz 0 plays the bag's)"
        selected, not_played = {}, {}
        for x in sorted(topics):
            if not filt.allows(x):
                not_played[x] = "filtered out"
            elif x in never:
                not_played[x] = never[x]
                if x in explicit:
                    self.get_logger().warning(f"{x} is not played: {never[x]}")
            elif topics[x].msgtype is None:
                not_played[x] = "several message types on one topic"
            else:
                selected[x] = topics[x].msgtype
        if not selected:
            raise NodeParameterError(f"no topic of {self.bag} selected (topics {explicit or 'all'}, regex "
                                     f"{p['regex']!r}, exclude_topics {[x for x in p['exclude_topics'] if x]}, "
                                     f"exclude_regex {p['exclude_regex']!r}); it has: " + ", ".join(sorted(topics)))
        return selected, not_played

    def _window_text(self):
        w = self.window
        if w.empty:
            return "; window empty (nothing to play)"
        text = f"; from bag time {w.start_ns * 1e-9:.9g} s"
        return text + (f" to {w.until_ns * 1e-9:.9g} s" if w.until_ns is not None else "")

    # -- the controls (services, keys) ---------------------------------------------
    def is_paused(self) -> bool:
        return self.clock.paused

    def set_paused(self, paused: bool) -> None:
        if paused != self.clock.paused:
            (self.clock.pause if paused else self.clock.resume)()
            self.get_logger().info("paused" if paused else "resumed")

    def play_next(self) -> tuple[bool, str]:
        """While paused: publish the next message now (rosbag2's play_next; one not read yet goes out as
        soon as it is); (done, why)."""
        if not self.clock.paused:
            return False, "not paused"
        if self._pending is None:
            if self._at_end:
                return False, "at the end of the window"
            self._steps += 1
            return True, "queued: the next message goes out as soon as it is read"
        if not self._credit_allows(self._pending[0]):
            return False, "held back by the lockstep credit window"
        topic, t_ns, data = self._pending
        self._pending = None
        self._emit(topic, t_ns, data)
        self.clock.jump(t_ns)
        return True, f"published {topic} at bag time {t_ns * 1e-9:.9g} s"

    def _credit_allows(self, topic):
        return not (self.dt and topic == t.TOPIC_IMU and not self.credit.allows(self.k))

    def change_rate(self, delta: float) -> None:
        if self.clock.set_rate(round(self.clock.rate + delta, 6)):
            self.get_logger().info(f"rate {self.clock.rate:g}")

    def request_stop(self) -> None:
        self._stop_asked = True

    def _keys(self):
        if self.keyboard is None:
            return
        for action in self.keyboard.poll():
            if action == "toggle":
                self.set_paused(not self.clock.paused)
            elif action == "next":
                self.play_next()
            else:
                self.change_rate(RATE_STEP if action == "faster" else -RATE_STEP)

    # -- running ------------------------------------------------------------------
    def _on_ack(self, msg):
        if self.dt is None:             # rate pacing: nothing waits for acks
            return
        ns = stamp_ns(msg.stamp)
        index = -1 if ns == 0 else index_of_ns(ns, self.dt) - self.first_index
        self.credit.ack(msg.frame_id, index, self.k)

    def _check(self):
        self._spin.check_stop()
        self._keys()
        if self._foreign and self.roster.run_id:
            raise NodeRuntimeError(f"{t.FOREIGN_FAILURE}{self._foreign[0]}; stopping")

    def run(self) -> int:
        self._spin = Spinner(self)
        self.keyboard = Keyboard() if self._keyboard_wanted else None
        self._gate = CreditGate(self, self._spin, self.credit, list(self.pubs.values()), self.start_timeout,
                                self.finish_timeout, self._check)
        if self.keyboard is not None and self.keyboard.active:
            self.get_logger().info("keys: space pause / resume, right arrow next message, up / down arrow rate "
                                   f"+/- {RATE_STEP:g}")
        self._publish_latched()         # before any wait: consumers started alone wait for the scenario first
        if self.pacing == "lockstep":
            self._gate.wait_for_consumers()
        else:
            self._wait_for_subscribers()
        self._wall0 = time.monotonic()
        try:
            while not self._stop_asked:
                self.clock.hold(self.window.start_ns)      # /clock stands at the start during the delay
                self._sleep(self.delay)
                self._play_pass()
                if not self.loop:
                    break
        except Stopped:
            self.report.stopped_early = True
            if self.loop:               # a loop has no end of its own: its stop is the end of the stream
                self._final()
                self._end_of_stream(stopping=True)
            raise
        self.report.stopped_early = self._stop_asked
        if self._clock_timer is not None:
            self._clock_timer.cancel()
        if self.pacing == "lockstep":
            self._gate.finish(self.k - 1)
        self._wait_acked()
        self._final()
        self._end_of_stream()
        return EXIT_OK

    def _sleep(self, seconds):
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0 and not self._stop_asked:
            self._check()
            self._spin.wait(left)

    def _wait_for_subscribers(self):
        """Rate pacing: the subscriber wait on the played data topics (not the latched scenario; with the
        default list, not the optional truth topics)."""
        data = [pub for x, pub in self.pubs.items() if x not in self.latched and x not in self.unwaited]
        if not self.min_subscribers and not self.wait_names:
            self._gate.settle_matches()
            return
        SubscriberWait(self, self._spin, data, self.min_subscribers, self.wait_names, self.start_timeout,
                       self._check, hint=WAIT_HINT).wait()

    def _publish_latched(self):
        """The latched topics (the run's scenario) go out first, whatever the window (consumers need it)."""
        latched = [x for x in self.topics if x in self.latched]
        if not latched:
            return
        for topic, t_ns, data in self._bag_messages(set(latched)):
            self._emit(topic, t_ns, data)

    def _bag_messages(self, topics, window=None):
        try:
            yield from reader.iter_raw(self.bag, topics, window.start_ns if window else None,
                                       window.stop_ns if window else None)
        except BagError as exc:
            raise NodeRuntimeError(f"bag {self.bag}: {exc}") from None

    def _play_pass(self):
        """One pass over the window: each message at its time (rate pacing), or as the credit window allows."""
        topics = {x for x in self.topics if x not in self.latched}
        if self.window.empty or not topics:
            self.report.pass_done()
            return
        self._at_end = False
        ahead = ReadAhead(lambda: self._bag_messages(topics, self.window), self.read_ahead).start()
        try:
            while not ahead.filled():
                self._check()
                self._spin.wait(0.01)
            self.clock.jump(self.window.start_ns)
            self._start_clock()
            starved_before = ahead.starved
            while not self._stop_asked:
                item = ahead.get()
                if item is EMPTY:
                    self._check()
                    self._spin.wait(0.001)
                    continue
                if item is None:
                    break
                self._pending = item
                self._wait_and_emit()
            else:
                return
            if ahead.starved > starved_before:
                self.get_logger().warning(f"the read-ahead queue ran empty {ahead.starved - starved_before} "
                                          "times: messages were late (raise read_ahead_queue_size)")
            self.report.pass_done()
        finally:
            ahead.close()
        self._at_end, self._steps = True, 0
        while self.clock.paused and not self._stop_asked:      # paused at the end: rosbag2 stays until resumed
            self._check()
            self._spin.wait(SLICE_S)

    def _wait_and_emit(self):
        """Publish ``_pending`` when its time has come (or a step published it meanwhile)."""
        topic, t_ns, data = self._pending
        while True:
            self._check()
            if self._pending is None or self._stop_asked:   # published by play_next, or stopped
                return
            due = self.clock.due(t_ns)
            if due is None:                                  # paused
                if self._steps and self._credit_allows(topic):   # a step asked for before this message was read
                    self._steps -= 1
                    self.play_next()
                else:
                    self._spin.wait(SLICE_S)
                continue
            if not self._credit_allows(topic):
                self._gate.blocked(self.k, lambda: self._gate.describe_window(self.k))
                continue
            left = due - time.monotonic()
            if left <= QUIET_S:
                break
            self._spin.wait(left - QUIET_S)
        if self.dt:
            self._gate.running()
        now = time.monotonic()
        if now - self._drained_at >= DRAIN_S:           # acks, services, timers; not per message (0.2 ms each)
            self._drained_at = now
            self._spin.drain()
        if self._pending is None:           # a step (service callback) published it meanwhile
            return
        left = due - time.monotonic()
        if left > SPIN_S:
            time.sleep(left - SPIN_S)
        while time.monotonic() < due:
            pass
        if self.rate:
            self.lateness.add(max(0.0, time.monotonic() - due))
        self._pending = None
        self._emit(topic, t_ns, data)
        if self.rate == 0:
            self.clock.jump(t_ns)

    def _emit(self, topic, t_ns, data):
        if topic in self.stamped:
            if self.restamp:
                data = with_cdr_stamp(data, t_ns)
            stamp = cdr_stamp_ns(data)
        else:
            stamp = t_ns
        if self.pub_clock is not None and self.rate == 0 and (self._next_clock is None or t_ns >= self._next_clock):
            self._publish_clock(t_ns)           # not wall-paced: /clock follows the messages, clock_hz per bag second
            self._next_clock = t_ns + round(1e9 / self.clock_hz)
        self.pubs[topic].publish(bytes(data))
        self.played[topic] += 1
        self.report.played(topic, stamp)
        if topic == t.TOPIC_IMU:
            if self.k == 0 and self.dt:
                self.first_index = index_of_ns(stamp, self.dt)
            self.k += 1
            self.last_imu_stamp = stamp
        self.last_stamp = stamp

    def _start_clock(self):
        """At a pass's start: /clock at the window's start now; wall-paced, a steady timer then publishes the
        play clock clock_hz times per wall second (rosbag2's), also during pauses and the next delay."""
        if self.pub_clock is None:
            return
        if self.rate == 0:                  # not wall-paced: /clock follows the messages (_emit)
            self._next_clock = None
            return
        self._publish_clock(self.clock.now_ns())
        if self._clock_timer is None:
            self._clock_timer = self.create_timer(1.0 / self.clock_hz, lambda: self._publish_clock(self.clock.now_ns()),
                                                  clock=steady_clock())

    def _publish_clock(self, ns):
        msg = Clock()
        ns_to_stamp(ns, msg.clock)
        self.pub_clock.publish(msg)

    def _wait_acked(self):
        """Until every subscriber has the last messages (they would be lost when this process ends)."""
        pending = list(self.pubs.values())
        t0 = time.monotonic()
        while pending:
            pending = [p for p in pending if not p.wait_for_all_acked(Duration(nanoseconds=int(SLICE_S * 1e9 / 2)))]
            self._spin.drain()
            if pending and time.monotonic() - t0 > self.finish_timeout:
                self.get_logger().warning(f"{[p.topic_name for p in pending]}: not every subscriber acknowledged the "
                                          f"last messages within finish_timeout_s = {self.finish_timeout:g} s")
                return
            if pending:
                self._spin.check_stop()

    def _end_of_stream(self, stopping=False):
        """/ssins/flow/end (latched): the stamp of the last /ssins/imu played (else of the last message), and
        a short wait for its subscribers to take it."""
        msg = Header()
        msg.frame_id = self.get_name()
        last = self.last_imu_stamp if self.last_imu_stamp is not None else self.last_stamp
        ns_to_stamp(last if last is not None else self.window.start_ns, msg.stamp)
        self.pub_end.publish(msg)
        self.get_logger().info(f"end of stream on {self.pub_end.topic_name} (stamp {stamp_ns(msg.stamp) * 1e-9:.9g} s)"
                               + (" after the stop" if stopping else ""))
        t0 = time.monotonic()
        while time.monotonic() - t0 < END_LINGER_S:
            matched = self.pub_end.get_subscription_count() >= self.count_subscribers(self.pub_end.topic_name)
            if matched and self.pub_end.wait_for_all_acked(Duration(nanoseconds=int(SLICE_S * 1e9 / 2))):
                return
            self._spin.wait(0.02)

    def _final(self):
        """The report (log) and the final /diagnostics, once."""
        if self._final_done:
            return
        self._final_done = True
        self.publish_diagnostics()
        wall = time.monotonic() - self._wall0 if self._wall0 else 0.0
        late = (f"; rate pacing: {self.lateness.share_within * 100:.1f} % within 1 ms of their time, worst "
                f"{self.lateness.worst_s * 1e3:.2f} ms late" if self.lateness.n else "")
        self.get_logger().info("\n".join(self.report.lines()))
        self.get_logger().info(f"finished: {sum(self.played.values())} messages ({self.k} IMU samples) in "
                               f"{wall:.2f} s wall{late}")

    def publish_diagnostics(self) -> None:
        vals = {"bag": self.bag, "pacing": self.pacing, "rate": self.rate, "imu_samples_played": self.k,
                "wall_time_s": time.monotonic() - self._wall0 if self._wall0 else 0.0}
        vals.update({f"played {x}": n for x, n in self.played.items()})
        vals.update(self.report.values())
        if self.lateness.n:
            vals.update(self.lateness.values())
        vals.update(self.roster.diagnostic_values())
        arr = diagnostic_array(self, "ssins: bag play", vals, level=DiagnosticStatus.OK,
                               message=f"played {sum(self.played.values())} messages")
        ns_to_stamp(self.last_stamp if self.last_stamp is not None else self.window.start_ns, arr.header.stamp)
        self.pub_diag.publish(arr)

    def on_shutdown(self) -> None:
        if self.keyboard is not None:
            self.keyboard.close()
        if self.context.ok() and self._wall0 is not None:
            self._final()


def main(args: Sequence[str] | None = None) -> int:
    status = run_node(BagPlayNode, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)
    if stop_requested():
        # stopped by a signal: rclpy is shut down and nothing of ours is open; the interpreter's own
        # finalisation (freeing scipy and the rest) takes 0.4-1.7 s on a loaded machine, too long after Ctrl-C
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
