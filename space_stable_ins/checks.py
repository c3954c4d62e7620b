"""Checks of what a command is given, made before any work starts (the rules: docs/cli.md).

Input files (exist, regular, readable, size limit, UTF-8 text, YAML / XML that parses), output paths
(a file or a directory that can be written, never a directory where a file goes or the reverse), and
the memory and disk a run would need against what the machine has.  Each check raises
:class:`InputError` with one line naming the path or option and the problem; ``ssins`` prints it and
exits 2.  Standard library and PyYAML only at import: the scenario loader (core/scenario.py) uses it too.
"""

from __future__ import annotations

import errno
import math
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .resources import expand_user

if TYPE_CHECKING:
    from collections.abc import Sequence

    from .core.scenario import Scenario

#: scenario and metadata YAML files are a few kB; PyYAML parses about 1 MB/s, so this caps a refusal at ~1 s
MAX_YAML_BYTES = 1 << 20
#: a Fast DDS profile is a few kB
MAX_XML_BYTES = 1 << 20
#: nesting of YAML collections (a scenario has 4 levels); deeper input would exhaust PyYAML's recursion
MAX_YAML_DEPTH = 50
#: values of a YAML document counted with its aliases expanded (a "billion laughs" file is refused)
MAX_YAML_VALUES = 1_000_000
#: root elements Fast DDS accepts in a profiles file
DDS_XML_ROOTS = ("dds", "profiles", "types", "log", "library_settings")


class InputError(ValueError):
    """A bad input or output, or a run too large for the machine: one line naming it (exit status 2)."""


# --------------------------------------------------------------------------- sizes

def format_count(x: float) -> str:
    """A count of any size, 4 digits: 3.6e+14; beyond floats (a Python int) as a power of ten."""
    try:
        return f"{float(x):.4g}"
    except OverflowError:
        return f"10^{math.log10(x):.0f}"


def format_bytes(n: float) -> str:
    """1536 -> '1.5 KiB', 7.67 * 2**50 -> '7.67 PiB'."""
    try:
        n = float(n)
    except OverflowError:
        return f"{format_count(n)} B"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if abs(n) < 1024 or unit == "EiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024.0
    raise AssertionError("unreachable")


# --------------------------------------------------------------------------- paths

def _lstat(path: Path, what: str):
    """os.lstat of ``path``, or None when it does not exist; InputError for any other failure."""
    try:
        return os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except ValueError as exc:                    # an embedded NUL byte
        raise InputError(f"{what} {str(path)!r}: {exc}") from None
    except OSError as exc:
        raise InputError(f"{what} {path}: {exc.strerror or exc}") from None


def _stat(path: Path, what: str):
    """os.stat (symlinks followed), InputError naming why it fails."""
    try:
        return os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{what} {path}: does not exist") from None
    except NotADirectoryError:
        raise InputError(f"{what} {path}: a part of the path is a file, not a directory") from None
    except ValueError as exc:
        raise InputError(f"{what} {str(path)!r}: {exc}") from None
    except OSError as exc:
        raise InputError(f"{what} {path}: {exc.strerror or exc}") from None


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe"), (stat.S_ISCHR, "a device"),
                       (stat.S_ISBLK, "a device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISREG, "a file")):
        if test(mode):
            return name
    return "not a regular file"


def _path(path, what: str) -> Path:
    if path is None or not str(path).strip():
        raise InputError(f"{what}: empty path")
    return expand_user(path)


def input_file(path: str | os.PathLike[str] | None, what: str, max_bytes: int | None = None) -> Path:
    """A regular, readable file of at most ``max_bytes``."""
    p = _path(path, what)
    st = _stat(p, what)
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{what} {p}: {_kind(st.st_mode)}, not a file")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(f"{what} {p}: {format_bytes(st.st_size)}, more than the {format_bytes(max_bytes)} "
                         f"such a file may have")
    if not os.access(p, os.R_OK):
        raise InputError(f"{what} {p}: not readable (permission denied)")
    return p


