"""Node processes for the launcher and the pytest plugin: :class:`NodeProcess` (one node as a process),
:class:`Supervisor` (a set of them: start, poll, CPU accounting, ordered stop), and the one formatter
of ``--ros-args -p name:=value`` (:func:`format_param`).

Each node runs in its own session (a terminal Ctrl-C goes to the launcher only, which then stops the
nodes in order), output to its log file.  If the launcher dies, the kernel sends SIGTERM to the
nodes (PR_SET_PDEATHSIG), so the recorder still closes its bag.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_CLK_TCK = os.sysconf("SC_CLK_TCK")
_PR_SET_PDEATHSIG = 1
MIN_AGE_S = 0.3             # a node gets its stop signal no earlier than this after its start


def format_param(value: Any) -> str:
    """A Python value as the YAML text of ``-p name:=value``, of the same ROS type: strings are quoted
    (so "1" or "true" stays a string), floats keep their point (5.0 is a double, not an integer)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_param(v) for v in value) + "]"
    return json.dumps(str(value))


def node_args(params: Mapping[str, Any] | None = None, remaps: Mapping[str, str] | None = None,
              params_file: str | os.PathLike[str] | None = None, name: str | None = None,
              extra_args: Sequence[str] = ()) -> list[str]:
    """The ``--ros-args`` part of a node's command line."""
    args = ["--ros-args"]
    if name:
        args += ["-r", f"__node:={name}"]
    if params_file:
        args += ["--params-file", str(params_file)]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={format_param(value)}"]
    for src, dst in (remaps or {}).items():
        args += ["-r", f"{src}:={dst}"]
    return args + list(extra_args)


def executable(name: str) -> str:
    """Path of a console script of the running interpreter's environment (falls back to PATH)."""
    candidate = Path(sys.executable).parent / name
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"node executable {name!r} not found next to {sys.executable} or on PATH")
    return found


def describe_exit(code: int | None) -> str:
    """'exit code 3' / 'killed by SIGKILL (exit code -9)'."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"killed by {name} (exit code {code})"
    return f"exit code {code}"


def proc_cpu_seconds(pid: int) -> float | None:
    """utime + stime (s) of a live process from /proc/<pid>/stat, or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            stat = fh.read()
    except OSError:
        return None
    fields = stat[stat.rindex(b")") + 2:].split()
    # fields[0] is field 3 (state); utime, stime are fields 14, 15
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


def machine_cpu_seconds() -> tuple[float, float] | None:
    """(busy, total) CPU seconds of the whole machine since boot, from /proc/stat (all CPUs)."""
    try:
        with open("/proc/stat", "rb") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    total = sum(fields[:8])                  # user nice system idle iowait irq softirq steal
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (total - idle) / _CLK_TCK, total / _CLK_TCK


def _child_setup() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except Exception:       # noqa: BLE001 - best effort
        pass


