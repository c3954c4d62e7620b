"""What every consumer node of the graph sets up the same way (:func:`consumer_io`): input checks, acks,
run identity, the "waiting for" line, the scenario of the stream it joins (:func:`stream_scenario`,
:class:`ScenarioCheck`) and the end of that stream (:class:`StreamEnd`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import yaml

from .. import checks
from ..core import scenario as scenario_mod
from ..core.scenario import Scenario
from . import contract
from . import params as params_mod
from .adapters import stamp_ns
from .guard import InputGuard, InputWait
from .lockstep import FlowAcker
from .process import NodeParameterError, Stopped, stop_requested
from .roster import RunRoster
from .spinner import steady_clock

MAX_AHEAD_SAMPLES = 400     # an input stamp further ahead of the last accepted one is refused (InputGuard)
#: a consumer's scenario parameters: no scenario_file means the scenario of the stream it joins
CONSUMER_SCENARIO_PARAMS = params_mod.scenario_params("")


def stream_scenario(node: Any) -> Scenario:
    """The scenario of a consumer: :data:`CONSUMER_SCENARIO_PARAMS` declared; ``scenario_file`` given: that
    file, checked against the stream's (:class:`ScenarioCheck`); empty: the latched ``/ssins/scenario`` of
    the simulator or bag play it joins (waited for, said in the log)."""
    p = params_mod.declare_all(node, CONSUMER_SCENARIO_PARAMS)
    if p["scenario_file"]:
        return params_mod.scenario_from(p)
    from rclpy.wait_for_message import wait_for_message
    from std_msgs.msg import String
    log = node.get_logger()
    log.info(f"no scenario_file: waiting for the scenario on {contract.TOPIC_SCENARIO} (latched, from "
             "sensor_simulator or bag play); give scenario_file:=FILE to run on a file")
    t0 = time.monotonic()
    while True:
        if stop_requested():
            raise Stopped()
        ok, msg = wait_for_message(String, node, contract.TOPIC_SCENARIO, qos_profile=contract.LATCHED_QOS,
                                   time_to_wait=1.0)
        if ok:
            break
        if time.monotonic() - t0 > 10.0 and int(time.monotonic() - t0) % 10 == 0:
            log.info(f"still waiting for the scenario on {contract.TOPIC_SCENARIO} ({time.monotonic() - t0:.0f} s)")
    try:
        scn = scenario_mod.loads(msg.data)
    except scenario_mod.ScenarioError as exc:
        raise NodeParameterError(f"the stream's scenario ({contract.TOPIC_SCENARIO}) is not usable: {exc}") from None
    changes = params_mod.scenario_changes(p)
    scn = scn.with_changes(**changes) if changes else scn
    log.info(f"scenario '{scn.name}' from {contract.TOPIC_SCENARIO} (the stream's): {scn.duration / 3600.0:g} h, "
             f"IMU {scn.imu_rate:g} Hz, nav {scn.nav_rate:g} Hz")
    return scn


def first_difference(a: Any, b: Any, where: str = "") -> str | None:
    """The first key path where two scenario mappings differ, with both values; None if equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b), key=str):
            d = first_difference(a.get(key), b.get(key), f"{where}{key}.")
            if d:
                return d
        return None
    if a != b:
        return f"{where.rstrip('.')}: {yaml.safe_dump(a, default_flow_style=True).strip()} here, " \
               f"{yaml.safe_dump(b, default_flow_style=True).strip()} in the stream"
    return None