def input_path(path: str | os.PathLike[str] | None, what: str) -> Path:
    """A file or a directory that exists (a bag, a run's output directory), not a pipe or a device."""
    p = _path(path, what)
    st = _stat(p, what)
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
        raise InputError(f"{what} {p}: {_kind(st.st_mode)}, not a file or directory")
    if not os.access(p, os.R_OK | (os.X_OK if stat.S_ISDIR(st.st_mode) else 0)):
        raise InputError(f"{what} {p}: not readable (permission denied)")
    return p


def _existing_ancestor(path: Path, what: str) -> Path:
    """``path`` itself, or its nearest parent that exists."""
    while _lstat(path, what) is None and path != path.parent:
        path = path.parent
    return path


def _new_name(p: Path, what: str) -> None:
    """The last part of a path to create is not longer than its file system allows."""
    try:
        name_max = os.pathconf(_existing_ancestor(p.parent, what), "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    if len(p.name.encode(errors="surrogateescape")) > name_max:
        raise InputError(f"{what} {p}: {os.strerror(errno.ENAMETOOLONG)}")


def _writable_dir(directory: Path, what: str, path: Path) -> None:
    """``directory`` exists and takes a new file, or can be made in the nearest existing ancestor."""
    anc = _existing_ancestor(directory, what)
    st = _stat(anc, what)
    if not stat.S_ISDIR(st.st_mode):
        raise InputError(f"{what} {path}: {anc} is {_kind(st.st_mode)}, not a directory")
    try:                                   # what the kernel says, not the mode bits (root, read-only mounts, /proc)
        fd, probe = tempfile.mkstemp(prefix=".ssins-write-check-", dir=anc)
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot write in {anc}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)


def output_file(path: str | os.PathLike[str] | None, what: str) -> Path:
    """A file to (re)write: not a directory, a pipe or a device; its directory can be made and written."""
    p = _path(path, what)
    st = _lstat(p, what)
    if st is not None:
        st = _stat(p, what)
        if stat.S_ISDIR(st.st_mode):
            raise InputError(f"{what} {p}: is a directory (give a file name)")
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{what} {p}: exists and is {_kind(st.st_mode)}, not a file")
    else:
        _new_name(p, what)
    _writable_dir(p.parent, what, p)
    return p


def output_dir(path: str | os.PathLike[str] | None, what: str) -> Path:
    """A directory to write into: an existing writable directory, or one that can be made."""
    p = _path(path, what)
    st = _lstat(p, what)
    if st is not None:
        st = _stat(p, what)
        if not stat.S_ISDIR(st.st_mode):
            raise InputError(f"{what} {p}: exists and is {_kind(st.st_mode)}, not a directory")
        _writable_dir(p, what, p)
        return p
    _new_name(p, what)
    _writable_dir(p.parent, what, p)
    return p


def new_bag(path: str | os.PathLike[str] | None, what: str, force: bool = False) -> Path:
    """A bag directory to write: not there yet, or (``force``) a bag that may be replaced; its place writable."""
    from .bags.errors import BagError
    from .bags.writer import check_new_bag_path, is_bag_dir
    p = output_dir(path, what)
    try:
        p = check_new_bag_path(p)
    except BagError as exc:
        raise InputError(f"{what}: {exc}") from None
    if p.exists():
        if not force:
            raise InputError(f"{what} {p}: exists already (use --force to replace it)")
        if not is_bag_dir(p):
            raise InputError(f"{what} {p}: exists and is not a bag; not replacing it")
    return p


def disk(n_bytes: float, path: str | os.PathLike[str], what: str, hint: str = "") -> None:
    """Refuse writing about ``n_bytes`` at ``path`` when its file system has less free space."""
    import shutil
    anc = _existing_ancestor(Path(path), what)
    free = shutil.disk_usage(anc).free
    if n_bytes > free:
        raise InputError(f"{what} would need about {format_bytes(n_bytes)} of disk, more than the "
                         f"{format_bytes(free)} free at {anc}" + (f"; {hint}" if hint else ""))


# --------------------------------------------------------------------------- text, YAML, XML

