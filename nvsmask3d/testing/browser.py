"""Headless Chromium for screenshot tests: a picture of a page (the viewer, the benchmark report) and its text.

Chromium runs headless (software WebGL through SwiftShader, so it works without a GPU or a display) and is driven
over the DevTools protocol: :class:`Browser` keeps one page open, so a test can take picture after picture of a
live page (the viewer, whose frames arrive over its websocket) and wait, with :meth:`Browser.wait_until`, for the
picture that shows what it asserts instead of waiting a fixed time. :func:`screenshot` and :func:`page_text` are one
picture and the text of a page that is complete once loaded (a static HTML file). The binary is
``$NVSMASK3D_CHROMIUM`` or the first of ``chromium``, ``chromium-browser``, ``google-chrome`` on the PATH;
``make install-test`` installs Debian's ``chromium``.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple, TypeVar

import numpy as np

CANDIDATES: Tuple[str, ...] = ("chromium", "chromium-browser", "google-chrome")
FLAGS: Tuple[str, ...] = (
    "--headless",
    "--no-sandbox",  # tests run as root in containers, where Chromium's sandbox cannot start
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",  # WebGL on the CPU: the viewer's canvas draws without a GPU
    "--hide-scrollbars",
    "--no-first-run",
    "--disable-extensions",
    "--mute-audio",
    "--remote-debugging-port=0",  # Chromium picks a free port and writes it to DevToolsActivePort in the profile
)
WAIT_S = 120.0
"""Default bound of every wait (Chromium starting, a page loading, a picture showing what a test asserts): generous,
since a loaded 2-core machine renders the viewer's frames slowly; a wait ends as soon as its condition holds."""

T = TypeVar("T")


def find_chromium() -> Optional[str]:
    """The Chromium binary to run, or None when there is none."""
    named = os.environ.get("NVSMASK3D_CHROMIUM")
    if named:
        return named if shutil.which(named) else None
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def wait_until(attempt: Callable[[], T], timeout_s: float = WAIT_S, interval_s: float = 0.25,
               what: str = "the page") -> T:
    """``attempt()``'s result once it returns without an AssertionError, retried every ``interval_s`` seconds; after
    ``timeout_s`` the last AssertionError is raised again with how long was waited (its message says what was
    seen). Other exceptions end the wait at once."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return attempt()
        except AssertionError as exc:
            if time.monotonic() >= deadline:
                raise AssertionError(f"waited {timeout_s:.0f} s for {what}: {exc}") from exc
        time.sleep(interval_s)


class Browser:
    """One headless Chromium with one page of ``size`` (width, height) CSS pixels, driven over the DevTools
    protocol. A context manager: Chromium is started on enter and stopped (and its profile removed) on exit.

    >>> with Browser((800, 600)) as browser:
    ...     browser.open("http://127.0.0.1:7007")
    ...     image = browser.wait_until(lambda: shows_the_scene(browser.picture()))
    """

    def __init__(self, size: Tuple[int, int] = (1280, 800), timeout_s: float = WAIT_S) -> None:
        self.size = size
        self.timeout_s = timeout_s
        self._proc: Optional[subprocess.Popen] = None
        self._profile: Optional[str] = None
        self._ws = None
        self._next_id = 0

    def __enter__(self) -> "Browser":
        from websockets.sync.client import connect

        binary = find_chromium()
        if binary is None:
            raise FileNotFoundError("no Chromium found (install Debian's chromium, or set NVSMASK3D_CHROMIUM)")
        # A profile of its own per browser: two tests never share Chromium's lock file, cache or port file.
        self._profile = tempfile.mkdtemp(prefix="nvsmask3d-chromium-")
        try:
            # Its own process group, so that stopping it reaches its renderer and GPU processes too.
            # Its messages go to a file: a pipe nobody reads would fill up and stall it.
            with open(Path(self._profile) / "stderr.log", "wb") as log:
                self._proc = subprocess.Popen([binary, *FLAGS, f"--user-data-dir={self._profile}",
                                               f"--window-size={self.size[0]},{self.size[1]}", "about:blank"],
                                              stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
            port = wait_until(self._devtools_port, self.timeout_s, what="Chromium's DevTools port file")
            target = wait_until(lambda: self._page_target(port), self.timeout_s, what="Chromium's page list")
            self._ws = connect(target["webSocketDebuggerUrl"], max_size=None, open_timeout=self.timeout_s)
            self.call("Emulation.setDeviceMetricsOverride", width=self.size[0], height=self.size[1],
                      deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc_info: Any) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None
        if self._proc is not None:
            _stop(self._proc)
            self._proc = None
        if self._profile is not None:
            shutil.rmtree(self._profile, ignore_errors=True)
            self._profile = None

    def _devtools_port(self) -> int:
        if self._proc.poll() is not None:  # Chromium ended: no wait helps, say why
            log = (Path(self._profile) / "stderr.log").read_text(errors="replace")
            raise RuntimeError(f"Chromium exited with status {self._proc.returncode}: {_tail(log)}")
        port_file = Path(self._profile) / "DevToolsActivePort"
        lines = port_file.read_text().splitlines() if port_file.is_file() else []
        # The port, then the browser's path: both lines written means the port is complete.
        assert len(lines) >= 2 and lines[0].isdigit(), "no port written yet"
        return int(lines[0])

    @staticmethod
    def _page_target(port: int) -> Dict[str, Any]:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as reply:
                pages = [t for t in json.load(reply) if t.get("type") == "page"]
        except OSError as exc:
            raise AssertionError(f"DevTools not answering: {exc}") from exc
        assert pages, "no page yet"
        return pages[0]

    def call(self, method: str, **params: Any) -> Dict[str, Any]:
        """The result of the DevTools protocol command ``method`` (events that arrive meanwhile are dropped)."""
        self._next_id += 1
        ident = self._next_id
        self._ws.send(json.dumps({"id": ident, "method": method, "params": params}))
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                reply = json.loads(self._ws.recv(timeout=max(deadline - time.monotonic(), 0.0)))
            except TimeoutError as exc:
                raise RuntimeError(f"Chromium did not answer {method} within {self.timeout_s:.0f} s") from exc
            if reply.get("id") == ident:
                if "error" in reply:
                    raise RuntimeError(f"Chromium refused {method}: {reply['error'].get('message')}")
                return reply.get("result", {})

    def evaluate(self, expression: str) -> Any:
        """The value of the JavaScript ``expression`` in the page."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"the page could not evaluate {expression!r}: {result['exceptionDetails'].get('text')}")
        return result["result"].get("value")

    def open(self, url: str) -> None:
        """Go to ``url`` (``http://…`` or ``file://…``) and wait until it has loaded (its inline scripts ran, its
        images decoded); what a page fetches or draws later is for :meth:`wait_until`."""
        self.evaluate("window.__nvsmask3dLeft = true")  # marks the page left, so its readyState is not taken
        self.call("Page.navigate", url=url)

        def loaded() -> None:
            state = self.evaluate("(window.__nvsmask3dLeft ? 'still the previous page, ' : '') + document.readyState")
            assert state == "complete", f"loading ({state})"

        wait_until(loaded, self.timeout_s, what=url)

    def picture(self) -> np.ndarray:
        """The page as it shows now: [height, width, 3] uint8 RGB."""
        from PIL import Image

        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))

    def text(self) -> str:
        """The visible text of the page now (scripts and styles left out), one line per text node."""
        return html_text(self.evaluate("document.documentElement.outerHTML"))

    def wait_until(self, attempt: Callable[[], T], timeout_s: Optional[float] = None, interval_s: float = 0.25,
                   what: str = "the page") -> T:
        """:func:`wait_until` with this browser's bound."""
        return wait_until(attempt, self.timeout_s if timeout_s is None else timeout_s, interval_s, what)


