"""A small progress line on stderr for long work."""

import sys
import time


class Progress:
    """``Progress("table2 eps_x")(fraction)`` prints at most every ``every`` seconds."""

    def __init__(self, label, every=2.0, stream=None):
        self.label, self.every = label, every
        self.stream = stream or sys.stderr
        self.t0 = self._last = time.perf_counter()

    def __call__(self, fraction):
        now = time.perf_counter()
        if now - self._last >= self.every or fraction >= 1.0:
            self._last = now
            self.stream.write(f"\r{self.label}: {100 * fraction:5.1f} %  ({now - self.t0:5.1f} s)")
            if fraction >= 1.0:
                self.stream.write("\n")
            self.stream.flush()
