"""The rclpy side of the lockstep credit window (flow-control logic itself: nodes/flow.py, rclpy-free):
:class:`FlowAcker`, a consumer's acks, and :class:`CreditGate`, the producer's waits (the sensor
simulator and bag play).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from . import contract
from .process import NodeRuntimeError
from .spinner import steady_clock

if TYPE_CHECKING:
    from .flow import CreditWindow
    from .spinner import Spinner

#: consumer names of the form ``lockstep:/a/topic``: the recorder acks for a (user's) topic it records
TOPIC_CONSUMER = "lockstep:"


def consumer_topic(name: str) -> str | None:
    """The topic a ``lockstep:/a/topic`` consumer follows, or None for a node name."""
    return name[len(TOPIC_CONSUMER):] if name.startswith(TOPIC_CONSUMER) else None


class FlowAcker:
    """Consumer side of the sensor simulator's credit window (see nodes/flow.py).

    ``done(stamp)`` records that the IMU sample ending at ``stamp`` (or the
    output derived from it) is completely processed; an ack (std_msgs/Header,
    frame_id = node name, stamp = that stamp) is published every ``ack_every``
    calls, and a steady-clock timer (every ``TICK_S``) flushes the latest one
    ``flush_s`` after the last ``done`` (so the last sample of a run is always acked).  Before the
    first ``done`` the timer publishes a *hello* ack (stamp 0, sample index -1)
    every ``hello_s`` once every subscription in ``inputs`` has a matched
    publisher (or ``ready()`` is true): the simulator starts only when every consumer said hello.
    ``name``: the consumer name it acks as (default: the node's name; the recorder acks for a followed
    topic as ``lockstep:/the/topic``); ``publisher``: an ack publisher of the node to share (one per node,
    so that the run's roster counts it once).
    """

    TICK_S = 0.05

    def __init__(self, node: Any, inputs: Iterable[Any] = (), ack_every: int = 1, flush_s: float = 0.1,
                 hello_s: float = 0.25, ready: Callable[[], bool] | None = None, name: str | None = None,
                 publisher: Any = None) -> None:
        from std_msgs.msg import Header
        self._node = node
        self._inputs = list(inputs)
        self._ready = ready or (lambda: all(sub.get_publisher_count() > 0 for sub in self._inputs))
        self._every = max(1, int(ack_every))
        self._msg = Header()
        self._msg.frame_id = name or node.get_name()
        self.publisher = publisher or node.create_publisher(Header, contract.TOPIC_ACK, contract.DATA_QOS)
        self._done: tuple[int, int] | None = None        # (sec, nanosec) of the latest processed sample
        self._acked: tuple[int, int] | None = None
        self._pending = 0
        self._hello_s = hello_s
        self._last_hello = -1e9
        self._flush_s = flush_s
        self._done_at = 0.0
        self._timer = node.create_timer(self.TICK_S, self._tick, clock=steady_clock())
        self.acks_sent = 0

    def done(self, stamp: Any, force: bool = False) -> None:
        """``stamp``: a builtin_interfaces/Time or nanoseconds."""
        self._done = divmod(stamp, 1_000_000_000) if isinstance(stamp, int) else (stamp.sec, stamp.nanosec)
        self._done_at = time.monotonic()
        self._pending += 1
        if force or self._pending >= self._every:
            self._publish(self._done)

    def _publish(self, sec_nsec):
        self._msg.stamp.sec, self._msg.stamp.nanosec = sec_nsec
        self.publisher.publish(self._msg)
        self._acked = sec_nsec
        self._pending = 0
        self.acks_sent += 1

    def _tick(self):
        now = time.monotonic()
        if self._done is None:
            if now - self._last_hello >= self._hello_s and self._ready():
                self._last_hello = now
                self._publish((0, 0))
        elif self._done != self._acked and now - self._done_at >= self._flush_s:
            self._publish(self._done)


class CreditGate:
    """The rclpy side of the lockstep credit window (:class:`nodes.flow.CreditWindow`), for the
    producers that pace on it: the sensor simulator and bag play.

    :meth:`wait_for_consumers`: every consumer said hello and every subscription of ``data_pubs``
    is matched; :meth:`blocked`: wait a little while sample k is held back, warn, give up on a
    consumer that left the graph; :meth:`finish`: until the last sample is acked.  ``check()``
    is called while waiting (stop requests, foreign sources).
    """

    BLOCKED_WARN_S = 5.0        # wall seconds blocked before the "waiting for" warning
    SILENT_READY_S = 5.0        # a discovered consumer that never says hello counts as ready after this
    MATCH_SETTLE_S = 2.0        # max wait for unmatched subscriptions once all consumers are ready
    START_SETTLE_S = 0.25       # all ready and matched for this long before the first sample
    CONSUMER_LOST_S = 10.0      # a lagging consumer absent from the graph this long: give up

    def __init__(self, node: Any, spin: Spinner, window: CreditWindow, data_pubs: Iterable[Any],
                 start_timeout: float, finish_timeout: float, check: Callable[[], Any],
                 settle_s: float = START_SETTLE_S) -> None:
        self.node, self.spin, self.window = node, spin, window
        self.settle_s = settle_s        # START_SETTLE_S; 0 in one process (local endpoints match at once)
        self.data_pubs = list(data_pubs)
        self.start_timeout, self.finish_timeout = start_timeout, finish_timeout
        self.check = check
        self.created = time.monotonic()
        self._blocked_since: float | None = None
        self._last_warn = -1e9
        self._lost_since: dict[str, float] = {}

    def ack_publishers(self) -> set[str]:
        return {i.node_name for i in self.node.get_publishers_info_by_topic(contract.TOPIC_ACK)}

    def wait_for_consumers(self) -> None:
        log = self.node.get_logger()
        consumers = list(self.window.acked)
        log.info(f"lockstep: waiting for the consumers {consumers} to say hello on {contract.TOPIC_ACK}")
        t0 = time.monotonic()
        seen: dict[str, float] = {}
        ready_at = settled_at = None
        while True:
            self.spin.drain()
            self.check()
            now = time.monotonic()
            present = self.ack_publishers()
            for name in consumers:
                if name in present:
                    seen.setdefault(name, now)
            missing = [n for n in self.window.silent()
                       if not (n in seen and now - seen[n] >= self.SILENT_READY_S)]
            unmatched = [p.topic_name for p in self.data_pubs
                         if p.get_subscription_count() < self.node.count_subscribers(p.topic_name)]
            if missing or unmatched:
                settled_at = None
            if not missing:
                ready_at = ready_at or now
                if not unmatched:
                    # the two directions of DDS endpoint discovery are independent: give the
                    # writer side a moment to see every reader the consumers' hellos imply
                    settled_at = settled_at or now
                    if now - settled_at >= self.settle_s:
                        break
                elif now - ready_at > self.MATCH_SETTLE_S:
                    log.warning(f"starting with unmatched subscriptions on {unmatched} (incompatible QoS?)")
                    break
            if now - t0 > self.start_timeout:
                detail = "; ".join(f"{n}: " + self._not_ready(n, n in seen) for n in missing)
                raise NodeRuntimeError(
                    f"consumers not ready after start_timeout_s = {self.start_timeout:g} s: {detail} "
                    f"(parameter 'consumers' = {consumers}; pacing:=realtime runs without them)")
            self.spin.wait(0.05)
        silent = self.window.silent()
        if silent:
            log.warning(f"consumers {silent} never said hello (an ack with stamp 0): counted as ready "
                        f"{self.SILENT_READY_S:g} s after their discovery")
        self.window.start()
        log.info(f"all consumers ready after {time.monotonic() - t0:.2f} s: starting")

    def _not_ready(self, name, seen):
        topic = consumer_topic(name)
        if topic is not None:
            return (f"nobody publishes {topic} (lockstep_on: the recorder follows it once it has a publisher)"
                    if not self.node.count_publishers(topic) else f"{topic} not yet matched by the recorder")
        return "discovered, no hello ack yet" if seen else f"no publisher on {contract.TOPIC_ACK}"

    DISCOVERY_S = 1.5           # a new participant has discovered the ones already on the domain

    def settle_matches(self, timeout_s: float | None = None) -> None:
        """Realtime start: at least DISCOVERY_S after the node came up, until every subscription of
        ``data_pubs`` seen in the graph is matched (stable for START_SETTLE_S), at most ``timeout_s``
        more: a recorder or consumer already running then misses nothing."""
        timeout_s = self.MATCH_SETTLE_S if timeout_s is None else timeout_s
        self.node.get_logger().info(f"realtime: {self.DISCOVERY_S:g} s for discovery, then the first sample "
                                    "(nothing waits for consumers)")
        while time.monotonic() - self.created < self.DISCOVERY_S:
            self.check()
            self.spin.wait(0.05)
        t0 = time.monotonic()
        settled_at = None
        while time.monotonic() - t0 < timeout_s:
            self.check()
            unmatched = [p for p in self.data_pubs
                         if p.get_subscription_count() < self.node.count_subscribers(p.topic_name)]
            now = time.monotonic()
            if unmatched:
                settled_at = None
            else:
                settled_at = settled_at or now
                if now - settled_at >= self.settle_s:
                    return
            self.spin.wait(0.05)

    def running(self) -> None:
        self._blocked_since = None

    def blocked(self, k: int, describe: Callable[[], str]) -> None:
        """Sample k is held back: wait a little; ``describe()`` says why (for the warning)."""
        now = time.monotonic()
        if self._blocked_since is None:
            self._blocked_since = now
        self.spin.wait(0.01)
        if now - self._blocked_since > self.BLOCKED_WARN_S:
            laggers = self.window.laggers(k)
            if now - self._last_warn > self.BLOCKED_WARN_S:
                self._last_warn = now
                self.node.get_logger().warning(f"blocked {now - self._blocked_since:.0f} s at sample {k}: "
                                               + describe())
            self._check_lost(laggers, now, k)

    def describe_window(self, k: int) -> str:
        laggers = self.window.laggers(k)
        return (f"waiting for the ack of sample {k - self.window.window} on {contract.TOPIC_ACK} from: "
                + ", ".join(f"{n} (last ack {self.window.acked[n]})" if consumer_topic(n) is None else
                            f"{consumer_topic(n)} (lockstep_on; last message at sample {self.window.acked[n]})"
                            for n in laggers))

    def _check_lost(self, laggers, now, k):
        if not laggers:
            return
        present = self.ack_publishers()
        for name in laggers:
            topic = consumer_topic(name)
            if (name in present) if topic is None else self.node.count_publishers(topic) > 0:
                self._lost_since.pop(name, None)
            elif now - self._lost_since.setdefault(name, now) > self.CONSUMER_LOST_S:
                raise NodeRuntimeError(
                    f"consumer '{name}' left the graph (no publisher on {topic or contract.TOPIC_ACK} for "
                    f"{self.CONSUMER_LOST_S:.0f} s) at sample {k}; giving up")

    def finish(self, last: int, strict: bool = True) -> None:
        """Until every consumer acked sample ``last`` (``strict=False``: those present; a warning on timeout)."""
        t0 = time.monotonic()
        while True:
            laggers = self.window.not_acked(last)
            if not strict:
                present = self.ack_publishers()
                laggers = [n for n in laggers if n in present]
            if not laggers:
                return
            self.check()
            now = time.monotonic()
            if now - t0 > self.finish_timeout:
                message = (f"consumers {laggers} did not ack the last sample {last} within "
                           f"finish_timeout_s = {self.finish_timeout:g} s")
                if strict:
                    raise NodeRuntimeError(message)
                self.node.get_logger().warning(message)
                return
            if now - t0 > self.BLOCKED_WARN_S and now - self._last_warn > self.BLOCKED_WARN_S:
                self._last_warn = now
                self.node.get_logger().warning(f"waiting for the ack of the last sample {last} from {laggers}")
            self.spin.wait(0.01)
