""".npy / .npz arrays and HDF5 datasets, read in slices of rows (bounded memory).

Layouts (``--dataset`` names the array, the npz member or the HDF5 dataset or group):

* a 2-D array: columns 1..N (an HDF5 dataset may name them in an attribute ``columns`` or
  ``names``, and give their units in ``units``);
* a structured array / HDF5 compound dataset: its fields;
* a 1-D array: one column;
* a set of equal-length 1-D arrays: the members of an npz (no ``--dataset``) or the datasets of
  an HDF5 group (default: the root), one column each, with an HDF5 attribute ``units`` (or
  ``unit``) per dataset.

.npy files and npz members (stored or deflated) are read as streams through their header
(``numpy.lib.format``), so memory stays bounded; a Fortran-ordered member is loaded whole
(said in the table).  HDF5 is h5py slicing.  Positions are 0-based row indices.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from ..core.rawimport import ImportOptionError

if TYPE_CHECKING:
    from collections.abc import Callable

CHUNK_ROWS = 1 << 18


def file_sha256(path: str | os.PathLike[str]) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _text(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return _text(v.item())
    return str(v)


def _columns_of(shape, dtype, name, what):
    """Column labels and a function (array rows, label) -> column, for one array's layout."""
    if dtype.names:
        bad = [f for f in dtype.names if dtype[f].kind not in "biuf" or dtype[f].shape]
        labels = [f for f in dtype.names if f not in bad]
        return labels, (lambda a, lab: a[lab])
    if dtype.kind not in "biuf":
        raise ImportOptionError(f"{what}: dtype {dtype} is not numeric")
    if len(shape) == 1:
        return [name], (lambda a, lab: a)
    if len(shape) == 2:
        labels = [str(i + 1) for i in range(shape[1])]
        return labels, (lambda a, lab: a[:, labels.index(lab)])
    raise ImportOptionError(f"{what}: a {len(shape)}-D array; need rows x columns (2-D) or 1-D columns")


class _NpyStream:
    """One .npy array read sequentially from a binary stream (a file or an npz member)."""

    def __init__(self, f, what):
        fmt = np.lib.format
        try:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:
                raise ImportOptionError(f"{what}: .npy format version {version} is not supported")
        except ValueError as exc:
            raise ImportOptionError(f"{what}: not a .npy array: {exc}") from None
        if dtype.hasobject:
            raise ImportOptionError(f"{what}: an object array; need numbers")
        if len(shape) == 0:
            raise ImportOptionError(f"{what}: a scalar, not a column")
        self.f, self.shape, self.dtype, self.fortran = f, shape, dtype, fortran and len(shape) > 1
        self.n = int(shape[0])
        self.row_items = int(np.prod(shape[1:])) if len(shape) > 1 else 1
        self._whole = None
        self._at = 0

    def rows(self, a: int, b: int) -> np.ndarray:
        """Rows a..b (in order: each call continues where the last one ended)."""
        if self.fortran:            # columns are contiguous: rows cannot be streamed
            if self._whole is None:
                count = int(np.prod(self.shape))
                data = np.frombuffer(self.f.read(count * self.dtype.itemsize), self.dtype, count)
                self._whole = data.reshape(self.shape, order="F")
            return self._whole[a:b]
        if a != self._at:
            raise RuntimeError("rows must be read in order")
        m = b - a
        raw = self.f.read(m * self.row_items * self.dtype.itemsize)
        if len(raw) != m * self.row_items * self.dtype.itemsize:
            raise ImportOptionError(f"the array is truncated: {self.n} rows announced, fewer stored")
        self._at = b
        return np.frombuffer(raw, self.dtype).reshape((m, *self.shape[1:]))


