"""``bag_play`` node: publish a recorded bag's topics in bag order, to re-run nodes against a stream.

The comparison workflow without re-simulating: record once, then run a modified mechanization
(ours with other parameters, or a user's node) against the same IMU stream.  The serialized
messages go out unchanged (raw publish).  Sim time goes out on ``/clock`` (from the bag's time
stamps).  ``pacing``: ``rate`` (bag time x ``rate`` against wall time; 0 = as fast as possible,
no flow control) or ``lockstep`` (the simulator's credit window on the played ``/ssins/imu``
samples: nothing is dropped, the consumers ack as for the simulator).
"""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..bags import reader, runbag
from ..bags.errors import BagError
from ..core import scenario as scenario_mod
from . import contract as t
from . import flow
from .diagnostics import diagnostic_array
from .lockstep import CreditGate
from .params import (RUN_ID, RUN_MEMBERS, RUN_PARAMS, NodeParameterError, Param, check_unknown_parameters,
                     declare, declare_all)
from .process import EXIT_OK, NodeRuntimeError, process_args, run_node
from .roster import RunRoster
from .spinner import Spinner
from .adapters import index_of_ns, stamp_ns
from .bag_recorder import message_class

NODE_NAME = t.PLAY
#: what the downstream nodes (mechanization, error_monitor) take from a run: played by default
DEFAULT_TOPICS = [t.TOPIC_SCENARIO, t.TOPIC_IMU, t.TOPIC_GIMBAL_ANGLES, t.TOPIC_TRUTH_FIX,
                  t.TOPIC_TRUTH_VELOCITY, t.TOPIC_TRUTH_ATTITUDE]
DEFAULT_CONSUMERS = [t.MECHANIZATION, t.MONITOR, t.RECORDER]
PACINGS = ("rate", "lockstep")
NEVER_PLAYED = (t.TOPIC_ACK, t.TOPIC_RUN, t.TOPIC_CLOCK)
OWN_PARAMS = (
    Param("bag", "", "the bag to play (a rosbag2 directory, .mcap or .db3)", bool, "the bag to play is required"),
    Param("topics", list(DEFAULT_TOPICS), "topics to play"),
    Param("pacing", "rate", "rate: bag time x rate against wall time; lockstep: the credit window", choices=PACINGS),
    Param("rate", 1.0, "rate pacing: bag time per wall time (0: as fast as possible)", lambda v: v >= 0,
          "must be >= 0 (0: as fast as possible)"),
    Param("consumers", list(DEFAULT_CONSUMERS), "lockstep: the nodes whose acks gate the samples",
          lambda v: len(v) > 0 and len(set(v)) == len(v), "expected a non-empty list of distinct node names"),
    Param("window_samples", 200, "lockstep: samples out before the slowest consumer's ack", lambda v: v >= 1,
          "must be >= 1"),
    Param("clock_period_s", 0.1, "bag seconds between /clock messages", lambda v: v > 0, "must be > 0"),
    Param("start_timeout_s", 30.0, "wait this long for the consumers", lambda v: v > 0, "must be > 0"),
    Param("finish_timeout_s", 60.0, "lockstep: wait this long for the last sample's acks", lambda v: v > 0,
          "must be > 0"),
)
PARAMS = OWN_PARAMS + RUN_PARAMS


class BagPlayNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        p = declare_all(self, OWN_PARAMS)
        self.bag = p["bag"]
        wanted = p["topics"]
        self.pacing = p["pacing"]
        self.rate = p["rate"]
        self.consumers = p["consumers"]
        window = p["window_samples"]
        self.clock_period = p["clock_period_s"]
        self.start_timeout = p["start_timeout_s"]
        self.finish_timeout = p["finish_timeout_s"]
        run_id = declare(self, RUN_ID)
        declare(self, RUN_MEMBERS)             # the roster takes it (users' nodes of the run)
        check_unknown_parameters(self, process_args())
        try:
            topics, _ = reader.bag_info(self.bag)
        except BagError as exc:
            raise NodeParameterError(f"parameter 'bag': {exc}") from None
        missing = [x for x in wanted if x not in topics]
        optional = {t.TOPIC_SCENARIO, t.TOPIC_TRUTH_VELOCITY, t.TOPIC_TRUTH_ATTITUDE}
        if [x for x in missing if x not in optional]:
            raise NodeParameterError(
                f"parameter 'topics': {[x for x in missing if x not in optional]} not in {self.bag}; it has: "
                + ", ".join(f"{x} ({i.msgtype})" for x, i in sorted(topics.items())))
        self.topics = {x: topics[x].msgtype for x in wanted if x in topics and x not in NEVER_PLAYED}
        self.counts = {x: topics[x].count for x in self.topics}
        self.n_imu = self.counts.get(t.TOPIC_IMU, 0)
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
        self.pubs = {}
        for topic, msgtype in self.topics.items():
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                raise NodeParameterError(f"{topic}: message type {msgtype} is not available in this ROS "
                                            "install") from None
            self.pubs[topic] = self.create_publisher(cls, topic, t.qos_for(topic))
        self.pub_clock = self.create_publisher(Clock, t.TOPIC_CLOCK, t.DATA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, t.TOPIC_DIAGNOSTICS, t.DATA_QOS)
        self.window = flow.CreditWindow(self.consumers, window)
        self.sub_ack = self.create_subscription(message_class("std_msgs/msg/Header"), t.TOPIC_ACK,
                                                self._on_ack, t.DATA_QOS)
        self._foreign = []
        watch = [x for x in self.topics if x in t.PUBLISHERS] + [t.TOPIC_ACK]
        self.roster = RunRoster(self, run_id, watch=watch, on_foreign=self._foreign.append)
        self.roster.announce()
        self.played = {x: 0 for x in self.topics}
        self.k = 0                       # IMU samples published
        self._wall0 = None
        self.get_logger().info(
            f"playing {self.bag}: " + ", ".join(f"{x} ({n})" for x, n in self.counts.items())
            + f"; pacing {self.pacing}"
            + (f" (consumers {self.consumers}, window {window})" if self.pacing == "lockstep"
               else f" (rate {self.rate:g}{', as fast as possible' if self.rate == 0 else ''})"))

    def _on_ack(self, msg):
        if self.dt is None:             # rate pacing: nothing waits for acks
            return
        ns = stamp_ns(msg.stamp)
        index = -1 if ns == 0 else index_of_ns(ns, self.dt) - self.first_index
        self.window.ack(msg.frame_id, index, self.k)

    def _check(self):
        self._spin.check_stop()
        if self._foreign and self.roster.run_id:
            raise NodeRuntimeError(f"{t.FOREIGN_FAILURE}{self._foreign[0]}; stopping")

    def run(self):
        self._spin = Spinner(self)
        gate = CreditGate(self, self._spin, self.window, list(self.pubs.values()), self.start_timeout,
                             self.finish_timeout, self._check)
        if self.pacing == "lockstep":
            gate.wait_for_consumers()
        else:
            gate.settle_matches()
        pacer = flow.RealtimePacer(1.0, self.rate) if self.pacing == "rate" and self.rate > 0 else None
        clock = Clock()
        next_clock = None
        self._wall0 = time.monotonic()
        t_first = None
        try:
            for topic, t_ns, data in reader.iter_raw(self.bag, set(self.topics)):
                self._check()
                if topic == t.TOPIC_SCENARIO:           # latched, bag time = receive time: out at once
                    self._publish(topic, data)
                    continue
                if pacer is not None:
                    if t_first is None:
                        t_first = t_ns
                        pacer.start()
                    pacer.sleep_until(pacer.t0 + (t_ns - t_first) * 1e-9 / self.rate, self._spin.wait)
                elif self.dt and topic == t.TOPIC_IMU:
                    while not self.window.allows(self.k):
                        gate.blocked(self.k, lambda: gate.describe_window(self.k))
                    gate.running()
                self._spin.drain()
                self._publish(topic, data)
                if topic == t.TOPIC_IMU:
                    if self.k == 0 and self.dt:
                        self.first_index = index_of_ns(t_ns, self.dt)
                    self.k += 1
                if next_clock is None or t_ns >= next_clock:
                    clock.clock.sec, clock.clock.nanosec = divmod(t_ns, 1_000_000_000)
                    self.pub_clock.publish(clock)
                    next_clock = t_ns + int(self.clock_period * 1e9)
        except BagError as exc:
            raise NodeRuntimeError(f"bag {self.bag}: {exc}") from None
        if self.pacing == "lockstep":
            gate.finish(self.k - 1)
        self.publish_diagnostics()
        wall = time.monotonic() - self._wall0
        self.get_logger().info(f"finished: {sum(self.played.values())} messages ({self.k} IMU samples) in "
                               f"{wall:.2f} s wall")
        return EXIT_OK

    def _publish(self, topic, data):
        self.pubs[topic].publish(bytes(data))
        self.played[topic] += 1

    def publish_diagnostics(self):
        vals = {"bag": self.bag, "pacing": self.pacing, "rate": self.rate, "imu_samples_played": self.k,
                "wall_time_s": time.monotonic() - self._wall0 if self._wall0 else 0.0}
        vals.update({f"played {x}": n for x, n in self.played.items()})
        vals.update(self.roster.diagnostic_values())
        self.pub_diag.publish(diagnostic_array(self, "ssins: bag play", vals, level=DiagnosticStatus.OK,
                                                  message=f"played {sum(self.played.values())} messages"))

    def on_shutdown(self):
        if self.context.ok() and self._wall0 is not None:
            self.publish_diagnostics()


def main(args=None):
    return run_node(BagPlayNode, args=args, name=NODE_NAME, params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
