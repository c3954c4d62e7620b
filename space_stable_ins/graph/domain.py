"""Run identity and the choice of a free ROS domain, so that concurrent runs never see each other.

A domain is chosen only when (a) no other process on this machine holds its lock file and (b) a
probe participant on it finds no ROS node.  An explicit domain (option or exported
``ROS_DOMAIN_ID``) is the user's: their own plain nodes are welcome there (listed, not refused);
it is refused only when another ssins run is on it (an announcement on ``/ssins/run``, or a
publisher on one of the graph's own topics), naming it.  The probe waits for discovery to settle:
at least ``probe_s``, then until nothing new was discovered for SETTLE_S, at most
``probe_s`` + MAX_EXTRA_S.  A domain this process holds already (a test fixture's, then the
launcher's) is shared, not probed.
The launcher, the test fixtures and the pytest plugin all use :func:`lease_domain`.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import random
import secrets
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

DOMAIN_RANGE = range(1, 102)        # 0..101 are safe with Fast DDS's default port mapping on Linux
PROBE_NODE = "ssins_domain_probe"
LOCK_DIR = Path(os.environ.get("SSINS_DOMAIN_LOCK_DIR") or Path(tempfile.gettempdir()) / "ssins-domains")


class DomainError(Exception):
    """No usable domain: the message names the domain and what occupies it."""


def scenario_hash(raw: Mapping[str, Any]) -> str:
    """12 hex digits of the scenario mapping (users' units, as stored in bags)."""
    text = yaml.safe_dump(raw, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def new_run_id(raw: Mapping[str, Any]) -> str:
    """A run id: a random token plus the scenario hash."""
    return f"{secrets.token_hex(4)}-{scenario_hash(raw)}"


SETTLE_S = 1.0             # the probe ends when discovery found nothing new for this long ...
MAX_EXTRA_S = 3.5          # ... at most this long after probe_s (Fast DDS re-announces every 3 s)


@dataclass
class ProbeResult:
    """What a probe found on a domain: every node, and what of it belongs to another ssins run."""
    nodes: list[str] = field(default_factory=list)        # '/ns/name' (or '(unnamed node)')
    runs: dict[str, set[str] | list[str]] = field(default_factory=dict)  # run id -> node names on /ssins/run
    graph_publishers: list[str] = field(default_factory=list)    # 'node on topic' for the graph's own topics

    @property
    def ssins(self) -> list[str]:
        """The other ssins runs' nodes seen (empty: only users' own nodes, or nothing)."""
        return sorted({n for names in self.runs.values() for n in names} |
                      {p.split(" on ")[0] for p in self.graph_publishers})

    def __bool__(self) -> bool:
        return bool(self.nodes)


def probe(domain: int, probe_s: float = 1.0) -> ProbeResult:
    """What is on ``domain`` (localhost discovery): :class:`ProbeResult`, after discovery settled.

    Endpoint discovery (every rclpy node publishes /parameter_events) is faster than the node names
    (they come with rmw's ros_discovery_info), so either counts: a node whose name is not known yet
    is reported as '(unnamed node)'.  The latched ``/ssins/run`` announcements name another run.
    """
    import json

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import String

    from ..nodes import contract as t
    from ..nodes.spinner import Spinner
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(domain), signal_handler_options=SignalHandlerOptions.NO)
    found = ProbeResult()
    try:
        node = rclpy.create_node(f"{PROBE_NODE}_{os.getpid()}", context=ctx, enable_rosout=False,
                                 start_parameter_services=False)

        def announced(msg):
            try:
                a = json.loads(msg.data)
                found.runs.setdefault(str(a.get("run_id") or "(no run id)"), set()).add(f"/{a['node']}")
            except (ValueError, KeyError, TypeError, AttributeError):
                found.runs.setdefault("(unreadable announcement)", set()).add("?")
        node.create_subscription(String, t.TOPIC_RUN, announced, t.ROSTER_QOS)
        spinner = Spinner(node)
        try:
            t0 = time.monotonic()
            last, changed = None, t0
            while True:
                spinner.spin_for(0.05)
                now = time.monotonic()
                seen = {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()
                        if not n.startswith(PROBE_NODE)}
                others = [i for i in node.get_publishers_info_by_topic("/parameter_events")
                          if not i.node_name.startswith(PROBE_NODE)]
                topics = {tp for tp, _ in node.get_topic_names_and_types()} - {"/parameter_events", t.TOPIC_RUN}
                if (others or topics) and not seen:
                    seen.add("(unnamed node)")
                state = (frozenset(seen), frozenset(topics), len(others),
                         frozenset((k, frozenset(v)) for k, v in found.runs.items()))
                if state != last:
                    last, changed = state, now
                if now - t0 >= probe_s and (now - changed >= SETTLE_S or now - t0 >= probe_s + MAX_EXTRA_S):
                    break
            found.graph_publishers = sorted(
                f"/{i.node_name} on {tp}" for tp in set(t.PUBLISHERS) & topics
                for i in node.get_publishers_info_by_topic(tp) if not i.node_name.startswith(PROBE_NODE))
            named = {n for n in seen if n != "(unnamed node)"}
            found.nodes = sorted(named or seen)
            found.runs = {k: sorted(v) for k, v in found.runs.items()}
            return found
        finally:
            spinner.shutdown()
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()                   # the DDS participant goes now, not at garbage collection


_HELD: dict[int, list[Any]] = {}      # domain -> [lock file, number of leases] held by this process
_RELEASED: dict[int, float] = {}     # domain -> when this process released it: not chosen again for COOLDOWN_S
COOLDOWN_S = 30.0   # (a participant of the last user may still be leaving the domain)


class DomainLease:
    """A domain held for a run: the lock file stays locked until the last :meth:`release` (or exit)."""

    def __init__(self, domain: int) -> None:
        self.domain = domain
        self.others: list[str] = []            # nodes already on an explicit domain (users' own)
        self._released = False

    def release(self) -> None:
        if self._released:
            return
        self._released = True
        held = _HELD.get(self.domain)
        if held is None:
            return
        held[1] -= 1
        if held[1] == 0:
            del _HELD[self.domain]
            _RELEASED[self.domain] = time.monotonic()
            try:        # other processes take the release time from the lock file (a participant may linger)
                held[0].seek(0)
                held[0].truncate()
                held[0].write(f"released {time.time():.3f}\n")
                held[0].flush()
            except OSError:
                pass
            try:
                fcntl.flock(held[0], fcntl.LOCK_UN)
            finally:
                held[0].close()

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _hold(domain: int, fh: IO[str]) -> DomainLease:
    _HELD[domain] = [fh, 1]
    return DomainLease(domain)


def _lock(domain):
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    fh = open(LOCK_DIR / f"{domain}.lock", "a+")     # noqa: SIM115 -- held (the lock) until the lease ends
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip()
        fh.close()
        return None, holder
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}\n")
    fh.flush()
    return fh, None


