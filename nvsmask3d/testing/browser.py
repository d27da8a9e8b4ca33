"""Headless Chromium for screenshot tests: a picture of a page (the viewer, the benchmark report) and its text.

Chromium runs as a command (``--headless``, software WebGL through SwiftShader, so it works without a GPU or a
display). ``--virtual-time-budget`` lets the page run its scripts and, for the viewer, connect its websocket and draw
the scene before the picture is taken. The binary is ``$NVSMASK3D_CHROMIUM`` or the first of ``chromium``,
``chromium-browser``, ``google-chrome`` on the PATH; ``make install-test`` installs Debian's ``chromium``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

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
)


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


def _run(args: Sequence[str], timeout_s: float) -> subprocess.CompletedProcess:
    binary = find_chromium()
    if binary is None:
        raise FileNotFoundError("no Chromium found (install Debian's chromium, or set NVSMASK3D_CHROMIUM)")
    # A profile of its own per call: two tests never share Chromium's lock file or cache.
    with tempfile.TemporaryDirectory(prefix="nvsmask3d-chromium-") as profile:
        return subprocess.run([binary, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                              text=True, timeout=timeout_s, check=False)


def screenshot(url: str, out: Path, size: Tuple[int, int] = (1280, 800), budget_ms: int = 8000,
               timeout_s: float = 120.0) -> Path:
    """A PNG of ``url`` (``http://…`` or ``file://…``) at ``size`` (width, height), taken after ``budget_ms`` of
    the page's (virtual) time. Raises RuntimeError, with Chromium's last lines, when no picture was written."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)
    done = _run([f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
                 f"--screenshot={out}", url], timeout_s)
    if not out.is_file():
        raise RuntimeError(f"Chromium wrote no screenshot of {url}: {_tail(done.stderr)}")
    return out


def page_dom(url: str, budget_ms: int = 4000, timeout_s: float = 120.0) -> str:
    """The page's DOM as HTML after its scripts ran for ``budget_ms``."""
    done = _run([f"--virtual-time-budget={budget_ms}", "--dump-dom", url], timeout_s)
    if done.returncode != 0 or not done.stdout.strip():
        raise RuntimeError(f"Chromium dumped no page for {url}: {_tail(done.stderr)}")
    return done.stdout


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


def page_text(url: str, budget_ms: int = 4000, timeout_s: float = 120.0) -> str:
    """The visible text of the page after its scripts ran (scripts and styles left out), one line per text node."""
    parser = _Text()
    parser.feed(page_dom(url, budget_ms, timeout_s))
    return "\n".join(parser.parts)


def _tail(stderr: str, lines: int = 3) -> str:
    kept = [line for line in stderr.splitlines() if "dbus" not in line]  # containers have no session bus
    return " | ".join(kept[-lines:]) or "(no output)"
