"""Malformed messages into the nodes of a running graph: the fuzzer of test/test_fuzz.py and
bench/fuzz_nodes.py (a test helper, not part of the package)."""

import time
from pathlib import Path

import numpy as np
import yaml

from space_stable_ins.testing import NodeProcess, TopicData, assert_nav_matches, node_args, spin_until

FUZZ_KINDS = ("random", "nan", "stamp", "frame", "oversized")


def malformed(msg_cls, kind, rng, dt=0.005, k_now=100, frame="stable_element", names=("mechanization",)):
    """One malformed message of ``msg_cls`` (Imu, Vector3Stamped, NavSatFix or std_msgs/Header).

    ``kind``: random fields (frame_id and stamp included), a NaN/inf value on a plausible stamp,
    a bad stamp (0, off the grid, a duplicate, far ahead), a wrong frame_id on a grid stamp, or
    an oversized frame_id (64 kB).
    """
    m = msg_cls()
    header = m if msg_cls.__name__ == "Header" else m.header
    k = int(rng.integers(0, max(k_now, 1)))
    t = (k + 1) * dt
    if kind == "random":
        t = float(rng.uniform(-1e3, 1e6))
        header.frame_id = "".join(chr(c) for c in rng.integers(32, 127, int(rng.integers(0, 40))))
    elif kind == "stamp":           # zero, off the grid, long past, far ahead
        t = float(rng.choice([0.0, (k + 1.5) * dt, max(k_now - 400, 1) * dt, (k_now + 10_000) * dt, 1e9]))
        header.frame_id = frame
    elif kind == "frame":
        header.frame_id = str(rng.choice(["", "base_link", "map", frame.upper(), frame + " "]))
    elif kind == "oversized":
        header.frame_id = "x" * 65536
    else:
        header.frame_id = frame
    if msg_cls.__name__ == "Header":
        header.frame_id = str(rng.choice([*names, "intruder"])) if kind != "oversized" else header.frame_id
    sec = int(np.floor(t))
    header.stamp.sec = int(np.clip(sec, -2**31, 2**31 - 1))
    header.stamp.nanosec = int(np.clip(round((t - sec) * 1e9), 0, 999_999_999))
    values = [float(v) for v in rng.normal(0.0, 10.0 ** rng.uniform(-3, 6), 6)]
    bad = float(rng.choice([np.nan, np.inf, -np.inf]))
    name = msg_cls.__name__
    if name == "Imu":
        (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z, m.linear_acceleration.x,
         m.linear_acceleration.y, m.linear_acceleration.z) = values
        if kind == "nan":
            m.angular_velocity.x = bad
    elif name == "Vector3Stamped":
        m.vector.x, m.vector.y, m.vector.z = values[:3]
        if kind == "nan":
            m.vector.y = bad
    elif name == "NavSatFix":
        m.latitude, m.longitude, m.altitude = values[:3]
        if kind == "nan":
            m.altitude = bad
    return m


