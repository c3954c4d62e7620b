"""What bag play decides without ROS (unit-tested without DDS): which topics it plays (rosbag2's
filter), the part of the bag it plays (start offset, duration, until), the play clock, the
read-ahead queue and the end-of-run report of drops and gaps (docs/bag_play.md).

The rules follow ``ros2 bag play`` (Jazzy, rosbag2_transport's ``PlayerImpl``); where they differ,
the docstring says so.
"""

from __future__ import annotations

import re
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

GAP_FACTOR = 1.5            # a stamp interval longer than this many periods is a gap


class TopicFilter:
    """rosbag2's topic selection: a topic is played when it is neither in ``exclude`` nor matches
    ``exclude_regex``, and, if ``topics`` or ``regex`` is given, is in ``topics`` or matches
    ``regex``; with neither, every topic is played.  Regular expressions match the whole name
    (``std::regex_match``; here ``re.fullmatch``).  ValueError names a bad expression."""

    def __init__(self, topics: Iterable[str] = (), regex: str = "", exclude: Iterable[str] = (),
                 exclude_regex: str = "") -> None:
        self.topics = set(topics)
        self.exclude = set(exclude)
        self.regex = _compile(regex, "regex")
        self.exclude_regex = _compile(exclude_regex, "exclude_regex")

    def allows(self, topic: str) -> bool:
        if topic in self.exclude or (self.exclude_regex and self.exclude_regex.fullmatch(topic)):
            return False
        if self.topics or self.regex:
            return topic in self.topics or bool(self.regex and self.regex.fullmatch(topic))
        return True


def _compile(expr: str, what: str) -> re.Pattern | None:
    if not expr:
        return None
    try:
        return re.compile(expr)
    except re.error as exc:
        raise ValueError(f"{what} {expr!r} is not a regular expression: {exc}") from None


@dataclass(frozen=True)
class PlayWindow:
    """The bag time played: ``start_ns <= t <= until_ns`` (``until_ns`` None: to the end).

    As rosbag2: the start is the bag's first message time plus the start offset; the end is the
    later of start + ``playback_duration`` and ``playback_until`` (each when >= 0); a duration of
    exactly 0 with no until plays nothing.
    """

    start_ns: int
    until_ns: int | None

    @classmethod
    def of(cls, bag_start_ns: int, start_offset_s: float = 0.0, duration_s: float = -1.0,
           until_ns: int = -1) -> PlayWindow:
        start = int(bag_start_ns) + round(start_offset_s * 1e9)
        ends = []
        if duration_s >= 0:
            ends.append(start + round(duration_s * 1e9) if duration_s > 0 else -1)
        if until_ns >= 0:
            ends.append(int(until_ns))
        if not ends:
            return cls(start, None)
        return cls(start, max(ends))

    @property
    def empty(self) -> bool:
        return self.until_ns is not None and self.until_ns < self.start_ns

    @property
    def stop_ns(self) -> int | None:
        """The reader's exclusive stop time."""
        return None if self.until_ns is None else self.until_ns + 1