def decode_text(data: str | bytes, what: str, max_bytes: int | None = None) -> str:
    """``data`` (bytes or str) as text: UTF-8, no NUL, at most ``max_bytes``; InputError naming the problem."""
    if max_bytes is not None and len(data) > max_bytes:
        raise InputError(f"{what}: {format_bytes(len(data))}, more than the {format_bytes(max_bytes)} allowed")
    if isinstance(data, str):
        text = data
    else:
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            if _looks_binary(data):
                raise InputError(f"{what}: binary data, not a text file") from None
            raise InputError(f"{what}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                             "save it as UTF-8") from None
    if "\0" in text:
        raise InputError(f"{what}: binary data, not a text file (a NUL byte at offset {text.index(chr(0))})")
    return text


def _looks_binary(data: bytes) -> bool:
    head = bytes(data[:4096])
    if b"\0" in head:
        return True
    control = sum(1 for b in head if b < 32 and b not in (9, 10, 13))
    return control > 0.05 * max(1, len(head))


def read_text(path: str | os.PathLike[str] | None, what: str, max_bytes: int) -> str:
    """The whole of a UTF-8 text file, checked as :func:`input_file` and :func:`decode_text`."""
    p = input_file(path, what, max_bytes)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{what} {p}: cannot read: {exc.strerror or exc}") from None
    return decode_text(data, f"{what} {p}", max_bytes)


def yaml_problem(exc: Exception) -> str:
    """One line from a PyYAML error: the problem and where (its own text spans several lines)."""
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None)
    if problem and mark is not None:
        return f"{problem} (line {mark.line + 1}, column {mark.column + 1})"
    lines = [x.strip() for x in str(exc).splitlines() if x.strip()]
    return lines[0] if lines else type(exc).__name__


#: text -> its value, for texts up to 64 KB (a copy given out): the nodes of an in-process graph each read the
#: same scenario, the file and then the stream's copy of it
_PARSED: dict[str, Any] = {}


def load_yaml(text: str, what: str) -> Any:
    """Parse YAML text (safe loader) with bounded nesting and expanded size; InputError when it cannot."""
    import copy

    if text in _PARSED:
        return copy.deepcopy(_PARSED[text])
    value = _load_yaml(text, what)
    if len(text) <= 65536:
        if len(_PARSED) >= 16:
            _PARSED.pop(next(iter(_PARSED)))
        _PARSED[text] = copy.deepcopy(value)
    return value


def _load_yaml(text: str, what: str) -> Any:
    import yaml

    class Loader(yaml.SafeLoader):
        depth = 0

        def compose_node(self, parent, index):
            self.depth += 1
            if self.depth > MAX_YAML_DEPTH:
                raise InputError(f"{what}: YAML nested more than {MAX_YAML_DEPTH} levels deep")
            try:
                return super().compose_node(parent, index)
            finally:
                self.depth -= 1

    if _flow_depth(text) > MAX_YAML_DEPTH:          # PyYAML's scanner is quadratic in open flow brackets
        raise InputError(f"{what}: YAML nested more than {MAX_YAML_DEPTH} levels deep")
    try:
        value = yaml.load(text, Loader=Loader)       # a SafeLoader with the depth guard
    except yaml.YAMLError as exc:
        raise InputError(f"{what}: not valid YAML: {yaml_problem(exc)}") from None
    except (ValueError, OverflowError) as exc:       # e.g. an integer of more than 4300 digits
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{what}: not valid YAML: {exc}") from None
    if _expanded_size(value, MAX_YAML_VALUES) > MAX_YAML_VALUES:
        raise InputError(f"{what}: more than {MAX_YAML_VALUES} values once its aliases are expanded")
    return value


def _flow_depth(text: str) -> int:
    """Deepest nesting of flow brackets ``[ {`` outside quotes and comments (a linear pre-scan)."""
    if text.count("[") + text.count("{") <= MAX_YAML_DEPTH:
        return 0
    text = re.sub(r"""'[^'\n]*'|"[^"\n]*"|(?:^|(?<=\s))#[^\n]*""", "", text, flags=re.MULTILINE)
    depth = deepest = 0
    for m in re.finditer(r"[\[\]{}]", text):
        depth = depth + 1 if m.group() in "[{" else max(0, depth - 1)
        deepest = max(deepest, depth)
        if deepest > MAX_YAML_DEPTH:
            break
    return deepest


