"""Every node started alone, as ``ros2 run space_stable_ins <node>`` does (README "Each node on its own").

* sensor_simulator alone (realtime, its default): publishes /ssins/imu at 200 Hz within 1 % of
  wall time, says that it holds the platform with an ideal servo, reports its schedule jitter;
* gimbal_controller, mechanization, error_monitor alone: say what they wait for, stay up, stop
  cleanly on SIGINT (130);
* mechanization + error_monitor fed by ``bag_play`` (rate pacing) of a recorded run: they publish
  fixes and errors equal to the recorded ones;
* bag_recorder alone records what a realtime simulator publishes.
"""

import time

import pytest
import rclpy
import yaml
from rclpy.qos import QoSProfile, ReliabilityPolicy

from space_stable_ins.nodes import adapters as ad
from space_stable_ins.nodes import contract as tc
from space_stable_ins.nodes.spinner import Spinner


def test_simulator_alone_publishes_at_200_hz_of_wall_time(ros_context, ssins_node, spin_until):
    from sensor_msgs.msg import Imu
    node = rclpy.create_node("listener", context=ros_context)
    got = []
    node.create_subscription(Imu, tc.TOPIC_IMU, lambda m: got.append((time.monotonic(), ad.stamp_ns(m.header.stamp))),
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    spinner = Spinner(node)
    sim = ssins_node("sensor_simulator", params={"duration_h": 0.003})        # 10.8 s, realtime by default
    assert spin_until(spinner, lambda: len(got) >= 200, 20.0, [sim]), sim.describe()
    t0, n0 = time.monotonic(), len(got)
    spin_until(spinner, lambda: False, 4.0)
    rate = (len(got) - n0) / (time.monotonic() - t0)
    assert rate == pytest.approx(200.0, rel=0.01), rate
    stamps = [s for _w, s in got]
    assert stamps == sorted(stamps) and stamps[1] - stamps[0] == 5_000_000       # sample grid, in order
    assert sim.wait(20.0) == 0, sim.describe()
    log = sim.log()
    assert "pacing realtime" in log and "ideal servo" in log and "of samples within 1 ms of schedule" in log, log
    assert "Traceback" not in log
    node.destroy_node()


@pytest.mark.parametrize("name, waits_for", [
    ("gimbal_controller", "waiting for the scenario on /ssins/scenario"),     # no scenario_file: the stream's
    ("mechanization", "waiting for the scenario on /ssins/scenario"),
    ("error_monitor", "waiting for the scenario on /ssins/scenario"),
    ("bag_recorder", "waiting for publishers on"),
])
def test_a_consumer_alone_says_what_it_waits_for(ssins_node, tmp_path, name, waits_for):
    params = {"output": str(tmp_path / "alone.mcap")} if name == "bag_recorder" else {}
    proc = ssins_node(name, params=params)
    deadline = time.monotonic() + 15.0
    while waits_for not in proc.log() and time.monotonic() < deadline and proc.alive():
        time.sleep(0.1)
    assert waits_for in proc.log() and proc.alive(), proc.describe()
    assert proc.stop() == 130, proc.describe()
    assert "Traceback" not in proc.log()


def test_mechanization_and_monitor_alone_fed_by_bag_play(ssins_graph, ssins_node, ssins_bag, ros_context,
                                                          spin_until, tmp_path):
    """Record a short graph run, then bag_play (lockstep: it waits for their hello) into a mechanization
    and an error_monitor started by hand: they publish the same fixes and errors as in the recording."""
    from geometry_msgs.msg import Vector3Stamped
    from sensor_msgs.msg import NavSatFix
    run = ssins_graph("default", hours=0.003)
    bag = ssins_bag(run.bag)
    node = rclpy.create_node("listener", context=ros_context)
    fixes, errors = [], []
    subs = [node.create_subscription(NavSatFix, tc.TOPIC_NAV_FIX, fixes.append, tc.DATA_QOS),
            node.create_subscription(Vector3Stamped, tc.TOPIC_ERROR_POSITION, errors.append, tc.DATA_QOS)]
    spinner = Spinner(node)
    scn_file = tmp_path / "recorded.yaml"
    scn_file.write_text(yaml.safe_dump(bag.scenario.raw, sort_keys=False))
    common = {"scenario_file": str(scn_file)}
    mech = ssins_node("mechanization", params=common)
    mon = ssins_node("error_monitor", params=common)
    # this listener's subscriptions matched (reader side) before the play starts
    assert spin_until(spinner, lambda: all(s.get_publisher_count() for s in subs), 15.0, [mech, mon])
    play = ssins_node("bag_play", params={"bag": str(run.bag), "pacing": "lockstep",
                                           "consumers": ["mechanization", "error_monitor"]})
    n = bag.topics["/ssins/nav/fix"][1]
    assert spin_until(spinner, lambda: len(errors) >= n and len(fixes) >= n, 30.0, [mech, mon]), \
        play.describe() + mech.describe()
    assert play.wait(20.0) == 0, play.describe()
    rec = bag.topic("/ssins/nav/fix")
    assert [ad.stamp_ns(f.header.stamp) * 1e-9 for f in fixes] == pytest.approx(list(rec.t), abs=1e-9)
    assert [f.latitude for f in fixes] == list(rec["latitude"])
    assert [f.longitude for f in fixes] == list(rec["longitude"])
    rec_err = bag.topic("/ssins/error/position")
    assert [e.vector.y for e in errors] == list(rec_err["vector.y"])
    assert "playing" in play.log() and "finished" in play.log()
    node.destroy_node()


def test_recorder_records_a_realtime_simulator(ssins_node, ssins_bag, tmp_path):
    rec = ssins_node("bag_recorder", params={"output": str(tmp_path / "rt.mcap"), "ready_timeout_s": 3.0})
    deadline = time.monotonic() + 30.0            # a realtime simulator waits for nobody: start it once
    while "ready after" not in rec.log() and time.monotonic() < deadline:     # the recorder is subscribed
        time.sleep(0.1)
    # realtime waits for nobody; start_handshake makes it wait for its consumers' hello first (ssins graph
    # does that), so the recorder misses not even the first samples
    sim = ssins_node("sensor_simulator", params={"duration_h": 0.003, "real_time_factor": 4.0,
                                                 "consumers": ["bag_recorder"], "start_handshake": True})
    assert sim.wait(20.0) == 0, sim.describe()
    time.sleep(0.5)
    assert rec.stop() == 130, rec.describe()
    bag = ssins_bag(tmp_path / "rt.mcap")
    assert bag.topics["/ssins/imu"][1] == 2160
    assert bag.scenario.name == "default"
