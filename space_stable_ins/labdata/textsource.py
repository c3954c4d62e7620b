"""CSV / TSV / whitespace-separated lab logs, streamed with pyarrow's CSV reader.

pyarrow parses (``pyarrow.csv.open_csv``, serial so that its rows keep their numbers); its
``invalid_row_handler`` reports every row with a wrong number of fields, too few or too many,
with its number and text (pandas' C reader fills a short row with NaN without a word).  pyarrow
has no comment character and no runs-of-blanks delimiter, so the bytes pass through
:class:`_Filter` first, which works on whole lines and never changes their count:

* a comment (``--comment``, to the end of its line) is removed; a line left empty, and any
  empty line, becomes a *marker* line with one field too many, which the row handler skips
  without counting it (ignoring empty lines would renumber the rows: positions would no longer
  be the file's line numbers);
* ``--delimiter whitespace``: runs of blanks become one tab, leading and trailing blanks go.

Blocks without a comment character or an empty line (the usual case) pass unchanged; the
filter also feeds the SHA-256 of the file.  The preamble (``--skip-rows``, comment and empty
lines, the header) is read here with the :mod:`csv` module.
"""

import csv
import hashlib
import io
import os
import re

import numpy as np

from ..core.rawimport import ImportOptionError, split_header_unit

HEAD_BYTES = 1 << 20
BLOCK_BYTES = 4 << 20
DELIMITERS = {",": ",", "tab": "\t", "\t": "\t", ";": ";", "|": "|", "space": " ", " ": " ",
              "whitespace": None}
_CONVERSION = re.compile(r"column #(\d+): Row #(\d+): CSV conversion error to \w+: invalid value '(.*)'", re.S)


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


class _Filter(io.RawIOBase):
    """The file's bytes from ``start`` on, comments and empty lines turned into marker lines (see the
    module docstring); every byte read, from the first, goes into ``hasher``."""

    def __init__(self, path, start, comment, whitespace, marker, hasher, on_bytes=None):
        super().__init__()
        self._f = open(path, "rb")
        self._skip = start
        self._comment = comment.encode() if comment else None
        self._ws = whitespace
        self._marker = marker.encode() + b"\n"
        self._hasher = hasher
        self._on_bytes = on_bytes
        self._carry = b""
        self._out = bytearray()
        self._eof = False
        if self._comment:
            self._comment_re = re.compile(rb"[ \t]*" + re.escape(self._comment) + rb"[^\n]*")
        self.bytes_read = 0

    def readable(self):
        return True

    def close(self):
        self._f.close()
        super().close()

    def _refill(self):
        raw = self._f.read(BLOCK_BYTES)
        self.bytes_read += len(raw)
        self._hasher.update(raw)
        if self._on_bytes is not None:
            self._on_bytes(self.bytes_read)
        if self._skip:
            cut = min(self._skip, len(raw))
            raw, self._skip = raw[cut:], self._skip - cut
        if not raw:
            self._eof = True
            block, self._carry = self._carry, b""
            if block and not block.endswith(b"\n"):
                block += b"\n"
        else:
            data = self._carry + raw
            nl = data.rfind(b"\n")
            if nl < 0:
                self._carry = data
                return
            block, self._carry = data[:nl + 1], data[nl + 1:]
        self._out += self._clean(block)

    def _clean(self, block):
        if self._comment and self._comment in block:
            block = self._comment_re.sub(b"", block)
        if self._ws:
            block = re.sub(rb"[ \t]+", b"\t", block)
            block = re.sub(rb"(?m)^\t|\t(?=\r?$)", b"", block)
        if b"\n\n" in block or b"\n\r\n" in block or block.startswith((b"\n", b"\r\n")):
            block = re.sub(rb"(?m)^\r?\n", self._marker.replace(b"\\", b"\\\\"), block)
        return block

    def readinto(self, buf):
        while not self._out and not self._eof:
            self._refill()
        n = min(len(buf), len(self._out))
        buf[:n] = self._out[:n]
        del self._out[:n]
        return n