def _expanded_size(value, limit: int) -> int:
    """Number of values of ``value`` with shared (aliased) parts counted each time they occur; stops past limit."""
    sizes = {}

    def size(v):
        if not isinstance(v, (dict, list)):
            return 1
        key = id(v)
        if key not in sizes:
            sizes[key] = limit + 1            # a cycle counts as too large
            items = list(v.keys()) + list(v.values()) if isinstance(v, dict) else v
            total = 1
            for item in items:
                total += size(item)
                if total > limit:
                    break
            sizes[key] = total
        return sizes[key]

    return size(value)


def read_yaml(path: str | os.PathLike[str], what: str, max_bytes: int = MAX_YAML_BYTES) -> Any:
    """A YAML file's value, every check of :func:`read_text` and :func:`load_yaml` made."""
    text = read_text(path, what, max_bytes)
    return load_yaml(text, f"{what} {Path(path)}")


def xml_file(path: str | os.PathLike[str] | None, what: str, roots: Sequence[str] = DDS_XML_ROOTS) -> Path:
    """An XML file that parses and whose root element is one of ``roots`` (namespace ignored)."""
    import xml.etree.ElementTree as ET
    p = input_file(path, what, MAX_XML_BYTES)
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as exc:
        reason = "binary data, not XML" if _looks_binary(p.read_bytes()[:4096]) else f"not valid XML: {exc}"
        raise InputError(f"{what} {p}: {reason}") from None
    except OSError as exc:
        raise InputError(f"{what} {p}: cannot read: {exc.strerror or exc}") from None
    tag = root.tag.rsplit("}", 1)[-1]
    if roots and tag not in roots:
        raise InputError(f"{what} {p}: root element <{tag}>, expected one of "
                         + ", ".join(f"<{r}>" for r in roots))
    return p


# --------------------------------------------------------------------------- numbers

def positive(value: float, option: str, upper: float | None = None, upper_why: str = "") -> None:
    """``value`` is a finite number > 0 (and < ``upper``); InputError naming ``option`` and the bounds."""
    ok = isinstance(value, (int, float)) and math.isfinite(value) and value > 0
    if ok and (upper is None or value < upper):
        return
    bounds = "> 0" + (f" and < {upper:g}" + (f" ({upper_why})" if upper_why else "") if upper is not None else "")
    raise InputError(f"{option} must be {bounds} and finite, got {value!r}")


MAX_RATE_HZ = 1e6      # above any IMU rate: a run length whose sample count at it is finite overflows nothing


def sample_count(hours: float, rate_hz: float, what: str) -> int:
    """The samples of a run ``hours`` long at ``rate_hz``; InputError naming ``what`` when the count overflows."""
    n = hours * 3600.0 * rate_hz
    if not math.isfinite(n):
        raise InputError(f"{what} is beyond any run (its sample count overflows)")
    return round(n)


def hours(value: float, option: str) -> None:
    """A run length in hours: :func:`positive`, and its sample count at :data:`MAX_RATE_HZ` a finite number,
    so that no estimate downstream overflows; InputError naming ``option``."""
    positive(value, option)
    if not math.isfinite(value * 3600.0 * MAX_RATE_HZ):
        raise InputError(f"{option} {value:g} h is beyond any run (its sample count overflows)")


# --------------------------------------------------------------------------- memory

def available_memory() -> int:
    """Bytes this process may still allocate: MemAvailable of /proc/meminfo, capped by RLIMIT_AS."""
    avail = None
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    try:
        import resource
        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY:
            avail = min(avail, soft)
    except (ImportError, OSError, ValueError):
        pass
    return int(avail)


def memory(n_bytes: float, what: str, hint: str = "") -> None:
    """Refuse a run whose estimated memory ``n_bytes`` exceeds :func:`available_memory`."""
    avail = available_memory()
    if n_bytes > avail:
        raise InputError(f"{what} would need about {format_bytes(n_bytes)} of memory, more than the "
                         f"{format_bytes(avail)} available" + (f"; {hint}" if hint else ""))


