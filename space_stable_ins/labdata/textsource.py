"""CSV / TSV / whitespace-separated lab logs, parsed block by block with pyarrow's CSV reader.

The file is cut into blocks of whole lines (``BLOCK_BYTES``); each is parsed by
``pyarrow.csv.read_csv`` (C++), whose ``invalid_row_handler`` reports every row with a wrong
number of fields, too few or too many, with its number and text (pandas' C reader fills a short
row with NaN without a word).  One block is parsed ahead, in a thread, while the caller checks
and writes the current one; no more, on purpose: pyarrow's streaming reader reads its input ahead
of a slower consumer without a bound (a 10-M-row, 128-MB CSV imported into a bag through it:
peak RSS 559 MiB, block by block 401 MiB), so memory would grow with the file.  pyarrow has no
comment character and no runs-of-blanks delimiter, so :func:`_cleaner`'s rewrite is applied to
each block first, never changing its count of lines:

* a comment (``--comment``, to the end of its line) is removed; a line left empty, and any
  empty line, becomes a *marker* line with one field too many, which the row handler skips
  without counting it (ignoring empty lines would renumber the rows: positions would no longer
  be the file's line numbers);
* ``--delimiter whitespace``: runs of blanks become one tab, leading and trailing blanks go.

Blocks without a comment character or an empty line (the usual case) pass unchanged.  The
SHA-256 of the file is computed on the same reads.  The preamble (``--skip-rows``, comment and
empty lines, the header) is read here with the :mod:`csv` module.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import re
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np

from ..core.rawimport import ImportOptionError, split_header_unit

if TYPE_CHECKING:
    from collections.abc import Callable

HEAD_BYTES = 1 << 20
BLOCK_BYTES = 2 << 20          # 1 MiB: 0.79 M rows/s, +21 MiB; 4 MiB: 1.03 M rows/s, +77 MiB (measured)
DELIMITERS = {",": ",", "tab": "\t", "\t": "\t", ";": ";", "|": "|", "space": " ", " ": " ",
              "whitespace": None}
_CONVERSION = re.compile(r"column #(\d+): Row #(\d+): CSV conversion error to \w+: invalid value '(.*)'", re.S)


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def _blocks(path, start, hasher, on_bytes=None):
    """Blocks of whole lines of the file from byte ``start`` on; every byte read goes into ``hasher``,
    in a thread (hashlib releases the GIL), so the hash costs no time next to the parsing."""
    carry = b""
    with open(path, "rb") as f, ThreadPoolExecutor(1) as pool:
        head = f.read(start)
        hashing = pool.submit(hasher.update, head)
        done = len(head)
        while True:
            raw = f.read(BLOCK_BYTES)
            hashing.result()
            hashing = pool.submit(hasher.update, raw)
            done += len(raw)
            if on_bytes is not None:
                on_bytes(done)
            if not raw:
                hashing.result()
                if carry:
                    yield carry if carry.endswith(b"\n") else carry + b"\n"
                return
            data = carry + raw
            nl = data.rfind(b"\n")
            if nl < 0:
                carry = data
                continue
            carry = data[nl + 1:]
            yield data[:nl + 1]


def _cleaner(comment, whitespace, marker):
    """The block rewrite of the module docstring: bytes -> bytes with the same lines."""
    comment = comment.encode() if comment else None
    comment_re = re.compile(rb"[ \t]*" + re.escape(comment) + rb"[^\n]*") if comment else None
    marker_line = marker.encode().replace(b"\\", b"\\\\") + b"\n"

    def clean(block):
        if comment and comment in block:
            block = comment_re.sub(b"", block)
        if whitespace:
            block = re.sub(rb"[ \t]+", b"\t", block)
            block = re.sub(rb"(?m)^\t|\t(?=\r?$)", b"", block)
        if b"\n\n" in block or (b"\r" in block and b"\n\r\n" in block) or block.startswith((b"\n", b"\r\n")):
            block = re.sub(rb"(?m)^\r?\n", marker_line, block)
        return block
    return clean


def _detect_delimiter(line):
    """The first of , ; | in ``line``; else tab if its tab-separated fields hold no blanks; else
    None (runs of blanks)."""
    for d in (",", ";", "|"):
        if d in line:
            return d
    if "\t" in line and not any(" " in f.strip() for f in line.split("\t")):
        return "\t"
    return None


class TextSource:
    """A delimited text log: its columns, header units, and its rows in chunks (:meth:`chunks`).

    ``delimiter``: a key of :data:`DELIMITERS` or one character; None: detected from the first
    line (:func:`_detect_delimiter`, reported as detected).  ``header``:
    True, False or None (detected: a first line with a field that is not a number).
    Positions are the file's line numbers (1-based).
    """

    kind = "csv"
    pos_label = "line"

    def __init__(self, path, *, delimiter: str | None = None, comment: str = "#", header: bool | None = None,
                 skip_rows: int = 0):
        self.path = os.fspath(path)
        self.size = os.path.getsize(self.path)
        self.comment = comment or ""
        self.sha256: str | None = None
        self.skip_rows = int(skip_rows)
        with open(self.path, "rb") as f:
            head = f.read(HEAD_BYTES)
        content = self._preamble(head)
        if not content:
            raise ImportOptionError(f"{self.path}: no data lines (after {self.skip_rows} skipped rows, comments "
                                    f"and empty lines)")
        first_no, first_off, first_text = content[0]
        if delimiter is None:
            self.delimiter = _detect_delimiter(first_text)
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
        self.comment_lines = 0
        self.bad_rows: list[int] = []  # positions reported to on_bad_rows, not yet taken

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

    def describe(self) -> dict:
        """What was found or assumed about the layout (for the table and the bag's metadata)."""
        d = {"delimiter": {None: "whitespace", "\t": "tab", " ": "space"}.get(self.delimiter, self.delimiter),
             "delimiter_from": self.delimiter_from,
             "header_line": self.header_line, "header_from": "detected" if self.header_detected else "option",
             "first_data_line": self.first_line, "columns": self.ncols, "comment": self.comment or None}
        if self.skip_rows:
            d["skip_rows"] = self.skip_rows
        return d

    def chunks(self, selected: list, progress: Callable[[float], None] | None = None) -> Iterator[tuple]:
        """Yield ``(pos, k, values)`` per block: line numbers, data-row numbers (0-based; bad rows
        count, comment and empty lines do not) and the ``selected`` columns (indices) as float64
        (n, len(selected)); NaN where a field is empty or "nan"."""
        import pyarrow as pa
        import pyarrow.csv as pcsv
        names = [f"c{i}" for i in range(self.ncols)]
        want = [names[i] for i in selected]
        hasher = hashlib.sha256()
        size = max(self.size, 1)
        clean = _cleaner(self.comment, self.delimiter is None, self._marker)
        read_opts = pcsv.ReadOptions(column_names=names, use_threads=False, block_size=2 * BLOCK_BYTES)
        conv_opts = pcsv.ConvertOptions(include_columns=want, column_types={c: pa.float64() for c in want})

        def parse(block):
            """(table or None, [(row number in the block, is a marker)] the handler skipped, error)."""
            skipped = []

            def handler(row):
                text = row.text or ""
                skipped.append((row.number, text == self._marker or not text.strip()))
                return "skip"
            parse_opts = pcsv.ParseOptions(delimiter=self._sep, invalid_row_handler=handler,
                                           ignore_empty_lines=False)
            try:
                return pcsv.read_csv(io.BytesIO(clean(block)), read_options=read_opts, parse_options=parse_opts,
                                     convert_options=conv_opts), skipped, None
            except pa.ArrowInvalid as exc:
                return None, skipped, exc

        def on_bytes(b):
            if progress is not None and b < size:       # 1.0 once, at the end (importer)
                progress(b / size)
        line0 = self.first_line      # file line of the block's first line
        k0 = 0                       # data-row number of the block's first data row

        def rows_of(parsed):
            nonlocal line0, k0
            table, skipped, exc = parsed
            if exc is not None:
                raise ImportOptionError(self._arrow_message(exc, line0))
            n_lines = table.num_rows + len(skipped)      # every line is a row or a skipped row
            rows = np.ones(n_lines + 1, bool)          # block row numbers 1..n_lines
            rows[0] = False
            marker = np.zeros(n_lines + 1, bool)
            for number, is_marker in skipped:
                rows[number] = False
                marker[number] = is_marker
                if not is_marker:
                    self.bad_rows.append(line0 + number - 1)
            numbers = np.flatnonzero(rows)
            self.comment_lines += int(marker.sum())
            # data-row number: the data rows (valid and bad, not markers) before it
            is_data = ~marker
            is_data[0] = False
            data_rows = np.cumsum(is_data)              # [r]: data rows among block rows 1..r
            k = k0 + data_rows[numbers] - 1
            k0 += int(data_rows[-1])
            cols = [table.column(c).to_numpy(zero_copy_only=False) for c in want]
            values = np.column_stack(cols).astype(np.float64, copy=False) if cols else np.zeros((numbers.size, 0))
            out = numbers + line0 - 1, k, values
            line0 += n_lines
            return out

        # one block parsed ahead in a thread (pyarrow releases the GIL) while the caller checks and
        # writes the current one: the overlap of pyarrow's streaming reader, with one block of memory
        with ThreadPoolExecutor(1) as pool:
            ahead = None
            for block in _blocks(self.path, self.data_offset, hasher, on_bytes):
                fut = pool.submit(parse, block)
                if ahead is not None:
                    yield rows_of(ahead.result())
                ahead = fut
            if ahead is not None:
                yield rows_of(ahead.result())
        self.sha256 = hasher.hexdigest()

    def take_bad_rows(self) -> list:
        """Positions of the rows with a wrong number of fields reported since the last call."""
        out, self.bad_rows = self.bad_rows, []
        return out

    def _arrow_message(self, exc, line0):
        text = str(exc)
        m = _CONVERSION.search(text)
        if m:
            col, row, value = int(m.group(1)), int(m.group(2)), m.group(3)
            label = self.labels[col] if col < len(self.labels) else f"#{col + 1}"
            return (f"{self.path} line {row + line0 - 1}, column {col + 1} ({label!r}): "
                    f"{value!r} is not a number")
        return f"{self.path}: cannot parse as delimited text: {text.splitlines()[0] if text else exc!r}"
