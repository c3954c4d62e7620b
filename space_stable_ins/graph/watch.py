"""The launcher's own ROS node during a run (:class:`Watch`)."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable

from ..nodes import contract as t


class Watch:
    """The launcher's own node (own rclpy context): /clock progress, the acks (who holds a stall), the
    producer's end of stream, and the run's roster (foreign nodes and publishers on the run's topics)."""

    def __init__(self, domain: int, run_id: str, members: Iterable[str] = ()) -> None:
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Header

        from ..nodes.roster import RunRoster
        from ..nodes.spinner import Spinner
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("ssins_graph", context=self.ctx)
        self.sim_s: float | None = None
        # best effort: the launcher never holds the graph back
        self.node.create_subscription(Clock, t.TOPIC_CLOCK, self._clock,
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.acks: dict[str, float] = {}    # consumer -> last acked stamp (s), for naming who holds a stall
        self.node.create_subscription(Header, t.TOPIC_ACK, self._ack,
                                      QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.end_s: float | None = None     # the producer's end of stream: its consumers may finish from now on
        self.node.create_subscription(Header, t.TOPIC_END, self._end, t.LATCHED_QOS)
        self.foreign: list[str] = []
        watch = [*sorted(t.PUBLISHERS), t.TOPIC_ACK]
        self.roster = RunRoster(self.node, run_id, watch=watch, on_foreign=self.foreign.append, period_s=0.5,
                                members=members)
        self.roster.announce()
        self.spinner = Spinner(self.node)

    def _clock(self, msg):
        s = msg.clock.sec + msg.clock.nanosec * 1e-9
        if self.sim_s is None or s > self.sim_s:
            self.sim_s = s

    def _end(self, msg):
        self.end_s = msg.stamp.sec + msg.stamp.nanosec * 1e-9

    def _ack(self, msg):
        s = msg.stamp.sec + msg.stamp.nanosec * 1e-9
        if s > self.acks.get(msg.frame_id, -1.0):
            self.acks[msg.frame_id] = s

    def laggers(self) -> list[str]:
        """The consumers whose last ack is the oldest."""
        if not self.acks:
            return []
        low = min(self.acks.values())
        return sorted(n for n, s in self.acks.items() if s <= low + 1e-9)

    def other_nodes(self) -> list[str]:
        """The nodes on the domain that are not this run's (users' own nodes: welcome, listed in the summary)."""
        own = {a["node"] for a in self.roster.own()} | {self.node.get_name()} | self.roster.members
        return sorted(f"{ns.rstrip('/')}/{n}" for n, ns in self.node.get_node_names_and_namespaces()
                      if n not in own and not n.startswith("_"))

    def spin(self, timeout: float) -> None:
        """Sleep, then take everything queued (one wake-up per supervision loop, not per message)."""
        time.sleep(timeout)
        self.spinner.drain()                                # the messages and the roster's timer

    def close(self) -> None:
        try:
            self.spinner.shutdown()
            self.node.destroy_node()
            self.rclpy.shutdown(context=self.ctx)
            self.ctx.destroy()
        except Exception:       # noqa: BLE001
            pass
