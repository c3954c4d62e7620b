"""Run identity on ``/ssins/run`` (:class:`RunRoster`): every node of a run announces itself, and what
publishes on the run's own topics without being part of the run is found and reported.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from typing import Any

from . import contract
from .spinner import steady_clock


class RunRoster:
    """Run identity on ``/ssins/run``: every node of a run announces itself; foreign nodes are found.

    A node announces (latched) ``{"run_id", "node", "pid", "publishes": [topics]}``.
    ``run_id`` is the launcher's token plus the scenario hash; a node started
    alone has ``run_id`` "" and only the publisher-count check applies.
    :meth:`check` (every ``period_s`` on a steady timer) compares, per watched
    topic, the publishers in the ROS graph with what the run's announced nodes
    publish, and looks for announcements of other runs.  An announcement of
    another run is reported at once; a publisher count above the run's must
    persist for ``persist_s`` (endpoint discovery, node names and announcements
    arrive at different times), and endpoints whose node is not known yet are
    not counted.  Each problem is reported once, in ``foreign`` ({description:
    wall time first seen}), and passed to ``on_foreign(description)``.
    """

    def __init__(self, node: Any, run_id: str, watch: Iterable[str] = (),
                 on_foreign: Callable[[str], None] | None = None, period_s: float = 1.0,
                 persist_s: float = 2.0, members: Iterable[str] | None = None) -> None:
        from std_msgs.msg import String
        self.node = node
        self.run_id = run_id
        if members is None:             # the launcher's list (parameter run_members), else none
            from .params import RUN_MEMBERS, declare
            members = declare(node, RUN_MEMBERS) if not node.has_parameter(RUN_MEMBERS.name) else \
                node.get_parameter(RUN_MEMBERS.name).value
        self.members = {m.lstrip("/") for m in members if m}
        self.watch = list(watch)
        self.on_foreign = on_foreign
        self.peers: dict[tuple[str, int], dict[str, Any]] = {}     # (node, pid) -> announcement
        self.foreign: dict[str, float] = {}
        self._suspect: dict[str, float] = {}    # topic -> first seen with too many publishers (monotonic)
        self._reported: set[str] = set()        # topics reported (once each)
        self.persist_s = persist_s
        self._pub = node.create_publisher(String, contract.TOPIC_RUN, contract.ROSTER_QOS)
        self._sub = node.create_subscription(String, contract.TOPIC_RUN, self._on_roster, contract.ROSTER_QOS)
        self._msg = String()
        node.create_timer(period_s, self.check, clock=steady_clock())

    def announce(self) -> None:
        """Publish this node's announcement (after all its publishers exist)."""
        publishes = sorted({p.topic_name for p in self.node.publishers
                            if p.topic_name not in (contract.TOPIC_RUN, "/rosout", "/parameter_events")})
        self._msg.data = json.dumps({"run_id": self.run_id, "node": self.node.get_name(), "pid": os.getpid(),
                                     "publishes": publishes})
        self._pub.publish(self._msg)

    def _on_roster(self, msg):
        try:
            a = json.loads(msg.data)
            key = (str(a["node"]), int(a["pid"]))
            a["publishes"] = list(a.get("publishes") or [])
        except (ValueError, KeyError, TypeError):
            self._report(f"an unreadable announcement on {contract.TOPIC_RUN}: {msg.data[:80]!r}")
            return
        self.peers[key] = a

    def own(self) -> list[dict[str, Any]]:
        return [a for a in self.peers.values() if a.get("run_id") == self.run_id]

    def problems(self) -> list[str]:
        """What looks foreign right now (a list of descriptions)."""
        return list(self._problems().values())

    def _problems(self):
        """{topic: description} of the watched topics with more publishers than the run has (and other
        runs' announcements, reported at once)."""
        out = {}
        if self.run_id:
            for (name, pid), a in sorted(self.peers.items()):
                if a.get("run_id") != self.run_id:
                    self._report(f"node '{name}' (pid {pid}) of another run ({a.get('run_id') or 'no run id'}) "
                                 "on this ROS domain")
        own = self.own()
        own_names = {a["node"] for a in own}
        for topic in self.watch:
            if topic == contract.TOPIC_ACK and not self.run_id:
                continue        # started by hand: every consumer acks, and nothing says who belongs
            infos = [i for i in self.node.get_publishers_info_by_topic(topic)
                     if i.node_name != "_NODE_NAME_UNKNOWN_"]
            expected = self._expected(topic, infos, own)
            if len(infos) > expected:
                names = [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
                odd = {n for n in names if n.rsplit("/", 1)[-1] not in own_names | self.members}
                who = odd or {n for n in names if names.count(n) > 1} or set(names)
                out[topic] = (f"{len(infos)} publishers on {topic} where this run has {expected}: "
                              f"foreign {', '.join(sorted(who))}")
        return out

    def _expected(self, topic, infos, own):
        """How many publishers on ``topic`` the run has: its announced nodes' and the members the launcher
        started that do not announce (users' plain nodes), or one for a node started alone."""
        own_names = {a["node"] for a in own}
        silent = sum(1 for i in infos if i.node_name in self.members and i.node_name not in own_names)
        return sum(a["publishes"].count(topic) for a in own) + silent if self.run_id else 1 + silent

    def crowded(self, topic: str) -> bool:
        """Whether ``topic`` has more publishers right now than the run has (endpoints whose node is not
        known yet included: a message's origin is in doubt until they are)."""
        infos = self.node.get_publishers_info_by_topic(topic)
        return len(infos) > self._expected(topic, infos, self.own())

    def check(self) -> None:
        # a topic stays suspect while it has too many publishers, whatever their count (a foreign node
        # that keeps adding publishers changes the description at every check, not the problem)
        now = time.monotonic()
        problems = self._problems()
        seen = {topic: self._suspect.get(topic, now) for topic in problems}
        for topic, since in seen.items():
            if now - since >= self.persist_s and topic not in self._reported:
                self._reported.add(topic)
                self._report(problems[topic])
        self._suspect = seen

    def _report(self, description):
        if description in self.foreign:
            return
        self.foreign[description] = time.time()
        self.node.get_logger().error(f"foreign data source: {description}")
        if self.on_foreign is not None:
            self.on_foreign(description)

    def diagnostic_values(self) -> dict[str, Any]:
        vals = {"run_id": self.run_id, "foreign_sources": len(self.foreign)}
        for i, d in enumerate(self.foreign):
            vals[f"foreign {i + 1}"] = d
        return vals


