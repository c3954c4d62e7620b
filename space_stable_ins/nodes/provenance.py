"""Which message is the run's own, per message (rclpy-free): :class:`OwnStream`.

rclpy's ``MessageInfo`` carries ``publication_sequence_number``, which each publisher advances by one
with each of its own messages on a topic.  The run's message is the next of its publisher's sequence
with a later stamp; after messages were lost on the way, the sequence may jump ahead, but then the
stamp has moved on by at least one stamp step per lost message.  A foreign publisher, even one copying
the stream's rate and stamps, has a sequence of its own and breaks both (a copy started mid-run has a
smaller one).  A copy that publishes faster than the run catches up with the run's numbers, though; so
once a number has come twice on a topic (the proof of a second publisher), a regular stream's next
message must also carry the stamp its number implies (one stamp step per number).  The first message
of a topic is taken as the run's, unless another publisher is on the topic by then (a copy that started
before the recorder's first take, on a loaded machine): :class:`StartHold` then holds the first messages
until both counters show and takes them in stamp order, so the stream that began first (the run's)
anchors the sequence.

Messages refused before this check (their content: NaN, a stamp off the grid) or for their old stamp
keep their place in the sequence (:meth:`OwnStream.passed_over`): a bad message of the run's own
publisher is dropped for what it is, and its stream goes on after it.  Only the next number extends
that chain, so a foreign counter cannot shift the run's own sequence: the run's next message is its
own whatever was passed over.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from typing import Any


class OwnStream:
    """Per topic: the last own message (sequence, stamp ns), the end of the chain of sequence numbers
    passed over since, and the smallest stamp step between two own messages."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}
        self._chain: dict[str, int] = {}
        self._step: dict[str, int] = {}
        self.foreign: dict[str, int] = {}           # topic -> messages found not to be the run's own
        self.foreign_span: dict[str, list[int]] = {}    # topic -> [first, last] stamp (ns) of those
        self.contested: set[str] = set()    # topics on which a number came twice (two publishers)
        self.irregular: set[str] = set()    # topics whose own stamp step varies (a step skipped)

    def passed_over(self, topic: str, seq: int | None) -> None:
        """A message refused for its content before :meth:`own`: if it is the next of the chain after the
        last own message, the chain takes its sequence number."""
        last = self._last.get(topic)
        if seq is not None and last is not None and seq == self._chain.get(topic, last[0]) + 1:
            self._chain[topic] = seq

    def own(self, topic: str, seq: int | None, ns: int) -> bool:
        """Whether the message with publication sequence ``seq`` and stamp ``ns`` is the run's own (and then
        remember it); None: no sequence number (the middleware gives none): taken."""
        if seq is None:
            return True
        last = self._last.get(topic)
        if last is None:
            self._last[topic] = (seq, ns)
            return True
        d_ns = ns - last[1]
        step = self._step.get(topic)
        chain = self._chain.get(topic, last[0])
        if seq <= last[0]:                      # a number already taken: a second publisher, for certain
            self.contested.add(topic)
        elif topic in self.contested and step is not None and topic not in self.irregular:
            if d_ns == (seq - last[0]) * step:  # a regular stream beside another counter: stamp and number
                self._take(topic, seq, ns)      # must move together, else a copy that caught up with the
                return True                     # run's numbers would pass for its next message
        elif d_ns > 0 and seq in (last[0] + 1, chain + 1):    # the next (after messages passed over)
            if seq == last[0] + 1:
                if step is not None and d_ns != step:
                    self.irregular.add(topic)
                self._step[topic] = d_ns if step is None else min(step, d_ns)
            self._take(topic, seq, ns)
            return True
        elif seq - chain > 1 and step is not None and d_ns >= (seq - chain) * step:   # messages lost on the way
            self._take(topic, seq, ns)
            return True
        if topic not in self.contested:         # (beside another counter, its numbers are no place keepers)
            self.passed_over(topic, seq)
        self.foreign[topic] = self.foreign.get(topic, 0) + 1
        span = self.foreign_span.setdefault(topic, [ns, ns])
        span[0], span[1] = min(span[0], ns), max(span[1], ns)
        return False

    def started(self, topic: str) -> bool:
        """Whether the run's stream on ``topic`` has an own message (its anchor) yet."""
        return topic in self._last

    def seed_step(self, topic: str, step_ns: int) -> None:
        """The stamp step of ``topic``'s stream, known before two own messages (:meth:`StartHold.release`)."""
        if step_ns > 0:
            self._step.setdefault(topic, step_ns)

    def _take(self, topic: str, seq: int, ns: int) -> None:
        self._last[topic] = (seq, ns)
        self._chain.pop(topic, None)