class ScenarioCheck:
    """The node's scenario must be the stream's (the latched ``/ssins/scenario``): if they differ, the node
    stops with one line naming the first difference (a parameter error, exit 2)."""

    def __init__(self, node: Any, scn: Scenario) -> None:
        from std_msgs.msg import String
        self.node, self.scn = node, scn
        self.checked = False
        self._sub = node.create_subscription(String, contract.TOPIC_SCENARIO, self._on_scenario,
                                             contract.LATCHED_QOS)

    def _on_scenario(self, msg: Any) -> None:
        # the project's YAML check (nesting bounded; the stream's text, parsed once per process)
        try:
            other = checks.load_yaml(msg.data, f"the scenario on {contract.TOPIC_SCENARIO}")
        except checks.InputError:
            other = None
        mine = checks.load_yaml(yaml.safe_dump(self.scn.raw, sort_keys=False), "this node's scenario")
        diff = first_difference(mine, other) if isinstance(other, dict) else "not a scenario mapping"
        self.checked = True
        if diff:
            raise NodeParameterError(f"this node's scenario ('{self.scn.name}', parameter scenario_file) is not the "
                                     f"stream's on {contract.TOPIC_SCENARIO}: {diff}; give both the same scenario, "
                                     "or leave scenario_file empty to take the stream's")


class StreamEnd:
    """The producer's end of stream (``/ssins/flow/end``, latched: the stamp of its last sample).

    ``progress(ns)`` tells how far the node got; ``on_end()`` is called once the node has everything up
    to the end stamp, or ``grace_s`` after the end (or its last progress) when the rest never came.
    """

    def __init__(self, node: Any, on_end: Callable[[int], None], grace_s: float = 2.0) -> None:
        from std_msgs.msg import Header
        self.on_end, self.grace_s = on_end, grace_s
        self.end_ns: int | None = None
        self.position_ns = -1
        self._since = 0.0
        self._done = False
        node.create_subscription(Header, contract.TOPIC_END, self._on_msg, contract.LATCHED_QOS)
        node.create_timer(0.1, self._tick, clock=steady_clock())

    def _on_msg(self, msg: Any) -> None:
        self.end_ns = stamp_ns(msg.stamp)
        self._since = time.monotonic()
        self._tick()

    def progress(self, ns: int) -> None:
        if ns > self.position_ns:
            self.position_ns = ns
            self._since = time.monotonic()
        if self.end_ns is not None and ns >= self.end_ns:
            self._tick()

    def _tick(self) -> None:
        if self._done or self.end_ns is None:
            return
        if self.position_ns >= self.end_ns or time.monotonic() - self._since > self.grace_s:
            self._done = True
            self.on_end(self.end_ns)


@dataclass
class ConsumerIO:
    guard: InputGuard
    acker: FlowAcker
    roster: RunRoster
    waiting: InputWait
    scenario_check: ScenarioCheck


def consumer_io(node: Any, scn: Scenario, inputs: dict[Any, str], acked: list[Any], ack_every: int = 1,
                max_ahead: int = MAX_AHEAD_SAMPLES, frames: dict[str, str] | None = None,
                waits_for: str = "") -> ConsumerIO:
    """Call it after the node's publishers exist.

    ``inputs``: {subscription: contract topic} (the frame_id each must carry: ``frames``, default
    contract.TOPIC_FRAMES, else the node's params.Frames.by_topic); ``acked``: the
    subscriptions whose publishers must be matched before the hello ack.  The :class:`InputGuard`
    has the scenario's sample grid and end, the :class:`RunRoster` is announced and watches the
    inputs' publishers.
    """
    guard = InputGuard(node, dt=1.0 / scn.imu_rate, n_samples=scn.n_samples, max_ahead=max_ahead)
    frames = contract.TOPIC_FRAMES if frames is None else frames
    for sub, topic in inputs.items():
        if topic in frames:
            guard.expect_frame(sub.topic_name, frames[topic])
    acker = FlowAcker(node, inputs=acked, ack_every=ack_every)
    roster = RunRoster(node, params_mod.declare(node, params_mod.RUN_ID),
                       watch=[sub.topic_name for sub in inputs])
    roster.announce()
    waiting = InputWait(node, waits_for or " and ".join(sub.topic_name for sub in inputs))
    return ConsumerIO(guard, acker, roster, waiting, ScenarioCheck(node, scn))