class ArraySource:
    """Columns of a .npy, .npz or HDF5 file (see the module docstring); :meth:`chunks` streams them."""

    pos_label = "index"

    def __init__(self, path, kind: str, dataset: str | None = None):
        self.path = os.fspath(path)
        self.kind = kind
        self.size = os.path.getsize(self.path)
        self.dataset = dataset
        self.sha256: str | None = None
        self.notes: list[str] = []
        self.units: dict[str, str | None] = {}
        self._closers: list[Callable[[], object]] = []
        try:
            {"npy": self._open_npy, "npz": self._open_npz, "hdf5": self._open_hdf5}[kind]()
        except (OSError, zipfile.BadZipFile, KeyError, ValueError) as exc:
            if isinstance(exc, ImportOptionError):
                raise
            self.close()
            raise ImportOptionError(f"{self.path}: cannot read as {kind}: {exc}") from None
        self.units = {lab: self.units.get(lab) for lab in self.labels}
        self.ncols = len(self.labels)

    # --- layouts
    def _single(self, stream, name, what):
        self.labels, get = _columns_of(stream.shape, stream.dtype, name, what)
        self.n = stream.n
        if stream.fortran:
            self.notes.append(f"{what} is Fortran-ordered: loaded whole")

        def read(a, b, want):
            rows = stream.rows(a, b)
            return [np.asarray(get(rows, lab), np.float64) for lab in want]
        self._read = read

    def _open_npy(self):
        if self.dataset:
            raise ImportOptionError("--dataset is for .npz and HDF5 files; a .npy file holds one array")
        f = open(self.path, "rb")     # noqa: SIM115 -- read as the source streams, closed by its closers
        self._closers.append(f.close)
        self._single(_NpyStream(f, self.path), "1", self.path)

    def _open_npz(self):
        zf = zipfile.ZipFile(self.path)
        self._closers.append(zf.close)
        members = [n[:-4] for n in zf.namelist() if n.endswith(".npy")]
        if self.dataset is not None:
            if self.dataset not in members:
                raise ImportOptionError(f"{self.path}: no member {self.dataset!r}; it holds {', '.join(members)}")
            s = _NpyStream(zf.open(self.dataset + ".npy"), f"{self.path}:{self.dataset}")
            self._single(s, self.dataset, f"{self.path}:{self.dataset}")
            return
        streams = {m: _NpyStream(zf.open(m + ".npy"), f"{self.path}:{m}") for m in members}
        ones = {m: s for m, s in streams.items() if len(s.shape) == 1 and not s.dtype.names}
        if len(streams) == 1:
            (m, s), = streams.items()
            self._single(s, m, f"{self.path}:{m}")
            return
        self._columns_1d(ones, f"{self.path} (its 1-D members)", lambda s, a, b: s.rows(a, b))
        skipped = sorted(set(streams) - set(ones))
        if skipped:
            self.notes.append(f"members not 1-D, not columns: {', '.join(skipped)} (--dataset NAME reads one)")

    def _columns_1d(self, arrays, what, read):
        if not arrays:
            raise ImportOptionError(f"{what}: no 1-D arrays to take as columns; name one with --dataset")
        lengths = {m: int(a.shape[0]) for m, a in arrays.items()}
        if len(set(lengths.values())) > 1:
            raise ImportOptionError(f"{what}: columns of different lengths: " +
                                    ", ".join(f"{m} {n}" for m, n in lengths.items()))
        self.labels = list(arrays)
        self.n = next(iter(lengths.values()))
        self._read = lambda a, b, want: [np.asarray(read(arrays[lab], a, b), np.float64) for lab in want]

    def _open_hdf5(self):
        import h5py
        f = h5py.File(self.path, "r")
        self._closers.append(f.close)
        name = self.dataset or "/"
        if name not in f:
            found = []
            f.visititems(lambda k, o: found.append(k) if isinstance(o, h5py.Dataset) else None)
            raise ImportOptionError(f"{self.path}: no dataset or group {name!r}; datasets: {', '.join(found[:20])}")
        obj = f[name]
        what = f"{self.path}:{obj.name}"
        if isinstance(obj, h5py.Group):
            arrays = {k: v for k, v in obj.items() if isinstance(v, h5py.Dataset) and v.ndim == 1
                      and v.dtype.kind in "biuf"}
            for k, v in arrays.items():
                unit = v.attrs.get("units", v.attrs.get("unit"))
                self.units[k] = None if unit is None else _text(unit)
            self._columns_1d(arrays, what, lambda ds, a, b: ds[a:b])
            return
        if obj.ndim not in (1, 2):
            raise ImportOptionError(f"{what}: a {obj.ndim}-D dataset; need rows x columns (2-D) or 1-D")
        self.labels, get = _columns_of(obj.shape, obj.dtype, obj.name.rsplit("/", 1)[-1], what)
        names = obj.attrs.get("columns", obj.attrs.get("names"))
        units = obj.attrs.get("units", obj.attrs.get("unit"))
        if obj.ndim == 2 and not obj.dtype.names:
            if names is not None and len(names) == len(self.labels):
                named = [_text(n) for n in names]
                self.labels = named

                def get(a, lab):
                    return a[:, named.index(lab)]
            if units is not None:
                units = [_text(x) for x in np.atleast_1d(units)]
                if len(units) == len(self.labels):
                    self.units = dict(zip(self.labels, units, strict=True))
        elif units is not None and obj.ndim == 1 and not obj.dtype.names:
            self.units = {self.labels[0]: _text(units)}
        self.n = int(obj.shape[0])

        def read(a, b, want):
            rows = obj[a:b]
            return [np.asarray(get(rows, lab), np.float64) for lab in want]
        self._read = read

    # --- reading
    def describe(self) -> dict:
        d = {"rows": self.n, "columns": self.ncols}
        if self.dataset:
            d["dataset"] = self.dataset
        if self.notes:
            d["notes"] = list(self.notes)
        return d

    def take_bad_rows(self) -> list:
        return []             # arrays have no rows with a wrong number of fields

    def chunks(self, selected: list, progress: Callable[[float], None] | None = None,
               chunk_rows: int = CHUNK_ROWS) -> Iterator[tuple]:
        """Yield ``(pos, k, values)``: row indices (twice) and the ``selected`` columns, float64."""
        want = [self.labels[i] for i in selected]
        try:
            for a in range(0, self.n, chunk_rows):
                b = min(self.n, a + chunk_rows)
                cols = self._read(a, b, want)
                idx = np.arange(a, b, dtype=np.int64)
                yield idx, idx, np.column_stack(cols) if cols else np.zeros((b - a, 0))
                if progress is not None and b < self.n:       # 1.0 once, at the end (importer)
                    progress(b / self.n)
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            raise ImportOptionError(f"{self.path}: read error: {exc}") from None
        finally:
            self.close()
        self.sha256 = file_sha256(self.path)

    def close(self) -> None:
        for c in self._closers[::-1]:
            c()
        self._closers = []
