"""The in-process graph's parts (graph/inprocess.py): several nodes' Spinners on one executor, each keeping
its own callbacks' exceptions; the recorder's acks for a followed topic (lockstep_on) and when they call
the topic complete; stepped time and capture in realtime pacing; a parameter error of an in-process node."""

import time

import pytest

from space_stable_ins.nodes.bag_recorder import TopicAcks
from space_stable_ins.nodes.lockstep import consumer_topic
from space_stable_ins.nodes.process import Finished
from space_stable_ins.testing import GraphTestError


class _Acker:
    def __init__(self):
        self.acks = []

    def done(self, ns, force=False):
        self.acks.append(ns)


def test_topic_acks_follow_the_stamps_and_know_the_end():
    a = TopicAcks(_Acker())
    assert not a.complete(1000)
    for ns in (100, 200, 200, 150, 300):         # a repeated or older stamp is not acked again
        a.seen(ns)
    assert a.acker.acks == [100, 200, 300] and a.period_ns == 100
    assert not a.complete(400) and a.complete(399) and a.complete(300)  # the next one would come at 400
    assert consumer_topic("lockstep:/my/out") == "/my/out" and consumer_topic("mechanization") is None


def test_spinners_on_one_executor_keep_their_own_exceptions(ros_context):
    import rclpy
    from std_msgs.msg import Header

    from space_stable_ins.nodes.spinner import Spinner
    a = rclpy.create_node("a", context=ros_context)
    b = rclpy.create_node("b", context=ros_context)
    got = []

    def on_b(msg):
        got.append(msg)
        raise Finished(3)

    pub = a.create_publisher(Header, "/x", 10)
    b.create_subscription(Header, "/x", on_b, 10)
    sa = Spinner(a)
    sb = Spinner(b, share=sa)
    assert sb.executor is sa.executor
    deadline = time.monotonic() + 20
    while not pub.get_subscription_count() and time.monotonic() < deadline:
        sa.wait(0.05)
    pub.publish(Header())
    while not got and time.monotonic() < deadline:
        sa.wait(0.05)                          # a's spinner drains b's callback ...
    assert got and sa.take_raised() is None    # ... whose exception stays with b
    exc = sb.take_raised()
    assert isinstance(exc, Finished) and exc.status == 3 and sb.take_raised() is None
    sa.shutdown()


def test_stepped_time_and_capture_in_realtime(ssins_stepped):
    graph = ssins_stepped("default", hours=0.001, pacing="realtime")
    imu = graph.capture("/ssins/imu")
    t0 = time.monotonic()
    graph.step(100)
    wall = time.monotonic() - t0
    assert graph.k == 100 and len(imu) == 100 and imu.stamps[-1] == pytest.approx(0.5)
    assert wall >= 0.45                       # on the wall clock: 100 samples at 200 Hz
    run = graph.finish()
    assert run.counts["/ssins/imu"] == 720 and len(imu) == 720
    assert run.result.diagnostics["ssins: sensor simulator"]["pacing"] == "realtime"


def test_a_parameter_error_of_an_inprocess_node(ssins_graph):
    with pytest.raises(GraphTestError, match=r"^graph run failed: node 'gimbal_controller' did not start \(exit "
                       r"code 2\): parameters 'servo_\*': servo gain zeta must be > 0"):
        ssins_graph("default", hours=0.001, params={"gimbal_controller": {"servo_zeta": -1.0}})
