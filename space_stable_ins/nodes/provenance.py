"""Which message is the run's own, per message (rclpy-free): :class:`OwnStream`.

rclpy's ``MessageInfo`` carries ``publication_sequence_number``, which each publisher advances by one
with each of its own messages on a topic.  The run's message is the next of its publisher's sequence
(whatever its stamp or content: a bad message of the run's own publisher is dropped for what it is, and
the stream goes on); after messages were lost on the way, the sequence may jump ahead, but then the
stamp has moved on by at least one stamp step per lost message.  A foreign publisher, even one copying the stream's rate
and stamps, has a sequence of its own and breaks both (a copy started mid-run has a smaller one).
The first message of a topic is taken as the run's (a publisher present before the run fails it at
start: the launcher's roster).
"""

from __future__ import annotations


class OwnStream:
    """Per topic: the last own message (sequence, newest own stamp ns) and the smallest stamp step between two."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}
        self._step: dict[str, int] = {}
        self.foreign: dict[str, int] = {}           # topic -> messages found not to be the run's own
        self.foreign_span: dict[str, list[int]] = {}    # topic -> [first, last] stamp (ns) of those

    def own(self, topic: str, seq: int | None, ns: int) -> bool:
        """Whether the message with publication sequence ``seq`` and stamp ``ns`` is the run's own (and then
        remember it); None: no sequence number (the middleware gives none): taken."""
        if seq is None:
            return True
        last = self._last.get(topic)
        if last is None:
            self._last[topic] = (seq, ns)
            return True
        d_seq, d_ns = seq - last[0], ns - last[1]
        step = self._step.get(topic)
        if d_seq == 1:                      # the publisher's next message, in order of publication
            if d_ns > 0:
                self._step[topic] = d_ns if step is None else min(step, d_ns)
            self._last[topic] = (seq, max(ns, last[1]))
            return True
        if d_seq > 1 and step is not None and d_ns >= d_seq * step:        # messages lost on the way
            self._last[topic] = (seq, ns)
            return True
        self.foreign[topic] = self.foreign.get(topic, 0) + 1
        span = self.foreign_span.setdefault(topic, [ns, ns])
        span[0], span[1] = min(span[0], ns), max(span[1], ns)
        return False
