"""Fuzzing: property-based tests (hypothesis) of the scenario loader and the message adapters, and
malformed messages into every node of a running graph (short here; bench/fuzz_nodes.py runs 10,000
per node and prints its figures)."""

import math
import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from space_stable_ins.core import scenario
from space_stable_ins.nodes import adapters
from space_stable_ins.nodes.bag_recorder import finite_payload

values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                      lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=12), children,
                                                                                       max_size=4), max_leaves=12)
keys = st.sampled_from(["name", "start", "motion", "duration_h", "imu_rate_hz", "nav_rate_hz", "output_interval_s",
                        "seed", "damping", "errors", "replay", "bogus"])
sections = {"start": st.fixed_dictionaries({}, optional={"latitude_deg": values, "altitude_m": values}),
            "errors": st.fixed_dictionaries({}, optional={"gyro": st.fixed_dictionaries(
                {}, optional={"bias_deg_h": values, "scale_factor_ppm": values, "misalignment_arcsec": values}),
                "accel": values, "input_model": values})}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(keys, values, max_size=6), st.sampled_from(sorted(sections)).flatmap(
    lambda k: st.tuples(st.just(k), sections[k])))
def test_scenario_loader_gives_a_scenario_or_a_scenario_error(mapping, section):
    mapping = dict(mapping)
    mapping[section[0]] = section[1]
    try:
        scn = scenario.from_mapping(mapping)
    except scenario.ScenarioError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert scn.duration > 0 and scn.imu_rate > 0 and math.isfinite(scn.trajectory.L0)


@given(st.integers(min_value=-2**62, max_value=2**62), st.sampled_from([0.005, 0.01, 0.001]))
def test_sample_grid_helpers(ns, dt):
    k = adapters.index_of_ns(ns, dt)
    if adapters.on_grid(ns, dt):
        assert k >= 0 and abs(ns - round((k + 1) * dt * 1e9)) <= 1000


@given(st.binary(max_size=200), st.sampled_from(["sensor_msgs/msg/Imu", "geometry_msgs/msg/Vector3Stamped",
                                                 "sensor_msgs/msg/NavSatFix", "std_msgs/msg/String"]))
def test_raw_message_checks_never_raise_on_garbage(data, msgtype):
    assert finite_payload(msgtype, data) in (True, False)
    try:
        adapters.cdr_stamp_ns(data)
        adapters.cdr_frame_id(data)
    except (struct.error, IndexError):
        assert len(data) < 16


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
       st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=30),
       st.integers(0, 2**31 - 1), st.integers(0, 999_999_999))
def test_raw_payload_check_matches_the_values(vec, frame, sec, nsec):
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import serialize_message
    m = Vector3Stamped()
    m.header.frame_id, m.header.stamp.sec, m.header.stamp.nanosec = frame, sec, nsec
    m.vector.x, m.vector.y, m.vector.z = vec
    data = serialize_message(m)
    assert finite_payload("geometry_msgs/msg/Vector3Stamped", data) == bool(np.isfinite(vec).all())
    assert adapters.cdr_stamp_ns(data) == sec * 1_000_000_000 + nsec
    assert adapters.cdr_frame_id(data) == frame.encode()


def test_a_stray_future_stamp_does_not_block_the_run_s_own_messages():
    """Found by bench/fuzz_nodes.py: a foreign command stamped 10,000 samples ahead was dropped as
    'not published yet' only after it had become the topic's last stamp, so every real command
    after it was 'out of order' and the lockstep graph deadlocked."""
    from space_stable_ins.nodes.guard import InputGuard

    class Logger:
        def warning(self, _msg):
            pass

    class Node:
        def get_logger(self):
            return Logger()

    dt = 0.005
    guard = InputGuard(Node(), dt=dt, n_samples=21600)
    ns = [round((k + 1) * dt * 1e9) for k in range(10600)]
    topic = "/ssins/gimbal/command"
    assert guard.check_parts(topic, ns[530], "", (0.0, 0.0, 0.0), max_index=540)
    assert not guard.check_parts(topic, ns[10519], "", (0.0, 0.0, 0.0), max_index=540)
    assert guard.check_parts(topic, ns[531], "", (0.0, 0.0, 0.0), max_index=540)
    assert guard.counts[(topic, "stamp of a sample not published yet")] == 1


def test_malformed_messages_into_every_node_of_a_running_graph(ros_env, tmp_path):
    from nodefuzz import fuzz_graph
    r = fuzz_graph(tmp_path, ros_env, n_per_topic=300, hours=0.01)
    assert r["sent_total"] == 6 * 300, r
    # alive to the end: finished at the end of stream (0) or stopped then (130)
    assert all(code in (0, 130) for name, code in r["exit_codes"].items() if name != "sensor_simulator"), r
    assert r["exit_codes"]["sensor_simulator"] == 0 and r["tracebacks"] == 0, r
    assert r["fixes"] == r["n_nav"] and r["max_nav_diff_nmi"] < 1e-6, r          # the results are unchanged
    mech = r["dropped"]["ssins: mechanization"]
    assert mech.get("/ssins/imu: non-finite value (NaN/inf)", 0) > 0 and mech.get("/ssins/imu: wrong frame_id", 0) > 0
