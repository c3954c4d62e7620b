"""What every consumer node of the graph sets up the same way: input checks, acks, run identity and
the "waiting for" line (:func:`consumer_io`)."""

from __future__ import annotations

from typing import Any

from ..core.scenario import Scenario
from . import contract
from . import params as params_mod
from .guard import InputGuard, InputWait
from .lockstep import FlowAcker
from .roster import RunRoster

MAX_AHEAD_SAMPLES = 400     # an input stamp further ahead of the last accepted one is refused (InputGuard)


def consumer_io(node: Any, scn: Scenario, inputs: dict[Any, str], acked: list[Any], ack_every: int = 1,
                max_ahead: int = MAX_AHEAD_SAMPLES, waits_for: str = "",
                ) -> tuple[InputGuard, FlowAcker, RunRoster, InputWait]:
    """Call it after the node's publishers exist.

    ``inputs``: {subscription: contract topic} (the frame_id each must carry); ``acked``: the
    subscriptions whose publishers must be matched before the hello ack.  Returns the
    :class:`InputGuard` (the scenario's sample grid and end), the :class:`FlowAcker`, the
    :class:`RunRoster` (announced, watching the inputs' publishers) and the :class:`InputWait`.
    """
    guard = InputGuard(node, dt=1.0 / scn.imu_rate, n_samples=scn.n_samples, max_ahead=max_ahead)
    for sub, topic in inputs.items():
        if topic in contract.TOPIC_FRAMES:
            guard.expect_frame(sub.topic_name, contract.TOPIC_FRAMES[topic])
    acker = FlowAcker(node, inputs=acked, ack_every=ack_every)
    roster = RunRoster(node, params_mod.declare(node, params_mod.RUN_ID),
                       watch=[sub.topic_name for sub in inputs])
    roster.announce()
    waiting = InputWait(node, waits_for or " and ".join(sub.topic_name for sub in inputs))
    return guard, acker, roster, waiting
