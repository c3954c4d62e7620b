"""Input checks of the nodes and the recorder (:class:`InputGuard`), and what a node says while it waits
for its input (:class:`InputWait`).  A bad message is dropped, counted by topic and reason, and
reported with a throttled warning; it never stops the node.
"""

from __future__ import annotations

import collections
import time
from typing import TYPE_CHECKING, Any

from .adapters import all_finite, index_of_ns, on_grid, stamp_ns
from .provenance import OwnStream
from .spinner import steady_clock

if TYPE_CHECKING:
    from collections.abc import Callable


class InputGuard:
    """Checks incoming messages; bad ones are dropped with a throttled warning and counted.

    ``check(topic, header, *arrays)`` is False for non-finite values, a frame_id
    other than the one :meth:`expect_frame` registered for the topic, a stamp
    before t = 0, off the sample grid (``dt``) or after the scenario's last
    sample (``n_samples``), a stamp not after the last accepted one on that
    topic (duplicate / out of order), or one more than ``max_ahead`` samples
    after it (a stray future stamp must not make the run's own samples look
    old).  Warnings name the topic and the problem and are throttled per
    (topic, problem) to one every ``throttle_s`` wall seconds.
    """

    def __init__(self, node: Any, dt: float | None = None, n_samples: int | None = None,
                 max_ahead: int | None = None, throttle_s: float = 5.0, verb: str = "dropped message") -> None:
        self._node = node
        self._dt = dt
        self._n = n_samples
        self._max_ahead = max_ahead
        self._throttle = throttle_s
        self._last_warn: dict[tuple[str, str], float] = {}
        self._last_ns: dict[str, int] = {}
        self._frames: dict[str, str] = {}
        self._verb = verb
        self.counts: collections.Counter[tuple[str, str]] = collections.Counter()  # (topic, problem) -> dropped
        self.own_stream = OwnStream()            # whose message is whose (the publisher's sequence)
        # called after a message found foreign (the recorder marks its bag)
        self.on_foreign_message: Callable[[], Any] | None = None

    def set_grid(self, dt: float, n_samples: int | None) -> None:
        """The sample grid and the scenario's end, once known (the recorder learns them from the run)."""
        self._dt, self._n = dt, n_samples

    def expect_frame(self, topic: str, frame_id: str) -> None:
        self._frames[topic] = frame_id

    def header(self, topic: str, header: Any) -> int | None:
        """The frame and stamp checks alone; returns the stamp in ns, or None (dropped)."""
        return self.stamp(topic, stamp_ns(header.stamp), header.frame_id)

    def stamp(self, topic: str, ns: int, frame_id: str) -> int | None:
        """:meth:`header` for a stamp (ns) and frame_id read from the serialized message."""
        frame = self._frames.get(topic)
        if frame is not None and frame_id != frame:
            self.drop(topic, "wrong frame_id", f" ({frame_id[:40]!r}, expected {frame!r})")
            return None
        if ns <= 0:
            self.drop(topic, "stamp not after t = 0")
            return None
        if self._dt is not None:
            if not on_grid(ns, self._dt):
                self.drop(topic, "stamp not on the sample grid", f" ({ns * 1e-9:.9f} s)")
                return None
            if self._n is not None and index_of_ns(ns, self._dt) >= self._n:
                self.drop(topic, "stamp after the scenario's last sample", f" ({ns * 1e-9:.9f} s)")
                return None
        return ns

    def finite(self, topic: str, *arrays: Any) -> bool:
        """Only the NaN/inf check (for nodes that check the stamp order themselves)."""
        return True if all_finite(*arrays) else self.drop(topic, "non-finite value (NaN/inf)")

    def check(self, topic: str, header: Any, *arrays: Any, seq: int | None = None) -> bool:
        return self.check_parts(topic, stamp_ns(header.stamp), header.frame_id, *arrays, seq=seq)

    def own(self, topic: str, seq: int | None, ns: int) -> bool:
        """False (dropped, counted) for a message not from the run's own publisher of ``topic``: its
        publication sequence ``seq`` (rclpy's MessageInfo) breaks the stream's (nodes/provenance.py)."""
        if self.own_stream.own(topic, seq, ns):
            return True
        self.drop(topic, "not from the run's publisher (publication sequence)")
        if self.on_foreign_message is not None:
            self.on_foreign_message()
        return False

    def check_parts(self, topic: str, ns: int, frame_id: str, *arrays: Any, max_index: int | None = None,
                    seq: int | None = None) -> bool:
        """:meth:`check` for a stamp (ns) and frame_id read from the serialized message.

        ``max_index``: the newest sample this message may be about (e.g. the last one published);
        checked before the stamp becomes the topic's last, so a stray future stamp cannot make
        the run's own messages look out of order.  ``seq``: the publication sequence number (whose
        message it is), checked before the order, so that a foreign copy of the next stamp cannot
        make the run's own message look like a duplicate; a message refused for its content before that
        keeps its place in the sequence (provenance.OwnStream.passed_over), so the stream goes on after it."""
        if not all_finite(*arrays):
            self.own_stream.passed_over(topic, seq)
            return self.drop(topic, "non-finite value (NaN/inf)")
        if self.stamp(topic, ns, frame_id) is None:
            self.own_stream.passed_over(topic, seq)
            return False
        # max_index and max_ahead are given only with a grid (dt): every caller that passes them sets dt
        if max_index is not None and index_of_ns(ns, self._dt) > max_index:  # type: ignore[arg-type]
            self.own_stream.passed_over(topic, seq)
            return self.drop(topic, "stamp of a sample not published yet",
                             f" (sample {index_of_ns(ns, self._dt)}, "  # type: ignore[arg-type]
                             f"last published {max_index})")
        if not self.own(topic, seq, ns):
            return False
        last = self._last_ns.get(topic)
        if last is not None and ns <= last:
            return self.drop(topic, "duplicate stamp" if ns == last else "out-of-order stamp",
                             f" ({ns * 1e-9:.6f} s after {last * 1e-9:.6f} s)")
        if last is not None and self._max_ahead is not None and \
                index_of_ns(ns, self._dt) - index_of_ns(last, self._dt) > self._max_ahead:  # type: ignore[arg-type]
            return self.drop(topic, f"stamp jump larger than {self._max_ahead} samples",
                             f" ({ns * 1e-9:.6f} s after {last * 1e-9:.6f} s)")
        self._last_ns[topic] = ns
        return True

    def drop(self, topic: str, problem: str, detail: str = "") -> bool:
        """Count and report a dropped message; returns False."""
        self.counts[(topic, problem)] += 1
        self.warn(topic, f"{self._verb}: {problem}", detail, f" [{self.counts[(topic, problem)]} so far]")
        return False

    def warn(self, topic: str, problem: str, detail: str = "", suffix: str = "") -> None:
        """A warning about input on ``topic``, throttled per (topic, problem)."""
        key = (topic, problem)
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) >= self._throttle:
            self._last_warn[key] = now
            self._node.get_logger().warning(f"{topic}: {problem}{detail}{suffix}")

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def diagnostic_values(self) -> dict[str, int]:
        """{'dropped': total, 'dropped <topic>: <problem>': n, ...}"""
        out = {"dropped": self.total}
        for (topic, problem), n in sorted(self.counts.items()):
            out[f"dropped {topic}: {problem}"] = n
        return out


class InputWait:
    """Says once what a node waits for, and again every ``every_s`` while nothing has come."""

    def __init__(self, node: Any, what: str, every_s: float = 10.0) -> None:
        self.node, self.what, self.every_s = node, what, every_s
        self.t0 = time.monotonic()
        self.arrived = False
        node.get_logger().info(f"waiting for {what}")
        node.create_timer(every_s, self._tick, clock=steady_clock())

    def _tick(self):
        if not self.arrived:
            self.node.get_logger().info(f"still waiting for {self.what} "
                                        f"({time.monotonic() - self.t0:.0f} s)")


