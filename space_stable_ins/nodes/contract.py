"""The node graph's topic contract: the names, types and frames of :mod:`space_stable_ins.topics`
and the QoS each topic uses (the README tabulates it).

One place for what the nodes, the recorder, bag play and the launcher must agree on.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..topics import *  # noqa: F403  (this module is the topics plus their QoS)
from ..topics import TOPIC_END, TOPIC_RUN, TOPIC_SCENARIO

#: how long a producer (sensor_simulator, bag play) waits after its last sample for the consumers' acks
#: (parameter finish_timeout_s); the launcher's stall limit at the end of the stream is longer
FINISH_TIMEOUT_S = 60.0

DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /ssins/run: every node of a run announces itself (latched, one message per node)
ROSTER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def qos_for(topic: str) -> QoSProfile:
    """The QoS a node uses for ``topic``."""
    if topic in (TOPIC_SCENARIO, TOPIC_END):
        return LATCHED_QOS
    if topic == TOPIC_RUN:
        return ROSTER_QOS
    return DATA_QOS