class NodeProcess:
    """One node started as a process (argv, or a console script name and its arguments); its output
    goes to ``log_path``.  ``returncode``/``cpu_s`` are updated by :meth:`poll`."""

    def __init__(self, name: str, argv: Sequence[str], env: Mapping[str, str], log_path: str | os.PathLike[str],
                 own_session: bool = True) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "wb") as log:
            self.popen = subprocess.Popen(self.argv, env=dict(env), stdin=subprocess.DEVNULL, stdout=log,
                                          stderr=subprocess.STDOUT, start_new_session=own_session,
                                          preexec_fn=_child_setup)
        self.started = time.monotonic()
        self.cpu_s = 0.0
        self.ended: float | None = None
        self.signalled: list[int] = []          # signals we sent it
        self._rc: int | None = None
        self._reported = False

    @classmethod
    def console(cls, command: str | Sequence[str], args: Sequence[str], env: Mapping[str, str],
                log_path: str | os.PathLike[str], name: str | None = None) -> NodeProcess:
        """A console script by name (found next to the interpreter) or an argv prefix, plus ``args``."""
        argv = [executable(command)] if isinstance(command, str) else list(command)
        label = name or (command if isinstance(command, str) else os.path.basename(str(command[-1])))
        return cls(label, argv + list(args), env, log_path)

    def __repr__(self) -> str:
        return f"<NodeProcess {self.name} pid {self.pid} rc {self.returncode}>"

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def executable(self) -> str:
        return " ".join(self.argv[:1])

    @property
    def returncode(self) -> int | None:
        """The exit status once it ended (negative: killed by that signal), else None."""
        if self._rc is None:
            code = self.popen.poll()
            if code is not None:
                self._rc, self.ended = code, time.monotonic()
        return self._rc

    def poll(self) -> bool:
        """Update the CPU time; True the first time this finds it ended."""
        if self._reported:
            return False
        if self._rc is None:
            cpu = proc_cpu_seconds(self.pid)
            if cpu is not None:
                self.cpu_s = cpu
        if self.returncode is None:
            return False
        self._reported = True
        return True

    def alive(self) -> bool:
        return self.returncode is None

    def send(self, sig: int) -> None:
        if self.returncode is None:
            try:
                os.kill(self.pid, sig)
                self.signalled.append(sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> int | None:
        """Wait for the exit up to ``timeout`` s; the exit status, or None if it still runs (so that
        ``assert p.wait(t) == 0, p.describe()`` shows the log)."""
        try:
            self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        self.poll()
        return self.returncode

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit status (130 after a clean SIGINT)."""
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if not self.alive():
                break
            self.send(sig)
            self.wait(wait)
        return self.returncode

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for_log(self, needle: str, timeout: float = 30.0, poll_s: float = 0.02) -> bool:
        """Whether ``needle`` appears in the log within ``timeout`` s (False at once if the process ends without it)."""
        deadline = time.monotonic() + timeout
        while needle not in self.log() and time.monotonic() < deadline and self.alive():
            time.sleep(poll_s)
        return needle in self.log()

    def tail(self, lines: int = 15) -> str:
        return "\n".join(self.log().rstrip().splitlines()[-lines:])

    def last_error(self) -> str:
        """The last ERROR log line (its message, without the rcutils prefix), or ''."""
        for line in reversed(self.tail(200).splitlines()):
            if "[ERROR]" in line or ": error: " in line:
                return line.split("]: ", 1)[-1].strip()
        return ""

    def describe(self) -> str:
        return f"--- {self.name} ({describe_exit(self.returncode)}) log:\n{self.log()}"

    def stopped_cleanly(self) -> bool:
        """Exit 0, or the status of a signal we sent it (130 / 143 / killed by it)."""
        code, sent = self.returncode, self.signalled
        return code == 0 or (code is not None and bool(sent) and
                             code in {128 + s for s in sent} | {-s for s in sent})


@dataclass
class NodeSpec:
    name: str
    argv: list[str]


class Supervisor:
    """A set of node processes: start in order, poll, CPU accounting, ordered stop."""

    def __init__(self, specs: Iterable[NodeSpec], env: Mapping[str, str], log_dir: str | os.PathLike[str]) -> None:
        self.specs = list(specs)
        self.env = dict(env)
        self.log_dir = Path(log_dir)
        self.procs: dict[str, NodeProcess] = {}

    def start(self) -> Supervisor:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for spec in self.specs:
            self.procs[spec.name] = NodeProcess(spec.name, spec.argv, self.env, self.log_dir / f"{spec.name}.log")
        return self

    def running(self) -> list[NodeProcess]:
        return [p for p in self.procs.values() if p.returncode is None]

    def poll(self) -> list[NodeProcess]:
        """Update CPU times and exit codes; returns the processes that ended since the last poll."""
        return [p for p in self.procs.values() if p.poll()]

    def send(self, name: str, sig: int) -> None:
        self.procs[name].send(sig)

    def stop(self, names: Iterable[str] | None = None, sig: int = signal.SIGINT, timeout: float = 10.0) -> list[str]:
        """Send ``sig`` to the named (default: all) running processes, wait, SIGKILL after ``timeout``.

        Returns the names that had to be killed.
        """
        names = [n for n in (names or list(self.procs)) if self.procs[n].returncode is None]
        # a node is quiet on a signal once past Python's own start-up (site import, ~50 ms)
        young = max((MIN_AGE_S - (time.monotonic() - self.procs[n].started) for n in names), default=0.0)
        if young > 0:
            time.sleep(young)
        for n in names:
            self.send(n, sig)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(self.procs[n].returncode is None for n in names):
            self.poll()
            time.sleep(0.02)
        killed = [n for n in names if self.procs[n].returncode is None]
        for n in killed:
            self.send(n, signal.SIGKILL)
        for n in killed:
            self.procs[n].wait(5.0)
        self.poll()
        return killed

    def last_error(self, name: str) -> str:
        return self.procs[name].last_error()

    def tail(self, name: str, lines: int = 15) -> str:
        return self.procs[name].tail(lines)


def console_script(name: str) -> list[str]:
    """argv prefix running console script ``name``: the one next to sys.executable (this install, not
    another one on PATH), else ``python -m``."""
    script = Path(sys.executable).parent / name
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", f"space_stable_ins.nodes.{name}"]
