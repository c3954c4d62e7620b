"""Flow control of the node graph as plain classes (no rclpy): the lockstep credit window,
realtime pacing and its jitter statistics, the sample queues the simulator waits on, and the
consumer-side count of samples missed in realtime.  Unit-tested without DDS (test_flow.py).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

PACINGS = ("lockstep", "realtime")

# reasons a sample cannot be published yet (lockstep)
WINDOW, COMMAND, REPLAY = "window", "command", "replay"

NOTHING_HEARD, HELLO = -2, -1       # ack states before the first sample (hello = an ack with stamp 0)


class CreditWindow:
    """Lockstep: sample k goes out only when every consumer has acked sample k - ``window``.

    ``ack(name, index, published)`` takes an ack (sample index ``index``, -1 for
    hello) from consumer ``name`` while ``published`` samples are out; it returns
    None, or why the ack is refused (an unknown node, or an index ahead of the
    published samples: such an ack cannot be the run's own and must not move
    the window).
    """

    def __init__(self, consumers: Iterable[str], window: int) -> None:
        self.window = int(window)
        self.acked = {name: NOTHING_HEARD for name in consumers}
        self.unknown_acks = 0
        self.refused_acks = 0

    def ack(self, name: str, index: int, published: int) -> str | None:
        if name not in self.acked:
            self.unknown_acks += 1
            return f"ack from '{name}', not a consumer of this run"
        if index > published - 1:
            self.refused_acks += 1
            return f"ack from '{name}' ahead of the published samples"
        if index > self.acked[name]:
            self.acked[name] = index
        return None

    def allows(self, k: int) -> bool:
        lim = k - self.window
        return lim < 0 or min(self.acked.values(), default=lim) >= lim

    def laggers(self, k: int) -> list[str]:
        """Consumers holding sample k back."""
        lim = k - self.window
        return [name for name, v in self.acked.items() if v < lim]

    def not_acked(self, index: int) -> list[str]:
        """Consumers whose last ack is before sample ``index``."""
        return [name for name, v in self.acked.items() if v < index]

    def silent(self) -> list[str]:
        """Consumers that have not said hello yet."""
        return [name for name, v in self.acked.items() if v < HELLO]

    def start(self) -> None:
        for name in self.acked:
            self.acked[name] = max(self.acked[name], HELLO)


class SampleQueue:
    """Per-sample inputs of the simulator (gimbal commands, replayed drift), by sample index.

    ``put(j, value, next_k)`` keeps ``value`` for sample j while it can still be
    used (j >= next_k - ``lag``; ``keep=False``: only the latest); ``blocks(k)`` is True while sample k must wait
    for the value of sample k - ``lag`` (nothing later arrived yet); ``take(k)``
    returns it, or None when it never came (counted in ``missing``);
    ``latest`` is the newest value (realtime: use what has arrived).
    """

    def __init__(self, lag: int = 0, keep: bool = True) -> None:
        self.lag = int(lag)
        self.keep = keep
        self.values: dict[int, Any] = {}
        self.newest = -1
        self.latest: Any = None
        self.missing = 0
        self.received = 0

    def put(self, j: int, value: Any, next_k: int) -> None:
        self.received += 1
        if self.keep and j >= next_k - self.lag:
            self.values[j] = value
        if j > self.newest:
            self.newest, self.latest = j, value

    def blocks(self, k: int) -> bool:
        j = k - self.lag
        return j >= 0 and j not in self.values and self.newest <= j

    def take(self, k: int) -> Any:
        j = k - self.lag
        value = self.values.pop(j, None)
        if value is None and j >= 0:
            self.missing += 1
        for old in [i for i in self.values if i < j]:
            del self.values[old]
        return value


class LatenessStats:
    """Publish lateness against the realtime schedule: share within ``tolerance_s``, worst, misses.

    A deadline miss is a sample that went out after the next one was due.
    """

    def __init__(self, tolerance_s: float = 1e-3, period_s: float | None = None) -> None:
        self.tolerance_s = tolerance_s
        self.period_s = period_s
        self.n = self.within = self.misses = 0
        self.worst_s = 0.0
        self.sum_s = 0.0

    def add(self, lateness_s: float) -> None:
        self.n += 1
        self.sum_s += lateness_s
        if lateness_s <= self.tolerance_s:
            self.within += 1
        if lateness_s > self.worst_s:
            self.worst_s = lateness_s
        if self.period_s is not None and lateness_s > self.period_s:
            self.misses += 1

    @property
    def share_within(self) -> float:
        return self.within / self.n if self.n else 1.0

    def values(self, prefix: str = "lateness") -> dict[str, float]:
        return {f"{prefix}_samples": self.n, f"{prefix}_within_{self.tolerance_s * 1e3:g}ms": self.within,
                f"{prefix}_share_within_{self.tolerance_s * 1e3:g}ms": self.share_within,
                f"{prefix}_worst_ms": 1e3 * self.worst_s,
                f"{prefix}_mean_ms": 1e3 * self.sum_s / self.n if self.n else 0.0,
                "deadline_misses": self.misses}


class RealtimePacer:
    """Realtime pacing: sample k is due at wall time t0 + k dt / ``real_time_factor``.

    ``sleep_until_due(k, wait)`` calls ``wait(seconds)`` (the node's executor,
    so callbacks run meanwhile) until ``quiet_s`` before the due time (a callback
    started later could make the sample late), sleeps until ``spin_s`` before it
    and busy-waits the rest: Python's sleep overshoots by 0.1-1 ms, the busy tail
    keeps the publish within tens of microseconds of the schedule.  Nothing
    here waits for consumers.  ``published(k)`` records the lateness.
    """

    def __init__(self, dt: float, real_time_factor: float = 1.0, spin_s: float = 5e-4, quiet_s: float = 2e-3,
                 clock: Callable[[], float] = time.monotonic, tolerance_s: float = 1e-3,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not real_time_factor > 0 or not math.isfinite(real_time_factor):
            raise ValueError(f"real_time_factor must be a finite number > 0, got {real_time_factor!r}")
        self.period = dt / real_time_factor
        self.spin_s, self.quiet_s = spin_s, max(quiet_s, spin_s)
        self.clock, self.sleep = clock, sleep
        self.t0: float | None = None
        self.stats = LatenessStats(tolerance_s, self.period)

    def start(self, t0: float | None = None) -> None:
        self.t0 = self.clock() if t0 is None else t0

    def due(self, k: int) -> float:
        return self.t0 + k * self.period  # type: ignore[operator]  # t0 is set: due() comes after start()

    def sleep_until_due(self, k: int, wait: Callable[[float], Any]) -> None:
        self.sleep_until(self.due(k), wait)

    def sleep_until(self, due: float, wait: Callable[[float], Any]) -> None:
        """Wait (``wait(seconds)``, then a short busy tail) until wall time ``due``."""
        while True:
            left = due - self.clock()
            if left <= self.quiet_s:
                break
            wait(left - self.quiet_s)
        left = due - self.clock()
        if left > self.spin_s:
            self.sleep(left - self.spin_s)
        while self.clock() < due:
            pass

    def published(self, k: int, t: float | None = None) -> float:
        lateness = (self.clock() if t is None else t) - self.due(k)
        self.stats.add(max(lateness, 0.0))
        return lateness


class StampGaps:
    """Consumer side in realtime: samples missed, counted from the stamps (a gap of n indices = n missed)."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.missed = 0
        self.gaps = 0

    def see(self, k: int) -> int:
        """Index k arrived; returns how many samples were missed just before it."""
        gap = 0 if self.last is None else max(0, k - self.last - 1)
        if gap:
            self.missed += gap
            self.gaps += 1
        if self.last is None or k > self.last:
            self.last = k
        return gap
