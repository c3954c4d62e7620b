"""Before a producer's first message: wait until its subscribers matched (messages published before a
subscriber matched are lost to it), with a timeout and one line naming what is missing.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from .lockstep import CreditGate
from .process import NodeRuntimeError

WARN_S = 3.0                # waiting this long: say which subscribers are missing (the error comes at the timeout)


class SubscriberWait:
    """Until every publisher of ``pubs`` has ``min_per_topic`` matched subscriptions, every node of
    ``names`` (``name`` or ``/ns/name``) a subscription on one of their topics, and every subscription
    seen in the graph is matched (then CreditGate.START_SETTLE_S more; one still unmatched
    CreditGate.MATCH_SETTLE_S later, e.g. of an incompatible QoS, is named in a warning).  After
    ``timeout_s``: NodeRuntimeError, what is missing then ``hint``.  ``check()`` runs at every step."""

    def __init__(self, node: Any, spin: Any, pubs: Sequence[Any], min_per_topic: int, names: Sequence[str],
                 timeout_s: float, check: Callable[[], None], hint: str = "") -> None:
        self.node, self.spin, self.pubs = node, spin, list(pubs)
        self.min, self.names = int(min_per_topic), list(names)
        self.timeout_s, self.check, self.hint = timeout_s, check, hint

    def describe(self) -> str:
        want = []
        if self.min:
            want.append(f"{self.min} matched subscriber{'s' if self.min != 1 else ''} on each of "
                        f"{[p.topic_name for p in self.pubs]}")
        if self.names:
            want.append(f"the nodes {self.names}")
        return " and ".join(want)

    def wait(self) -> float:
        """Wait; returns the seconds waited."""
        log = self.node.get_logger()
        log.info(f"waiting for {self.describe()} (at most {self.timeout_s:g} s)")
        t0 = time.monotonic()
        settled_at = ready_at = said = None
        while True:
            self.check()
            now = time.monotonic()
            lacking = [p.topic_name for p in self.pubs if p.get_subscription_count() < self.min]
            absent = self.absent_nodes()
            unmatched = [p.topic_name for p in self.pubs
                         if p.get_subscription_count() < self.node.count_subscribers(p.topic_name)]
            if lacking or absent:
                settled_at = ready_at = None
            else:
                ready_at = ready_at or now
                if unmatched and now - ready_at > CreditGate.MATCH_SETTLE_S:
                    log.warning(f"starting with unmatched subscriptions on {unmatched} (incompatible QoS?)")
                    break
                if unmatched:
                    settled_at = None
                else:
                    settled_at = settled_at or now
                    if now - settled_at >= CreditGate.START_SETTLE_S:
                        break
            if now - t0 > self.timeout_s:
                raise NodeRuntimeError(f"{self.missing(lacking, absent)} within {self.timeout_s:g} s"
                                       + (f": {self.hint}" if self.hint else ""))
            if now - t0 > WARN_S and (lacking or absent) and (lacking, absent) != said:
                said = (lacking, absent)
                log.warning(f"still waiting after {now - t0:.0f} s: {self.missing(lacking, absent)}")
            self.spin.wait(0.05)
        waited = time.monotonic() - t0
        log.info(f"subscribers matched after {waited:.2f} s: starting")
        return waited

    def absent_nodes(self) -> list[str]:
        seen: set[str] = set()
        for pub in self.pubs:
            for info in self.node.get_subscriptions_info_by_topic(pub.topic_name):
                ns = info.node_namespace.rstrip("/")
                seen.update((info.node_name, f"{ns}/{info.node_name}"))
        return [n for n in self.names if n not in seen]

    def missing(self, lacking: Sequence[str], absent: Sequence[str]) -> str:
        parts = []
        if lacking:
            parts.append(f"nobody subscribed to {', '.join(lacking)}" if self.min == 1 else
                         f"fewer than {self.min} subscribers on {', '.join(lacking)}")
        if absent:
            parts.append(f"no subscription of {', '.join(absent)} on the played topics")
        return "; ".join(parts)