def _released_lately(domain):
    """Whether any process released ``domain`` less than COOLDOWN_S ago (its lock file says when)."""
    try:
        text = (LOCK_DIR / f"{domain}.lock").read_text()
    except OSError:
        return False
    if not text.startswith("released "):
        return False
    try:
        return time.time() - float(text.split()[1]) < COOLDOWN_S
    except (IndexError, ValueError):
        return False


def explicit_domain(option: int | str | None = None, environ: Mapping[str, str] | None = None) -> int | None:
    """The domain asked for: the option, else an exported ROS_DOMAIN_ID, else None."""
    environ = os.environ if environ is None else environ
    value = option if option is not None else environ.get("ROS_DOMAIN_ID") or None
    if value is None:
        return None
    try:
        domain = int(value)
    except (TypeError, ValueError):
        raise DomainError(f"ROS_DOMAIN_ID {value!r} is not a number") from None
    if not 0 <= domain <= 232:
        raise DomainError(f"ROS domain id must be in 0..232, got {domain}")
    return domain


def lease_domain(option: int | str | None = None, environ: Mapping[str, str] | None = None, probe_s: float = 1.0,
                 candidates: range = DOMAIN_RANGE, tries: int = 40) -> DomainLease:
    """A :class:`DomainLease` on a free domain: the explicit one (checked), else a random free one."""
    domain = explicit_domain(option, environ)
    if domain in _HELD:
        _HELD[domain][1] += 1
        return DomainLease(domain)
    if domain is not None:
        fh, holder = _lock(domain)
        if fh is None:
            raise DomainError(f"ROS_DOMAIN_ID {domain} is in use by another ssins process on this machine "
                              f"({holder or 'lock held'}); choose another or leave it out to get a free one")
        found = probe(domain, probe_s)
        if found.ssins:
            fh.close()
            runs = ", ".join(sorted(found.runs)) or "publishing on the graph's topics: " + \
                ", ".join(found.graph_publishers)
            raise DomainError(f"ROS_DOMAIN_ID {domain} is in use: nodes {', '.join(found.ssins)} of another ssins "
                              f"run ({runs}) are on it; choose another domain or leave it out to get a free one")
        lease = _hold(domain, fh)
        lease.others = found.nodes           # the user's own nodes: welcome
        return lease
    order = list(candidates)
    random.SystemRandom().shuffle(order)
    recent = {d for d, t in _RELEASED.items() if time.monotonic() - t < COOLDOWN_S}
    for domain in [d for d in order if d not in _HELD and d not in recent and not _released_lately(d)][:tries]:
        fh, _ = _lock(domain)
        if fh is None:
            continue
        if not probe(domain, probe_s):
            return _hold(domain, fh)
        fh.close()
    raise DomainError(f"no free ROS domain among {tries} tried in {candidates.start}..{candidates.stop - 1}")