class TextSource:
    """A delimited text log: its columns, header units, and its rows in chunks (:meth:`chunks`).

    ``delimiter``: a key of :data:`DELIMITERS` or one character; None: the first of ``,``, tab,
    ``;``, ``|`` found in the first line, else whitespace (reported as detected).  ``header``:
    True, False or None (detected: a first line with a field that is not a number).
    Positions are the file's line numbers (1-based).
    """

    kind = "csv"
    pos_label = "line"

    def __init__(self, path, *, delimiter=None, comment="#", header=None, skip_rows=0):
        self.path = os.fspath(path)
        self.size = os.path.getsize(self.path)
        self.comment = comment or ""
        self.sha256 = None
        self.skip_rows = int(skip_rows)
        with open(self.path, "rb") as f:
            head = f.read(HEAD_BYTES)
        content = self._preamble(head)
        if not content:
            raise ImportOptionError(f"{self.path}: no data lines (after {self.skip_rows} skipped rows, comments "
                                    f"and empty lines)")
        first_no, first_off, first_text = content[0]
        if delimiter is None:
            found = [d for d in (",", "\t", ";", "|") if d in first_text]
            self.delimiter = found[0] if found else None
            self.delimiter_from = "detected"
        else:
            if delimiter not in DELIMITERS and len(delimiter) != 1:
                raise ImportOptionError(f"--delimiter {delimiter!r}: use one character or one of "
                                        f"{', '.join(k for k in DELIMITERS if len(k) > 1)}")
            self.delimiter = DELIMITERS.get(delimiter, delimiter)
            self.delimiter_from = "option"
        fields = self._split(first_text)
        self.header_detected = header is None
        is_header = (not all(_is_number(f) for f in fields)) if header is None else bool(header)
        if is_header:
            self.labels = [f.strip() for f in fields]
            self.header_line = first_no
            if len(content) < 2:
                raise ImportOptionError(f"{self.path}: a header (line {first_no}) but no data line after it")
            self.first_line, self.data_offset = content[1][0], content[1][1]
            self.units = {lab: split_header_unit(lab)[1] for lab in self.labels}
        else:
            self.labels = [str(i + 1) for i in range(len(fields))]
            self.header_line = None
            self.first_line, self.data_offset = first_no, first_off
            self.units = {lab: None for lab in self.labels}
        self.ncols = len(self.labels)
        sep = self.delimiter if self.delimiter is not None else "\t"
        self._sep = sep
        self._marker = sep * self.ncols
        self._pending = []           # (number, is_marker) of rows the handler skipped, in order
        self.comment_lines = 0
        self.bad_rows = []           # positions reported to on_bad_rows, not yet taken

    def _preamble(self, head):
        """The first two content lines (number, byte offset, text) of the file's head."""
        lines = head.split(b"\n")
        if len(head) == HEAD_BYTES:
            lines = lines[:-1]            # the last piece may be a partial line
        out, off = [], 0
        for i, raw in enumerate(lines):
            no = i + 1
            text = raw.rstrip(b"\r").decode("utf-8", errors="replace")
            start, off = off, off + len(raw) + 1
            if no <= self.skip_rows:
                continue
            s = text.strip()
            if not s or (self.comment and s.startswith(self.comment)):
                continue
            if self.comment and self.comment in text:
                text = text[:text.index(self.comment)]
            out.append((no, start, text))
            if len(out) == 2:
                break
        return out

    def _split(self, text):
        if self.delimiter is None:
            return text.split()
        return next(csv.reader([text], delimiter=self.delimiter))

    def describe(self):
        """What was found or assumed about the layout (for the table and the bag's metadata)."""
        d = {"delimiter": {None: "whitespace", "\t": "tab", " ": "space"}.get(self.delimiter, self.delimiter),
             "delimiter_from": self.delimiter_from,
             "header_line": self.header_line, "header_from": "detected" if self.header_detected else "option",
             "first_data_line": self.first_line, "columns": self.ncols, "comment": self.comment or None}
        if self.skip_rows:
            d["skip_rows"] = self.skip_rows
        return d

    def _handler(self, row):
        text = row.text or ""
        marker = text == self._marker or not text.strip()
        self._pending.append((row.number, marker))
        if marker:
            self.comment_lines += 1
        else:
            self.bad_rows.append(row.number + self.first_line - 1)
        return "skip"

    def chunks(self, selected, progress=None):
        """Yield ``(pos, k, values)`` per parsed block: line numbers, data-row numbers (0-based;
        bad rows count, comment and empty lines do not) and the ``selected`` columns (indices)
        as float64 (n, len(selected)); NaN where a field is empty or "nan"."""
        import pyarrow as pa
        import pyarrow.csv as pcsv
        names = [f"c{i}" for i in range(self.ncols)]
        want = [names[i] for i in selected]
        hasher = hashlib.sha256()
        size = max(self.size, 1)

        def on_bytes(b):
            if progress is not None and b < size:       # 1.0 once, at the end (importer)
                progress(b / size)
        stream = _Filter(self.path, self.data_offset, self.comment, self.delimiter is None, self._marker, hasher,
                         on_bytes)
        try:
            reader = pcsv.open_csv(
                stream,
                read_options=pcsv.ReadOptions(column_names=names, use_threads=False, block_size=BLOCK_BYTES),
                parse_options=pcsv.ParseOptions(delimiter=self._sep, invalid_row_handler=self._handler,
                                                ignore_empty_lines=False),
                convert_options=pcsv.ConvertOptions(include_columns=want,
                                                    column_types={c: pa.float64() for c in want}))
            nxt = 1                   # pyarrow's next row number (1: the first data line)
            markers_before = 0        # marker rows before nxt
            while True:
                try:
                    batch = reader.read_next_batch()
                except StopIteration:
                    break
                n = batch.num_rows
                numbers, marks, nxt = self._numbers(nxt, n)
                # data-row number: rows before it, less the marker rows
                k = numbers - 1 - (markers_before + np.searchsorted(marks, numbers))
                markers_before += marks.size
                cols = [batch.column(c).to_numpy(zero_copy_only=False) for c in want]
                values = np.column_stack(cols).astype(np.float64, copy=False) if cols else np.zeros((n, 0))
                yield numbers + self.first_line - 1, k, values
        except pa.ArrowInvalid as exc:
            raise ImportOptionError(self._arrow_message(exc)) from None
        finally:
            stream.close()
        self.sha256 = self._finish_hash(hasher, stream)

    def _finish_hash(self, hasher, stream):
        """Hash what pyarrow left unread (it stops at the last row it needs)."""
        with open(self.path, "rb") as f:
            f.seek(stream.bytes_read)
            for block in iter(lambda: f.read(BLOCK_BYTES), b""):
                hasher.update(block)
        return hasher.hexdigest()

    def take_bad_rows(self):
        """Positions of the rows with a wrong number of fields reported since the last call."""
        out, self.bad_rows = self.bad_rows, []
        return out

    def _numbers(self, start, n):
        """Row numbers of the ``n`` valid rows from ``start`` (skipping the handler's rows), the
        marker rows among the skipped ones, and the next row number."""
        pend = np.array([p[0] for p in self._pending], np.int64)
        end = start + n
        while True:
            k = int(np.searchsorted(pend, end))
            new_end = start + n + k
            if new_end == end:
                break
            end = new_end
        skipped = pend[:k]
        marks = np.array([p[0] for p in self._pending[:k] if p[1]], np.int64)
        del self._pending[:k]
        numbers = np.arange(start, end, dtype=np.int64)
        if skipped.size:
            numbers = numbers[~np.isin(numbers, skipped)]
        return numbers, marks, end

    def _arrow_message(self, exc):
        text = str(exc)
        m = _CONVERSION.search(text)
        if m:
            col, row, value = int(m.group(1)), int(m.group(2)), m.group(3)
            label = self.labels[col] if col < len(self.labels) else f"#{col + 1}"
            return (f"{self.path} line {row + self.first_line - 1}, column {col + 1} ({label!r}): "
                    f"{value!r} is not a number")
        return f"{self.path}: cannot parse as delimited text: {text.splitlines()[0] if text else exc!r}"