class StartHold:
    """The first messages of a topic that had more publishers than the run's at its first message: held
    (neither taken nor written) until the run's stream can be told from the other.

    Due once a sequence number came twice (both counters are in), once the topic has no publisher but the
    run's (see ``due``), or after ``hold_s`` wall seconds.  :meth:`release` gives them in stamp order: a
    copy joined mid-run, so the run's messages come first and anchor :class:`OwnStream`, and the copy's
    numbers are then refused; the stamp step is seeded from the held pairs of consecutive numbers, so
    that the copy is refused even when only one of the run's messages was held.
    """

    def __init__(self, since: float, hold_s: float = 2.0) -> None:
        self.since = since
        self.hold_s = hold_s
        self.items: list[tuple[int, int | None, Any]] = []      # (stamp ns, sequence, the message)
        self._seqs: set[int | None] = set()
        self.two_counters = False

    def add(self, ns: int, seq: int | None, item: Any) -> None:
        self.two_counters = self.two_counters or seq in self._seqs
        self._seqs.add(seq)
        self.items.append((ns, seq, item))

    def due(self, now: float, crowded: bool) -> bool:
        return self.two_counters or not crowded or now - self.since >= self.hold_s

    def release(self) -> tuple[list[Any], int | None]:
        """(the held messages in stamp order, the smallest stamp step between consecutive numbers)."""
        by_seq: dict[int, list[int]] = {}
        for ns, seq, _ in self.items:
            if seq is not None:
                by_seq.setdefault(seq, []).append(ns)
        steps = [b - a for seq, stamps in by_seq.items() for a in stamps for b in by_seq.get(seq + 1, ())
                 if b > a]
        order = sorted(range(len(self.items)), key=lambda i: self.items[i][0])
        return [self.items[i][2] for i in order], min(steps) if steps else None


class HeldStart:
    """A raw subscription's callback ``take(data, info)`` behind a :class:`StartHold`: at the topic's first
    message ``crowded()`` is asked whether the topic has more publishers than the run's; if so, its messages
    are held until the hold is due (a number twice at once; the rest from :meth:`poll`, on a timer), then
    taken in stamp order.  ``own_stream()``: the node's :class:`OwnStream` (its anchor, its seeded step);
    ``stamp(data)``: a message's stamp (ns).  Without a hold, one attribute test per message."""

    def __init__(self, topic: str, take: Callable[[Any, Any], Any], crowded: Callable[[], bool],
                 own_stream: Callable[[], OwnStream], stamp: Callable[[Any], int]) -> None:
        self.topic, self.take, self.crowded, self.own_stream, self.stamp = topic, take, crowded, own_stream, stamp
        self.hold: StartHold | None = None
        self._first = True

    def __call__(self, data: Any, info: Any) -> Any:
        if self.hold is None:
            if not self._first:
                return self.take(data, info)
            self._first = False
            seq = info.get("publication_sequence_number")
            if seq is None or self.own_stream().started(self.topic) or not self.crowded():
                return self.take(data, info)
            self.hold = StartHold(time.monotonic())
        try:
            ns = self.stamp(data)
        except (ValueError, IndexError, struct.error):
            ns = -1                     # refused as unreadable when taken
        self.hold.add(ns, info.get("publication_sequence_number"), (data, info))
        if self.hold.two_counters:
            self.release()
        return None

    def poll(self, force: bool = False) -> None:
        """Release a hold that is due (``force``: at once, e.g. before the node closes)."""
        if self.hold is not None and (force or self.hold.due(time.monotonic(), self.crowded())):
            self.release()

    def release(self) -> None:
        hold, self.hold = self.hold, None
        if hold is None:
            return
        held, step = hold.release()
        if step is not None:
            self.own_stream().seed_step(self.topic, step)
        for data, info in held:
            self.take(data, info)
