"""Which message is the run's own, per message (rclpy-free): :class:`OwnStream`.

rclpy's ``MessageInfo`` carries ``publication_sequence_number``, which each publisher advances by one
with each of its own messages on a topic.  The run's producer publishes a sample-stamped topic at a
fixed stamp period, so between two of its messages the stamp advances by exactly (sequence
difference) x period; a foreign publisher, even one copying the stream's rate and stamps, has a
sequence of its own and breaks that rule.  The first message of a topic is taken as the run's (a
publisher present before the run fails it at start: the launcher's roster).
"""

from __future__ import annotations


class OwnStream:
    """Per topic: the last own message (sequence, stamp ns) and the stamp period per sequence step."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}
        self._period: dict[str, int] = {}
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
        period = self._period.get(topic)
        if d_seq > 0 and d_ns > 0 and (period is None and d_seq == 1 or period is not None and d_ns == d_seq * period):
            if period is None:
                self._period[topic] = d_ns
            self._last[topic] = (seq, ns)
            return True
        self.foreign[topic] = self.foreign.get(topic, 0) + 1
        span = self.foreign_span.setdefault(topic, [ns, ns])
        span[0], span[1] = min(span[0], ns), max(span[1], ns)
        return False
