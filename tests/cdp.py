"""A page opened in a real headless Chromium, over the DevTools protocol on a pipe (no packages).

``chromium-headless-shell --remote-debugging-pipe`` reads DevTools commands on fd 3 and writes
replies and events on fd 4, each a JSON object ended by a NUL byte. :func:`open_page` opens a
file in a new tab and reports what a user's browser would show: the requests it made, the
console errors and uncaught exceptions, each image's load state, and a screenshot.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

BROWSERS = ("chromium-headless-shell", "chrome-headless-shell", "chromium", "google-chrome")


def find_browser() -> str | None:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class PageReport:
    requests: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    images: list[dict[str, Any]] = field(default_factory=list)
    screenshot: bytes = b""
    title: str = ""


class _Pipe:
    def __init__(self, proc: subprocess.Popen, w: int, r: int) -> None:
        self.proc, self.w, self.r = proc, w, r
        self.buf = b""
        self.n = 0
        self.events: list[dict[str, Any]] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 60.0) -> dict[str, Any]:
        self.n += 1
        msg: dict[str, Any] = {"id": self.n, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + timeout
        while True:
            got = self._read(end)
            for i, m in enumerate(got):
                if m.get("id") == self.n:
                    self.events.extend(got[i + 1:])     # what came after the reply in the same read
                    if "error" in m:
                        raise RuntimeError(f"{method}: {m['error']}")
                    return m.get("result", {})
                self.events.append(m)

    def wait_event(self, method: str, timeout: float = 60.0) -> dict[str, Any]:
        end = time.monotonic() + timeout
        while True:
            for i, m in enumerate(self.events):
                if m.get("method") == method:
                    return self.events.pop(i)
            self.events.extend(self._read(end))

    def _read(self, end: float) -> list[dict[str, Any]]:
        import select
        while b"\0" not in self.buf:
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError("no answer from the browser")
            ready, _, _ = select.select([self.r], [], [], left)
            if ready:
                chunk = os.read(self.r, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"the browser exited ({self.proc.poll()})")
                self.buf += chunk
        *msgs, self.buf = self.buf.split(b"\0")
        return [json.loads(m) for m in msgs if m]


def open_page(path: Path, browser: str, settle: float = 0.5) -> PageReport:
    """Open ``path`` (a local HTML file) and report what happened."""
    to_browser_r, to_browser_w = os.pipe()
    from_browser_r, from_browser_w = os.pipe()
    profile = tempfile.mkdtemp(prefix="hil-cdp-")

    def fds() -> None:      # the browser reads commands on fd 3, writes on fd 4
        r = fcntl.fcntl(to_browser_r, fcntl.F_DUPFD, 10)      # out of the way of 3 and 4 first
        w = fcntl.fcntl(from_browser_w, fcntl.F_DUPFD, 10)
        os.dup2(r, 3)
        os.dup2(w, 4)

    proc = subprocess.Popen([browser, "--headless", "--remote-debugging-pipe", "--no-sandbox",
                             "--disable-gpu", "--no-first-run", f"--user-data-dir={profile}",
                             "--window-size=1280,2000"],
                            preexec_fn=fds, pass_fds=(3, 4, to_browser_r, from_browser_w),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(to_browser_r)
    os.close(from_browser_w)
    pipe = _Pipe(proc, to_browser_w, from_browser_r)
    rep = PageReport()
    try:
        target = pipe.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        s = pipe.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Network", "Log"):
            pipe.send(f"{domain}.enable", session=s)
        pipe.events.clear()
        pipe.send("Page.navigate", {"url": path.resolve().as_uri()}, session=s)
        pipe.wait_event("Page.loadEventFired")
        time.sleep(settle)
        rep.images = pipe.send("Runtime.evaluate", {"returnByValue": True, "expression": (
            "Array.from(document.images).map(i => ({src: (i.getAttribute('src') || '').slice(0, 60), "
            "complete: i.complete, width: i.naturalWidth, height: i.naturalHeight}))")}, session=s)["result"]["value"]
        rep.title = pipe.send("Runtime.evaluate", {"expression": "document.title", "returnByValue": True},
                              session=s)["result"]["value"]
        shot = pipe.send("Page.captureScreenshot", {"format": "png"}, session=s)
        rep.screenshot = base64.b64decode(shot["data"])
        for ev in pipe.events:
            method, p = ev.get("method"), ev.get("params", {})
            if method == "Network.requestWillBeSent":
                rep.requests.append(p["request"]["url"])
            elif method == "Runtime.exceptionThrown":
                rep.errors.append(p["exceptionDetails"].get("text", "exception"))
            elif method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                rep.errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p["args"]))
            elif method == "Log.entryAdded" and p["entry"]["level"] == "error":
                rep.errors.append(p["entry"]["text"])
            elif method == "Network.loadingFailed":
                rep.errors.append(f"loading failed: {p.get('errorText')}")
        try:
            pipe.send("Browser.close", timeout=10)
        except (RuntimeError, TimeoutError):
            pass
    finally:
        os.close(to_browser_w)
        os.close(from_browser_r)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shutil.rmtree(profile, ignore_errors=True)
    return rep
