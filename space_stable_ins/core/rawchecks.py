"""Checks of imported raw data, streamed chunk by chunk over arrays (no file I/O).

:class:`StreamChecker` takes the rows of a lab record in chunks (position in the file, data-row
number, time, values in SI) and returns the rows to write, applying per class of problem the
action the user chose:

======================  ==============================================  ===================
class                   what                                            actions (default)
======================  ==============================================  ===================
``bad_rows``            rows with the wrong number of fields            **drop**, refuse
``nonfinite``           NaN / inf in the time or a value column        **drop**, fill, refuse
``nonmonotonic``        a stamp not after the previous kept stamp       **refuse**, drop
                        (repeated or going back)
``gap``                 an interval longer than ``gap_factor`` sample   **keep**, fill, refuse
                        periods
``rate``                a window of ``RATE_WINDOW`` intervals whose     **refuse**, keep
                        rate differs from ``--rate`` by more than the
                        tolerance
======================  ==============================================  ===================

Order: bad rows (found by the parser) -> non-finite -> non-monotonic -> fill of non-finite values
-> gaps -> rate.  ``drop`` of a non-finite or bad row leaves a gap where the stamps come from
``--rate`` (the row number still advances), counted as a gap.  ``fill`` interpolates linearly in
time: a non-finite value between its column's finite neighbours (a row whose time is not finite
is dropped: its place in time is unknown); a gap with ``round(dt / period) - 1`` rows evenly
spaced in it.  ``refuse`` stops the output but the checks go on to the end, so the table counts
every class.  The rate of a window is the mean of its intervals shorter than ``gap_factor``
times the shorter of the sample period and the window's median (gaps do not bias it; a clock
quantised to 1 ms at 300 Hz averages out; a log at half the rate still shows as one); the
sample period for the gap check is ``1 / --rate``, else the median interval of the first chunk
(reported as estimated).
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

CLASSES = ("bad_rows", "nonfinite", "nonmonotonic", "gap", "rate")
ACTIONS = {"bad_rows": ("drop", "refuse"), "nonfinite": ("drop", "fill", "refuse"),
           "nonmonotonic": ("refuse", "drop"), "gap": ("keep", "fill", "refuse"), "rate": ("refuse", "keep")}
DEFAULT_ACTIONS = {c: a[0] for c, a in ACTIONS.items()}
TITLES = {"bad_rows": "rows with a wrong number of fields", "nonfinite": "rows with NaN / inf",
          "nonmonotonic": "non-monotonic or repeated stamps", "gap": "gaps", "rate": "rate windows off --rate"}
DEFAULT_GAP_FACTOR = 1.5
DEFAULT_RATE_TOLERANCE = 1e-3
RATE_WINDOW = 1000              # intervals per rate window
FILL_HOLD_MAX = 100_000         # rows held for a finite right neighbour; a longer stretch is dropped


@dataclass
class ClassCount:
    """What one check class found and did."""
    action: str
    count: int = 0
    first: int | None = None    # position (line or row) of the first occurrence
    first_t_s: float | None = None  # its time from the first stamp, s (when known)
    done: int = 0               # rows dropped / values or samples filled
    detail: dict = field(default_factory=dict)

    def note(self, n: int, positions: np.ndarray, t_rel: np.ndarray | None = None) -> None:
        """Count ``n`` more occurrences; ``positions`` (array) of them, first first."""
        if n and self.first is None:
            self.first = int(positions[0])
            if t_rel is not None:
                self.first_t_s = float(t_rel[0])
        self.count += int(n)


@dataclass
class Chunk:
    """Rows out of the checker, ready to write: stamps (ns) and values (SI)."""
    t_ns: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


class StreamChecker:
    """The checks of the module docstring over a stream of chunks (see :meth:`feed`, :meth:`finish`).

    ``columns``: names of the value columns (for the table); ``rate_hz``: the nominal rate
    (``--rate``) or None; stamps from the rate when :meth:`feed` gets no times.  Stamps are
    handled relative to ``start_ns`` (float64 ns keeps 0.1-ns steps over a week) and
    ``start_ns`` is added to the stamps out; ``t_first_ns`` / ``t_last_ns`` are relative.
    """

    def __init__(self, columns: list, actions: dict | None = None, *, rate_hz: float | None = None, start_ns: int = 0,
                 gap_factor: float = DEFAULT_GAP_FACTOR, rate_tolerance: float = DEFAULT_RATE_TOLERANCE,
                 rate_window: int = RATE_WINDOW):
        actions = dict(DEFAULT_ACTIONS, **(actions or {}))
        for c, a in actions.items():
            if c not in ACTIONS:
                raise ValueError(f"unknown check class {c!r}; use one of {', '.join(CLASSES)}")
            if a not in ACTIONS[c]:
                raise ValueError(f"{c}: action {a!r} is not one of {', '.join(ACTIONS[c])}")
        if not gap_factor > 1.0:
            raise ValueError(f"the gap factor must be > 1 sample period, got {gap_factor}")
        if not rate_tolerance > 0:
            raise ValueError(f"the rate tolerance must be > 0, got {rate_tolerance}")
        if rate_hz is not None and not rate_hz > 0:
            raise ValueError(f"the rate must be > 0 Hz, got {rate_hz}")
        self.columns = list(columns)
        self.counts = {c: ClassCount(actions[c]) for c in CLASSES}
        self.rate_hz = rate_hz
        self.start_ns = int(start_ns)
        self.gap_factor = float(gap_factor)
        self.rate_tolerance = float(rate_tolerance)
        self.rate_window = int(rate_window)
        self.period_ns = 1e9 / rate_hz if rate_hz else None
        self.period_estimated = False
        self.rows_in = 0
        self.rows_out = 0
        self.t_first_ns: float | None = None
        self.t_last_ns = None
        self._last_a = None              # last stamp kept by the non-monotonic check
        self._held = None                # rows waiting for a finite right neighbour (fill)
        self._anchor = None              # (t_ns, values) of the last row out of the fill stage
        self._prev = None                # (t_ns, values) of the last row written
        self._win = np.zeros(0)          # rate-window intervals carried to the next chunk
        self._win_pos = np.zeros(0, np.int64)
        self._rate_sum = 0.0
        self._rate_n = 0
        self.rate_range = (np.inf, -np.inf)     # lowest and highest window rate, Hz

    # ------------------------------------------------------------------ state
    @property
    def refused(self) -> bool:
        """Whether a class set to refuse has found something (the output then stops)."""
        return any(c.action == "refuse" and c.count for c in self.counts.values())

    @property
    def measured_rate_hz(self) -> float | None:
        return 1e9 * self._rate_n / self._rate_sum if self._rate_sum > 0 else None

    def _t_rel(self, t_ns):
        return None if self.t_first_ns is None else (np.asarray(t_ns, np.float64) - self.t_first_ns) * 1e-9

    # ------------------------------------------------------------------ input
    def bad_rows(self, positions: np.ndarray | list[int]) -> None:
        """Rows the parser found with a wrong number of fields (dropped there; counted here)."""
        positions = np.asarray(positions, np.int64)
        c = self.counts["bad_rows"]
        c.note(positions.size, positions)
        if c.action == "drop":
            c.done += int(positions.size)

    def feed(self, pos: np.ndarray, values: np.ndarray, t_ns: np.ndarray | None = None,
             k: np.ndarray | None = None) -> Chunk:
        """One chunk: ``pos`` (n,) positions; ``values`` (n, m) SI; ``t_ns`` (n,) float stamps (ns from
        ``start_ns``, non-finite allowed) or None with ``k`` (n,) data-row numbers (stamps k / rate).
        Returns the :class:`Chunk` to write (empty once refused)."""
        pos = np.asarray(pos, np.int64)
        values = np.asarray(values, np.float64).reshape(pos.shape[0], len(self.columns))
        self.rows_in += pos.shape[0]
        if t_ns is None:
            if self.rate_hz is None or k is None:
                raise ValueError("stamps need t_ns, or k with rate_hz")
            t = np.rint(np.asarray(k, np.float64) * (1e9 / self.rate_hz))
        else:
            t = np.rint(np.asarray(t_ns, np.float64))      # whole ns before any comparison
        if self.t_first_ns is None:
            fin = np.flatnonzero(np.isfinite(t))
            self.t_first_ns = float(t[fin[0]]) if fin.size else None
        pos, values, t = self._nonfinite(pos, values, t)
        pos, values, t = self._monotonic(pos, values, t)
        out = self._fill(pos, values, t, final=False)
        return self._gaps_and_rate(*out)

    def finish(self) -> Chunk:
        """The rows still held (fill stage), the last rate window; returns the last :class:`Chunk`."""
        out = self._fill(np.zeros(0, np.int64), np.zeros((0, len(self.columns))), np.zeros(0), final=True)
        chunk = self._gaps_and_rate(*out)
        if self._win.size:
            self._rate_windows(self._win, self._win_pos, final=True)
            self._win = np.zeros(0)
        return chunk

    # ------------------------------------------------------------------ stages
    def _nonfinite(self, pos, values, t):
        c = self.counts["nonfinite"]
        tfin = np.isfinite(t)
        vfin = np.isfinite(values)
        rows_ok = tfin & vfin.all(axis=1)
        if rows_ok.all():
            return pos, values, t
        bad = ~rows_ok
        c.note(int(bad.sum()), pos[bad], self._t_rel(np.where(tfin, t, np.nan)[bad]))
        d = c.detail
        if not tfin.all():
            d["time"] = d.get("time", 0) + int((~tfin).sum())
        for j, name in enumerate(self.columns):
            nj = int((~vfin[:, j]).sum())
            if nj:
                d[name] = d.get(name, 0) + nj
        keep = rows_ok if c.action != "fill" else tfin
        dropped = int((~keep).sum())
        if c.action == "drop":
            c.done += dropped
        elif c.action == "fill" and dropped:
            d["rows dropped (time not finite)"] = d.get("rows dropped (time not finite)", 0) + dropped
        return pos[keep], values[keep], t[keep]

    def _monotonic(self, pos, values, t):
        if t.size == 0:
            return pos, values, t
        last = -np.inf if self._last_a is None else self._last_a
        prev = np.maximum.accumulate(np.concatenate([[last], t[:-1]]))
        keep = t > prev
        self._last_a = float(max(last, t.max()))
        if keep.all():
            return pos, values, t
        bad = ~keep
        c = self.counts["nonmonotonic"]
        c.note(int(bad.sum()), pos[bad], self._t_rel(t[bad]))
        c.detail["repeated"] = c.detail.get("repeated", 0) + int((t[bad] == prev[bad]).sum())
        c.detail["going back"] = c.detail.get("going back", 0) + int((t[bad] < prev[bad]).sum())
        if c.action == "drop":
            c.done += int(bad.sum())
        return pos[keep], values[keep], t[keep]

    def _fill(self, pos, values, t, final):
        """Interpolate non-finite values (action fill); holds rows until a finite right neighbour comes."""
        c = self.counts["nonfinite"]
        if c.action != "fill":
            return pos, values, t
        if self._held is not None:
            hp, hv, ht = self._held
            pos, values, t = np.concatenate([hp, pos]), np.concatenate([hv, values]), np.concatenate([ht, t])
            self._held = None
        n = pos.shape[0]
        if n == 0:
            return pos, values, t
        fin = np.isfinite(values)
        if fin.all():
            self._anchor = (t[-1], values[-1].copy())
            return pos, values, t
        # rows after the last finite value of any column wait for the next chunk
        last_fin = np.array([np.flatnonzero(fin[:, j])[-1] if fin[:, j].any() else -1
                             for j in range(values.shape[1])])
        trailing = last_fin < n - 1
        hold_from = int(np.min(np.where(trailing, last_fin + 1, n)))
        unfillable = np.zeros(n, bool)
        cut = not final and n - hold_from > FILL_HOLD_MAX
        if final or cut:
            # the end of the record, or a stretch too long to interpolate across: not filled
            unfillable[hold_from:] = True
        elif hold_from < n:
            self._held = (pos[hold_from:], values[hold_from:], t[hold_from:])
            pos, values, t, fin = pos[:hold_from], values[:hold_from], t[:hold_from], fin[:hold_from]
            unfillable = unfillable[:hold_from]
        values = values.copy()
        for j in range(values.shape[1]):
            miss = ~fin[:, j]
            if not miss.any():
                continue
            xp, fp = t[fin[:, j]], values[fin[:, j], j]
            if self._anchor is not None:
                xp, fp = np.concatenate([[self._anchor[0]], xp]), np.concatenate([[self._anchor[1][j]], fp])
            # no finite neighbour on one side (start or end of the record): the row cannot be filled
            no_left = t < xp[0] if xp.size else np.ones(t.shape[0], bool)
            no_right = t > xp[-1] if xp.size else np.ones(t.shape[0], bool)
            unfillable |= miss & (no_left | no_right)
            ok = miss & ~unfillable
            if xp.size and ok.any():
                values[ok, j] = np.interp(t[ok], xp, fp)
        c.done += int((~fin & ~unfillable[:, None]).sum())
        nu = int(unfillable.sum())
        if nu:
            c.detail["rows dropped (no finite neighbour)"] = c.detail.get("rows dropped (no finite neighbour)", 0) + nu
            keep = ~unfillable
            pos, values, t = pos[keep], values[keep], t[keep]
        if cut:
            self._anchor = None          # nothing is interpolated across the dropped stretch
        elif t.size:
            self._anchor = (t[-1], values[-1].copy())
        return pos, values, t

    def _gaps_and_rate(self, pos, values, t):
        empty = Chunk(np.zeros(0, np.int64), np.zeros((0, len(self.columns))))
        if t.size == 0:
            return empty
        if self.period_ns is None:
            if t.size < 3:
                raise ValueError("fewer than 3 rows to estimate the sample period from; give --rate")
            self.period_ns = float(np.median(np.diff(t)))
            self.period_estimated = True
        if self._prev is None:
            tt, ipos = t, pos[1:]                 # ipos: position of the row after each interval
        else:
            tt, ipos = np.concatenate([[self._prev[0]], t]), pos
        dt = np.diff(tt)
        gap = dt > self.gap_factor * self.period_ns
        c = self.counts["gap"]
        if gap.any():
            gi = np.flatnonzero(gap)
            missing = np.maximum(np.rint(dt[gi] / self.period_ns).astype(np.int64) - 1, 0)
            c.note(gi.size, ipos[gi], self._t_rel(tt[gi + 1]))
            c.detail["missing samples"] = c.detail.get("missing samples", 0) + int(missing.sum())
            c.detail["longest s"] = max(c.detail.get("longest s", 0.0), float(dt[gi].max()) * 1e-9)
            if c.action == "fill" and missing.sum():
                t, values = self._insert(tt, values, gi, missing)
                c.done += int(missing.sum())
        self._rate_windows(dt, ipos)
        self._prev = (t[-1], values[-1].copy())
        self.t_last_ns = float(t[-1])
        if self.refused:
            return empty
        self.rows_out += int(t.shape[0])
        return Chunk(t.astype(np.int64) + self.start_ns, values)

    def _insert(self, tt, values, gi, missing):
        """Stamps and values with ``missing[i]`` rows linearly interpolated in interval ``gi[i]``
        (``tt``: the chunk's stamps, after the last written one when there is one)."""
        has_prev = tt.shape[0] > values.shape[0]
        vv = np.concatenate([self._prev[1][None, :], values]) if has_prev else values
        reps = np.ones(tt.shape[0], np.int64)
        reps[gi] += missing                      # interval gi lies between rows gi and gi + 1
        base = np.repeat(np.arange(tt.shape[0]), reps)
        frac = np.arange(base.shape[0]) - np.repeat(np.cumsum(reps) - reps, reps)
        frac = frac / reps[base]
        nxt = np.minimum(base + 1, tt.shape[0] - 1)
        t_new = tt[base] + frac * (tt[nxt] - tt[base])
        v_new = vv[base] + frac[:, None] * (vv[nxt] - vv[base])
        if has_prev:
            t_new, v_new = t_new[1:], v_new[1:]
        return np.rint(t_new), v_new

    def _rate_windows(self, dt, ipos, final=False):
        """Rates of the full windows of ``rate_window`` intervals (and, at the end, of the rest)."""
        d = np.concatenate([self._win, dt])
        p = np.concatenate([self._win_pos, ipos])
        w = self.rate_window
        if final:
            blocks, bpos = d[None, :], p[None, :]
        else:
            nfull = d.size // w
            blocks, bpos = d[:nfull * w].reshape(nfull, w), p[:nfull * w].reshape(nfull, w)
            self._win, self._win_pos = d[nfull * w:], p[nfull * w:]
        if blocks.size == 0:
            return
        # intervals that are not gaps: shorter than gap_factor x the nominal period or the window's
        # median, whichever is shorter; if none is (a rate far off --rate), then the median alone
        med = np.median(blocks, axis=1, keepdims=True)
        ok = (blocks > 0) & (blocks < self.gap_factor * np.minimum(med, self.period_ns))
        none = ~ok.any(axis=1)
        if none.any():
            ok[none] = (blocks[none] > 0) & (blocks[none] < self.gap_factor * med[none])
        sums = np.where(ok, blocks, 0.0).sum(axis=1)
        cnt = ok.sum(axis=1)
        self._rate_sum += float(sums.sum())
        self._rate_n += int(cnt.sum())
        good = sums > 0
        if not good.any():
            return
        rates = 1e9 * cnt[good] / sums[good]
        self.rate_range = (min(self.rate_range[0], float(rates.min())), max(self.rate_range[1], float(rates.max())))
        if self.rate_hz is None:
            return
        rel = np.abs(rates / self.rate_hz - 1.0)
        off = rel > self.rate_tolerance
        if off.any():
            c = self.counts["rate"]
            c.note(int(off.sum()), bpos[good][off, 0])


def _n(n, word):
    return f"{n} {word}" + ("" if n == 1 else "s")


def _done(name, c, stamps_from_rate, checker):
    """The table's last column: what was done for class ``name``."""
    d = c.detail
    if name == "rate":
        lo, hi = checker.rate_range
        seen = f"window rates {lo:.8g} .. {hi:.8g} Hz" if lo <= hi else "no full window"
        if stamps_from_rate:
            return "stamps from --rate: not checked"
        if checker.rate_hz is None:
            return f"not checked (no --rate); {seen}"
        return ("REFUSED; " if c.action == "refuse" and c.count else "") + seen
    if not c.count:
        return "-"
    if c.action == "refuse":
        return "REFUSED"
    cols = ", ".join(f"{k} {v}" for k, v in d.items() if k in checker.columns or k == "time")
    if name == "bad_rows":
        return f"{_n(c.done, 'row')} dropped"
    if name == "nonfinite":
        extra = "".join(f"; {v} {k}" for k, v in d.items() if k.startswith("rows dropped"))
        what = f"{_n(c.done, 'row')} dropped" if c.action == "drop" else f"{_n(c.done, 'value')} interpolated"
        return what + (f" ({cols})" if cols else "") + extra
    if name == "nonmonotonic":
        return f"{_n(c.done, 'row')} dropped ({d.get('repeated', 0)} repeated, {d.get('going back', 0)} going back)"
    if name == "gap":
        what = "interpolated" if c.action == "fill" else "missing, left as gaps"
        n = c.done if c.action == "fill" else d.get("missing samples", 0)
        return f"{_n(n, 'sample')} {what} (longest {d.get('longest s', 0.0):.4g} s)"
    return str(c.done)


def format_table(checker: StreamChecker, position: Callable[[ClassCount], str],
                 stamps_from_rate: bool = False) -> list[str]:
    """The check table (lines): class, count, first position, action, what was done.

    ``position(ClassCount)`` formats a first position (the caller knows lines from rows)."""
    rows = [("check", "count", "first", "action", "done")]
    for name, c in checker.counts.items():
        title = TITLES[name]
        if name == "gap":
            title = f"gaps > {checker.gap_factor:g} sample periods"
        if name == "rate":
            title = f"rate windows off --rate by > {checker.rate_tolerance:g}"
        action = c.action if not (name == "rate" and (checker.rate_hz is None or stamps_from_rate)) else "-"
        rows.append((title, str(c.count), position(c), action, _done(name, c, stamps_from_rate, checker)))
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    return [f"{r[0]:<{w[0]}}  {r[1]:>{w[1]}}  {r[2]:<{w[2]}}  {r[3]:<{w[3]}}  {r[4]}" for r in rows]