def fuzz_graph(directory, env, n_per_topic=500, hours=0.003, seed=0, timeout_s=300.0):
    """Malformed messages into every node of a lockstep graph while it runs (no run id: the nodes
    started by hand, as a user would), then its navigation against the batch engine.

    Returns a dict: the messages sent per topic and kind, the nodes' exit codes (stopped with
    SIGINT: 130 means alive to the end), what each node dropped by reason (its final
    diagnostics), and ``max_nav_diff_nmi`` (graph fixes vs ``core.batch.run``)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, NavSatFix
    from std_msgs.msg import Header

    from space_stable_ins.core import batch, units
    from space_stable_ins.core import scenario as scenario_mod
    from space_stable_ins.nodes import contract as tc
    from space_stable_ins.nodes.spinner import Spinner
    from space_stable_ins.resources import config_path

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    scn = scenario_mod.load(config_path("default.yaml")).with_changes(duration_h=hours, output_interval_s=0.1)
    scn_file = directory / "scenario.yaml"
    scn_file.write_text(yaml.safe_dump(scn.raw, sort_keys=False))
    n_samples = scn.n_samples
    common = {"scenario_file": str(scn_file)}
    consumers = ["gimbal_controller", "mechanization", "error_monitor"]
    rng = np.random.default_rng(seed)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]), signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("fuzzer", context=ctx)
    fixes, diags, clock = [], [], [0.0]
    node.create_subscription(NavSatFix, tc.TOPIC_NAV_FIX, fixes.append, tc.DATA_QOS)
    node.create_subscription(Clock, tc.TOPIC_CLOCK,
                             lambda m: clock.__setitem__(0, m.clock.sec + m.clock.nanosec * 1e-9), tc.DATA_QOS)
    node.create_subscription(DiagnosticArray, tc.TOPIC_DIAGNOSTICS, diags.append, tc.DATA_QOS)
    targets = {tc.TOPIC_IMU: Imu, tc.TOPIC_GIMBAL_ANGLES: Vector3Stamped, tc.TOPIC_GIMBAL_COMMAND: Vector3Stamped,
               tc.TOPIC_NAV_FIX: NavSatFix, tc.TOPIC_TRUTH_FIX: NavSatFix, tc.TOPIC_ACK: Header}
    pubs = {topic: node.create_publisher(cls, topic, tc.DATA_QOS) for topic, cls in targets.items()}
    spinner = Spinner(node)
    procs = {}
    try:
        for name in consumers:
            procs[name] = NodeProcess.console(name, node_args(common), env, directory / f"{name}.log")
        spin_until(spinner, lambda: all(node.count_publishers(tc.TOPIC_ACK) >= len(consumers) for _ in [0]), 30.0,
                   procs.values())
        procs["sensor_simulator"] = NodeProcess.console("sensor_simulator", node_args(dict(
            common, pacing="lockstep", consumers=consumers, start_timeout_s=60.0)), env,
            directory / "sensor_simulator.log")
        sent = {topic: dict.fromkeys(FUZZ_KINDS, 0) for topic in targets}
        total = n_per_topic * len(targets)
        t0 = time.monotonic()
        i = 0
        while procs["sensor_simulator"].alive() and time.monotonic() - t0 < timeout_s:
            spinner.wait(0.002)
            if clock[0] < 2.5:                # the run's progress comes from /clock (only the simulator's)
                continue
            for _ in range(20):
                if i >= total:
                    break
                topic = list(targets)[i % len(targets)]
                kind = FUZZ_KINDS[(i // len(targets)) % len(FUZZ_KINDS)]
                k_now = round(clock[0] * scn.imu_rate)
                pubs[topic].publish(malformed(targets[topic], kind, rng, 1.0 / scn.imu_rate, k_now,
                                              names=[*consumers, "bag_recorder"]))
                sent[topic][kind] += 1
                i += 1
        spin_until(spinner, lambda: len(fixes) >= scn.n_nav, 30.0)
        sim_rc = procs["sensor_simulator"].wait(60.0)
        deadline = time.monotonic() + 20.0      # the consumers finish at the end of stream by themselves
        while any(procs[n].alive() for n in consumers) and time.monotonic() < deadline:
            spinner.wait(0.05)
    finally:
        codes = {n: p.stop() for n, p in procs.items()}
        spin_until(spinner, lambda: False, 1.0)          # their final diagnostics (published on SIGINT)
        spinner.shutdown()              # else its executor keeps the fuzzer's participant on the domain
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()
    codes["sensor_simulator"] = sim_rc
    dropped = {}
    for arr in diags:
        for st in arr.status:
            vals = {kv.key: kv.value for kv in st.values}
            dropped[st.name] = {k[len("dropped "):]: int(v) for k, v in vals.items() if k.startswith("dropped ")}
    # our subscription also sees the fuzzer's own fixes: keep what is on a navigation step end
    dt, spn = 1.0 / scn.imu_rate, scn.samples_per_nav
    ours = []
    for f in fixes:
        t = f.header.stamp.sec + f.header.stamp.nanosec * 1e-9
        k = round(t / dt) - 1
        near = abs(f.latitude - scn.trajectory.L0 / units.DEG) < 0.1 and \
            abs(f.longitude - scn.trajectory.lam0 / units.DEG) < 0.1       # the fuzzer's fixes are random
        if (f.header.frame_id == "stable_element" and abs(t - (k + 1) * dt) < 1e-6 and (k + 1) % spn == 0
                and 0 <= k < n_samples and near):
            ours.append((t, f.latitude, f.longitude, f.altitude))
    a = np.array(ours).reshape(-1, 4)
    nav = TopicData("/ssins/nav/fix", "sensor_msgs/msg/NavSatFix", a[:, 0],
                    {"latitude": a[:, 1], "longitude": a[:, 2], "altitude": a[:, 3]})
    ref = batch.run(scn)
    diff = assert_nav_matches(nav, ref, tol_nmi=1e9)
    logs = "".join((directory / f"{n}.log").read_text(errors="replace") for n in procs)
    return {"sent": sent, "sent_total": i, "exit_codes": codes, "dropped": dropped, "fixes": len(ours),
            "n_nav": scn.n_nav, "n_samples": n_samples, "max_nav_diff_nmi": diff,
            "tracebacks": logs.count("Traceback"), "callback_errors": logs.count("could not be processed")}