def _stop(proc: subprocess.Popen) -> None:
    """End Chromium and the processes it started (its group), politely first."""
    for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=wait_s)
            break
        except subprocess.TimeoutExpired:
            continue


def save_picture(image: np.ndarray, out: Path) -> Path:
    """``image`` ([height, width, 3] uint8) as the PNG ``out``."""
    from PIL import Image

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(out)
    return out


def screenshot(url: str, out: Path, size: Tuple[int, int] = (1280, 800), timeout_s: float = WAIT_S) -> Path:
    """A PNG ``out`` of ``url``, a page that is complete once loaded (a static HTML file), at ``size`` (width,
    height)."""
    with Browser(size, timeout_s) as browser:
        browser.open(url)
        return save_picture(browser.picture(), out)


def page_text(url: str, timeout_s: float = WAIT_S) -> str:
    """The visible text of ``url``, a page that is complete once loaded, one line per text node."""
    with Browser(timeout_s=timeout_s) as browser:
        browser.open(url)
        return browser.text()


class _Text(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.parts: List[str] = []
        self._skip = 0

    def handle_starttag(self, tag, attrs) -> None:
        self._skip += tag in ("script", "style")

    def handle_endtag(self, tag) -> None:
        self._skip -= tag in ("script", "style") and self._skip > 0

    def handle_data(self, data) -> None:
        if not self._skip and data.strip():
            self.parts.append(" ".join(data.split()))


def html_text(html: str) -> str:
    """The text nodes of ``html``, one per line, whitespace collapsed; scripts and styles left out."""
    parser = _Text()
    parser.feed(html)
    return "\n".join(parser.parts)


def _tail(stderr: str, lines: int = 3) -> str:
    kept = [line for line in stderr.splitlines() if "dbus" not in line]  # containers have no session bus
    return " | ".join(kept[-lines:]) or "(no output)"