# --------------------------------------------------------------------------- memory and disk of the engines
# Peak bytes per output row, measured with tracemalloc on the default scenario and rounded up (batch:
# 556-1012 B measured); test_cli_sweep.py::test_memory_estimates_bound_the_measured_peak measures them
# again.  Only what grows with the run is counted (the 600-s chunk buffers are a few MB).
BATCH_ROW_BYTES = 1024           # core.batch.run: output arrays, the result, Eq. (8) attitude temporaries
MONTECARLO_RUN_ROW_BYTES = 64    # studies.montecarlo: float32 parts of every run, float64 statistics over runs
MONTECARLO_BLOCK_ROW_BYTES = 128  # core.batch_mc: positions and velocities of each run of the block in flight
COVARIANCE_ROW_BYTES = 256       # studies.covariance: the 2x2 covariances and the envelopes per output time
BUDGET_STEP_BYTES = 2048         # studies.budget: the response matrix of every term on the 60-s grid
BUDGET_STEP_S = 60.0
#: bytes of a graph bag per IMU sample (README: a 1-h lockstep run, 720,000 samples, 384 MB)
GRAPH_BAG_BYTES_PER_SAMPLE = 560


def output_rows(scn: Scenario, hours: float | None = None) -> int:
    """Output samples of a batch run of scenario ``scn`` (lasting ``hours`` instead of its own duration)."""
    n_nav = scn.n_nav if hours is None else round(hours * 3600.0 * scn.nav_rate)
    return n_nav // max(1, scn.nav_per_output) + 1


def batch_bytes(scn: Scenario, runs: int = 1, hours: float | None = None) -> float:
    return runs * output_rows(scn, hours) * BATCH_ROW_BYTES


def montecarlo_bytes(scn: Scenario, runs: int, hours: float | None = None) -> float:
    block = min(16, -(-runs // 4))            # studies.montecarlo.blocks in one process
    return output_rows(scn, hours) * (runs * MONTECARLO_RUN_ROW_BYTES + block * MONTECARLO_BLOCK_ROW_BYTES)


def covariance_bytes(scn: Scenario, hours: float | None = None) -> float:
    return output_rows(scn, hours) * COVARIANCE_ROW_BYTES


def _run(scn, hours: float | None = None) -> str:
    """'1e+12-h default (3.6e+14 outputs every 10 s)'."""
    h = scn.duration / 3600.0 if hours is None else hours
    return f"{h:g}-h {scn.name} ({format_count(output_rows(scn, hours))} outputs every {scn.output_interval:g} s)"


def batch_memory(scn: Scenario, runs: int = 1, what: str | None = None, hours: float | None = None) -> None:
    """Refuse ``runs`` batch runs of ``scn`` held at once (reproduce keeps every case) that would not fit;
    ``hours``: the runs last that long (a command's --hours), not the scenario's duration."""
    memory(batch_bytes(scn, runs, hours), what or f"a run of {_run(scn, hours)}",
           "shorten the run (--hours) or raise output_interval_s")


def montecarlo_memory(scn: Scenario, runs: int, hours: float | None = None) -> None:
    memory(montecarlo_bytes(scn, runs, hours), f"a Monte Carlo of {runs} runs of {_run(scn, hours)}",
           "fewer runs, a shorter run (--hours) or a larger output_interval_s")


def covariance_memory(scn: Scenario, hours: float | None = None) -> None:
    memory(covariance_bytes(scn, hours), f"a covariance of {_run(scn, hours)}",
           "shorten it (--hours) or raise output_interval_s")


def budget_memory(days: float) -> None:
    steps = days * 86400.0 / BUDGET_STEP_S + 1
    memory(steps * BUDGET_STEP_BYTES,
           f"a budget over {days:g} days ({format_count(steps)} steps of {BUDGET_STEP_S:g} s)",
           "a shorter mission (--days)")


def graph_disk(scn: Scenario, record: str | os.PathLike[str], hours: float | None = None,
               imu_rate: float | None = None) -> None:
    """Refuse a node-graph run of ``scn`` (``hours`` long at ``imu_rate``, default the scenario's) whose bag
    would not fit on the disk of ``record``."""
    hours = scn.duration / 3600.0 if hours is None else hours
    n = sample_count(hours, imu_rate or scn.imu_rate, f"a {hours:g}-h graph run of {scn.name}")
    disk(n * GRAPH_BAG_BYTES_PER_SAMPLE, record,
         f"the bag of a {hours:g}-h graph run of {scn.name} ({format_count(n)} IMU samples)",
         "shorten the run (--hours) or record fewer topics (--param bag_recorder.topics=[...])")
