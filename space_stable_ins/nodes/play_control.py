"""Pause, resume, step and stop of bag play: std_srvs services named as rosbag2's player services
(``~/pause`` ...; rosbag2_interfaces is not part of this install) and keys on the terminal
(rosbag2's: space pauses / resumes, right arrow plays the next message, up / down arrow change the
rate by 0.1).  docs/bag_play.md lists them.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import termios
import time
import tty
from typing import Any, Protocol

from std_srvs.srv import SetBool, Trigger


class Player(Protocol):
    """What the controls act on (the bag_play node)."""

    def is_paused(self) -> bool: ...
    def set_paused(self, paused: bool) -> None: ...
    def play_next(self) -> tuple[bool, str]: ...
    def change_rate(self, delta: float) -> None: ...
    def request_stop(self) -> None: ...


#: key sequence -> action
KEYS = {b" ": "toggle", b"\x1b[C": "next", b"\x1b[A": "faster", b"\x1b[B": "slower"}
RATE_STEP = 0.1


def create_services(node: Any, player: Player) -> list[Any]:
    """``~/pause``, ``~/resume``, ``~/toggle_paused``, ``~/play_next``, ``~/is_paused``, ``~/stop``
    (std_srvs/Trigger) and ``~/set_paused`` (std_srvs/SetBool)."""

    def trigger(action):
        def cb(_req, resp):
            resp.success, resp.message = action()
            return resp
        return cb

    def paused(value):
        def act():
            player.set_paused(value)
            return True, "paused" if value else "playing"
        return act

    def toggle():
        return paused(not player.is_paused())()

    def is_paused():
        return player.is_paused(), "paused" if player.is_paused() else "playing"

    def stop():
        player.request_stop()
        return True, "stopping"

    def set_paused(req, resp):
        resp.success, resp.message = paused(bool(req.data))()
        return resp

    services = [node.create_service(Trigger, f"~/{name}", trigger(action)) for name, action in (
        ("pause", paused(True)), ("resume", paused(False)), ("toggle_paused", toggle),
        ("play_next", player.play_next), ("is_paused", is_paused), ("stop", stop))]
    services.append(node.create_service(SetBool, "~/set_paused", set_paused))
    return services


class Keyboard:
    """The terminal's keys, read without blocking (cbreak mode, no echo; Ctrl-C still signals).

    Only when stdin is a terminal that this process may read: its controlling terminal with this
    process in the foreground, or a terminal that is not its controlling one.  The terminal's
    settings are restored by :meth:`close`.
    """

    POLL_S = 0.05

    def __init__(self, stream: Any = None) -> None:
        self.fd = None
        self._saved = None
        self._buf = b""
        self._next_poll = 0.0
        stream = sys.stdin if stream is None else stream
        try:
            fd = stream.fileno()
            if not os.isatty(fd) or not _may_read(fd):
                return
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd, termios.TCSANOW)
            attrs = termios.tcgetattr(fd)
            attrs[3] &= ~termios.ECHO
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            self.fd = fd
        except (AttributeError, ValueError, OSError, termios.error):
            self.fd = None

    @property
    def active(self) -> bool:
        return self.fd is not None

    def poll(self) -> list[str]:
        """The actions of the keys pressed since the last call (at most every POLL_S)."""
        now = time.monotonic()
        if self.fd is None or now < self._next_poll:
            return []
        self._next_poll = now + self.POLL_S
        try:
            while select.select([self.fd], [], [], 0)[0]:
                chunk = os.read(self.fd, 64)
                if not chunk:
                    break
                self._buf += chunk
        except OSError:
            return []
        actions = []
        while self._buf:
            for seq, action in KEYS.items():
                if self._buf.startswith(seq):
                    actions.append(action)
                    self._buf = self._buf[len(seq):]
                    break
            else:
                if self._buf.startswith(b"\x1b") and len(self._buf) < 3:
                    break                       # the rest of an escape sequence is still to come
                self._buf = self._buf[1:]       # a key without an action
        return actions

    def close(self) -> None:
        if self.fd is not None and self._saved is not None:
            with contextlib.suppress(OSError, termios.error):
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
        self.fd = None


def _may_read(fd: int) -> bool:
    """Reading (and setting) ``fd`` will not stop this process with SIGTTIN / SIGTTOU."""
    try:
        return os.tcgetpgrp(fd) == os.getpgrp()
    except OSError:                 # not our controlling terminal: no job control applies
        return True
