"""Headless Chromium driven over the DevTools protocol on a pipe (--remote-debugging-pipe; stdlib only).

``with Chromium(profile_dir) as b: b.open(url, width=1400); b.evaluate(js); b.screenshot(path)``.
Messages are JSON, NUL-terminated, on the child's fds 3 (commands) and 4 (replies, events).
"""

import base64
import contextlib
import fcntl
import json
import os
import select
import shutil
import subprocess
import time

EXECUTABLE = shutil.which("chromium") or shutil.which("chromium-browser")


class ChromiumError(RuntimeError):
    pass


class Chromium:
    def __init__(self, profile_dir, timeout=60.0):
        if EXECUTABLE is None:
            raise ChromiumError("chromium is not installed")
        self.timeout = timeout
        cmd_r, self._cmd_w = os.pipe()            # we write, the browser reads on fd 3
        self._out_r, out_w = os.pipe()            # the browser writes on fd 4, we read

        def child_fds():                          # in the child before exec: the pipes as fds 3 and 4
            a, b = fcntl.fcntl(cmd_r, fcntl.F_DUPFD, 10), fcntl.fcntl(out_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)                         # (via fds >= 10: the pipes may themselves be 3 or 4)
            os.dup2(b, 4)

        os.makedirs(profile_dir, exist_ok=True)
        self._log = open(os.path.join(profile_dir, "chromium.log"), "wb")  # noqa: SIM115 -- the browser's stderr while it runs
        self.proc = subprocess.Popen(
            [EXECUTABLE, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--hide-scrollbars",
             "--remote-debugging-pipe", f"--user-data-dir={profile_dir}", "about:blank"],
            close_fds=False, preexec_fn=child_fds, stdout=subprocess.DEVNULL, stderr=self._log)
        os.close(cmd_r)
        os.close(out_w)
        self._buf, self._next_id, self._events, self.session = b"", 0, [], None

    # ------------------------------------------------------------------ protocol
    def _read_message(self, deadline):
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._out_r], [], [], left)[0]:
                raise ChromiumError("no answer from chromium in time")
            chunk = os.read(self._out_r, 1 << 20)
            if not chunk:
                raise ChromiumError(f"chromium closed its pipe (log: {self._log.name})")
            self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def send(self, method, params=None, session=True):
        self._next_id += 1
        msg = {"id": self._next_id, "method": method, "params": params or {}}
        if session and self.session:
            msg["sessionId"] = self.session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise ChromiumError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self._events.append(reply)

    def wait_event(self, method):
        deadline = time.monotonic() + self.timeout
        while True:
            for i, ev in enumerate(self._events):
                if ev["method"] == method and ev.get("sessionId") == self.session:
                    return self._events.pop(i)
            self._events.append(self._read_message(deadline))

    # ------------------------------------------------------------------ pages
    def open(self, url, width=1400, height=900):
        """A new tab of width x height CSS px showing ``url``, loaded."""
        target = self.send("Target.createTarget", {"url": "about:blank"}, session=False)["targetId"]
        self.session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True},
                                 session=False)["sessionId"]
        self.send("Emulation.setDeviceMetricsOverride", {"width": width, "height": height, "deviceScaleFactor": 1,
                                                         "mobile": False})
        self.send("Page.enable")
        self.send("Page.navigate", {"url": url})
        self.wait_event("Page.loadEventFired")

    def evaluate(self, expression):
        res = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True, "awaitPromise": True})
        if "exceptionDetails" in res:
            raise ChromiumError(f"script failed: {res['exceptionDetails']}")
        return res["result"].get("value")

    def screenshot(self, path, width=1400):
        """The whole page (its full height) as a PNG."""
        height = self.evaluate("document.documentElement.scrollHeight")
        data = self.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True,
                                                    "clip": {"x": 0, "y": 0, "width": width, "height": height,
                                                             "scale": 1}})["data"]
        with open(path, "wb") as f:
            f.write(base64.b64decode(data))
        return path

    def close(self):
        with contextlib.suppress(ChromiumError, OSError):
            self.send("Browser.close", session=False)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._cmd_w, self._out_r):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