class PlayClock:
    """The play clock (rosbag2's ``TimeControllerClock``): bag time that runs at ``rate`` x the wall
    clock from an anchor and stands still while paused.  ``rate`` 0 (as fast as possible, or the
    lockstep credit window): it is the time of the last message out (:meth:`jump`)."""

    def __init__(self, start_ns: int, rate: float, paused: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate = float(rate)
        self._clock = clock
        self.paused = paused
        self.held = False
        self._bag0 = int(start_ns)
        self._wall0 = clock()

    def now_ns(self) -> int:
        if self.paused or self.held or self.rate == 0:
            return self._bag0
        return self._bag0 + int((self._clock() - self._wall0) * self.rate * 1e9)

    def due(self, t_ns: int) -> float | None:
        """Wall (``clock()``) time at which bag time ``t_ns`` comes: now when not wall-paced, None while paused."""
        if self.paused:
            return None
        if self.rate == 0:
            return self._clock()
        return self._wall0 + (t_ns - self._bag0) * 1e-9 / self.rate

    def jump(self, t_ns: int) -> None:
        self._bag0, self._wall0 = int(t_ns), self._clock()
        self.held = False

    def hold(self, t_ns: int) -> None:
        """Stand at ``t_ns`` (the --delay before a pass) until the next :meth:`jump`."""
        self.jump(t_ns)
        self.held = True

    def pause(self) -> None:
        if not self.paused:
            self.jump(self.now_ns())
            self.paused = True

    def resume(self) -> None:
        if self.paused:
            self.paused = False
            self._wall0 = self._clock()

    def set_rate(self, rate: float) -> bool:
        """A new rate (> 0) from now on; False (unchanged) for a rate <= 0 or when not wall-paced."""
        if not rate > 0 or self.rate == 0:
            return False
        self.jump(self.now_ns())
        self.rate = float(rate)
        return True


EMPTY = object()            # ReadAhead.get: nothing read yet


class ReadAhead:
    """rosbag2's read-ahead queue: a thread reads the messages of ``source()`` into a queue of at most
    ``size``, so that reading the storage never delays a message that is due.  As rosbag2 it refills
    in bursts, once the queue is down to 90 % (fewer hand-overs of Python's GIL between the threads).
    :meth:`get` returns the next item, :data:`EMPTY` when the queue ran empty (counted in ``starved``),
    None at the end; it raises what the reader raised."""

    LOW = 0.9

    def __init__(self, source: Callable[[], Iterable], size: int) -> None:
        self.size = int(size)
        self._burst = max(1, self.size - int(self.size * self.LOW))
        self._items: deque = deque()
        self._source = source
        self._stop = threading.Event()
        self._room = threading.Event()
        self._done = threading.Event()
        self._error: BaseException | None = None
        self.starved = 0
        self._was_empty = False
        self._thread = threading.Thread(target=self._run, name="bag-read-ahead", daemon=True)

    def start(self) -> ReadAhead:
        self._thread.start()
        return self

    def _run(self) -> None:
        it = iter(self._source())
        try:
            chunk = []
            for item in it:
                chunk.append(item)
                if len(chunk) >= self._burst:
                    self._push(chunk)
                    chunk = []
                if self._stop.is_set():
                    break
            self._push(chunk)
        except BaseException as exc:        # noqa: BLE001 - handed to the player's thread
            self._error = exc
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()
            self._done.set()

    def _push(self, chunk: list) -> None:
        while not self._stop.is_set() and len(self._items) + len(chunk) > self.size:
            self._room.clear()
            if len(self._items) + len(chunk) <= self.size:
                break
            self._room.wait(0.05)
        self._items.extend(chunk)

    def filled(self) -> bool:
        """The queue is full or the reader has read everything (rosbag2 waits for this before playing)."""
        return len(self._items) + self._burst > self.size or self._done.is_set()

    def __len__(self) -> int:
        return len(self._items)

    def get(self) -> object:
        try:
            item = self._items.popleft()
        except IndexError:
            if self._done.is_set() and not self._items:
                if self._error is not None:
                    raise self._error from None
                return None
            if not self._was_empty:
                self.starved += 1
                self._was_empty = True
            return EMPTY
        self._was_empty = False
        if len(self._items) + self._burst <= self.size:
            self._room.set()
        return item

    def close(self) -> None:
        self._stop.set()
        self._room.set()
        self._thread.join(timeout=2.0)


@dataclass
class TopicReport:
    """One topic of the play report (first pass; ``played`` counts every pass)."""

    topic: str
    in_bag: int
    played: int = 0
    outside_window: int = 0
    period_s: float | None = None
    gaps: int = 0
    missing: int = 0
    largest_gap_s: float | None = None      # the largest stamp interval, and the stamp it follows
    largest_gap_at_s: float | None = None
    backwards: int = 0


class PlayReport:
    """Drops and gaps per topic: messages not played (filters, flow-control topics, outside the
    window) and, for the played ones, gaps in their stamps against the topic's own period (the
    median stamp interval; an interval longer than GAP_FACTOR periods is a gap of
    round(interval / period) - 1 missing messages).  Stamps are header stamps where the type has
    one, else bag times."""

    def __init__(self, counts: dict[str, int], played: Sequence[str], not_played: dict[str, str]) -> None:
        self.topics = {x: TopicReport(x, counts.get(x, 0)) for x in played}
        self.not_played = {x: (counts.get(x, 0), why) for x, why in not_played.items()}
        self._stamps = {x: array("q") for x in played}
        self.passes = 0
        self.stopped_early = False

    def played(self, topic: str, stamp_ns: int) -> None:
        self.topics[topic].played += 1
        if self.passes == 0:
            self._stamps[topic].append(stamp_ns)

    def pass_done(self) -> None:
        """A whole pass over the window was played: count what it left out."""
        if self.passes == 0:
            for x, r in self.topics.items():
                r.outside_window = max(0, r.in_bag - len(self._stamps[x]))
        self.passes += 1

    def analyse(self) -> dict[str, TopicReport]:
        for x, r in self.topics.items():
            s = np.frombuffer(self._stamps[x], dtype=np.int64) if len(self._stamps[x]) else np.zeros(0, np.int64)
            if s.size < 2:
                continue
            d = np.diff(s)
            i = int(np.argmax(d))
            r.largest_gap_s, r.largest_gap_at_s = float(d[i]) * 1e-9, float(s[i]) * 1e-9
            r.backwards = int(np.count_nonzero(d < 0))
            pos = d[d > 0]
            if pos.size < 2:                    # one interval: no period to measure it against
                continue
            period = float(np.median(pos))
            r.period_s = period * 1e-9
            big = d > GAP_FACTOR * period
            r.gaps = int(np.count_nonzero(big))
            r.missing = int(np.sum(np.rint(d[big] / period) - 1)) if r.gaps else 0
        return self.topics

    def lines(self) -> list[str]:
        """The report as text lines (a header, one line per topic, then what was not played)."""
        self.analyse()
        width = max([len(x) for x in self.topics] + [len(x) for x in self.not_played] + [5])
        head = (f"play report ({self.passes} whole pass{'es' if self.passes != 1 else ''}"
                + (", stopped before the end" if self.stopped_early else "") + "):")
        out = [head, f"  {'topic':<{width}}  {'in bag':>8}  {'played':>8}  {'outside':>8}  {'period':>10}  "
               f"{'gaps':>5}  {'missing':>8}  largest interval"]
        for x, r in self.topics.items():
            period = f"{r.period_s:.6g} s" if r.period_s is not None else "-"
            outside = str(r.outside_window) if self.passes else "-"
            largest = f"{r.largest_gap_s:.6g} s after {r.largest_gap_at_s:.6g} s" if r.largest_gap_s else "-"
            back = f"; {r.backwards} stamps back in time" if r.backwards else ""
            out.append(f"  {x:<{width}}  {r.in_bag:>8}  {r.played:>8}  {outside:>8}  {period:>10}  "
                       f"{r.gaps:>5}  {r.missing:>8}  {largest}{back}")
        for x, (n, why) in sorted(self.not_played.items()):
            out.append(f"  {x:<{width}}  {n:>8}  {'-':>8}  not played: {why}")
        return out

    def values(self) -> dict[str, object]:
        """The report for /diagnostics (key per topic and figure)."""
        self.analyse()
        vals: dict[str, object] = {"passes": self.passes}
        for x, r in self.topics.items():
            vals[f"gaps {x}"] = r.gaps
            vals[f"missing {x}"] = r.missing
            vals[f"outside window {x}"] = r.outside_window
        for x, (n, why) in self.not_played.items():
            vals[f"not played {x}"] = f"{n} ({why})"
        return vals
