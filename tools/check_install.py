"""Is this machine's install complete? One line per problem, exit status 1; one ``install check: ok`` line otherwise.

    .venv/bin/python tools/check_install.py                    # the system libraries and the one OpenCV
    .venv/bin/python tools/check_install.py --browser          # also the screenshot tests' Chromium (make test)
    .venv/bin/python tools/check_install.py --missing-packages # only the Debian packages to install (make install)

It checks what pip cannot: the shared libraries that installed wheels load (open3d, which nerfstudio's ``ns-export``
and ``ns-process-data`` and the PLY tests import, needs ``libusb-1.0.so.0``), and that ``cv2`` is the headless
OpenCV build: nerfstudio pulls ``opencv-python`` too (through nuscenes-devkit), and whichever of the two was installed
last owns the ``cv2`` files. It imports neither cv2 nor open3d (a broken one would crash it).
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.metadata as metadata
import importlib.util
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import tyro

from nvsmask3d.console import CONSOLE, print_error, print_warning

LIBRARIES: Dict[str, str] = {"libusb-1.0-0": "libusb-1.0.so.0"}
"""Debian package → the shared library of it that an installed wheel loads (open3d: libusb)."""
NEEDED_BY: Dict[str, str] = {"libusb-1.0-0": "open3d (nerfstudio's ns-export and ns-process-data, the PLY tests)"}
"""Debian package → what fails without it."""
BROWSER_PACKAGES = ("chromium", "fonts-dejavu-core")
"""Debian packages of the screenshot tests' headless Chromium (and a font for its text)."""
OPENCV = "opencv-python-headless"
"""The OpenCV distribution that must own ``cv2`` (nerfstudio pins it)."""
OPENCV_FIX = "make install (or: pip uninstall -y opencv-python && pip install --force-reinstall --no-deps " \
             "-c constraints.txt opencv-python-headless)"


@dataclass
class CheckInstall:
    """Check the system libraries, the one OpenCV and (with --browser) Chromium; one line per problem."""

    browser: bool = False
    """Also the headless Chromium of the screenshot tests: an error under CI=true, a warning elsewhere (the tests
    skip without it)."""
    missing_packages: bool = False
    """Print only the Debian packages to install, space-separated (nothing when none is missing), and exit 0."""
    libraries: Dict[str, str] = field(default_factory=lambda: dict(LIBRARIES))
    """Debian package → the shared library to load from it (``--libraries.libusb-1.0-0 SONAME`` names another)."""

    def main(self) -> int:
        missing = [package for package, soname in self.libraries.items() if not _loads(soname)]
        no_browser = self.browser and _chromium() is None
        if self.missing_packages:
            print(" ".join(missing + (list(BROWSER_PACKAGES) if no_browser else [])))
            return 0
        problems = [f"{NEEDED_BY.get(p, p)} needs {self.libraries[p]}, which is not installed: install Debian's "
                    f"{p} (make install does, as root or through sudo)" for p in missing]
        opencv = _opencv_problem()
        if opencv:
            problems.append(f"{opencv}: {OPENCV_FIX}")
        browser_line = ("the screenshot tests need Chromium, which is not installed: install Debian's "
                        f"{' '.join(BROWSER_PACKAGES)} (make install-test does) or set NVSMASK3D_CHROMIUM")
        if no_browser and os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            problems.append(browser_line)
        for line in problems:
            print_error(f"install check: {line}")
        if problems:
            return 1
        if no_browser:
            print_warning(f"install check: {browser_line}; they skip")
        checked = [*self.libraries.values(), f"cv2 from {OPENCV} {metadata.version(OPENCV)}"]
        if self.browser and not no_browser:
            checked.append("chromium")
        CONSOLE.print(f"install check: ok ({', '.join(checked)})", soft_wrap=True, highlight=False)
        return 0


def _loads(soname: str) -> bool:
    """Whether the dynamic loader finds and loads the shared library ``soname``, as a wheel's extension would."""
    try:
        ctypes.CDLL(soname)
    except OSError:
        return False
    return True


def _chromium() -> Optional[str]:
    from nvsmask3d.testing.browser import find_chromium

    return find_chromium()


def _opencv_problem() -> Optional[str]:
    """Why ``cv2`` is not :data:`OPENCV`'s, or None: the distribution is installed, no other installed distribution
    ships ``cv2``, ``import cv2`` finds its files, and every file it recorded is unchanged (its RECORD hashes)."""
    try:
        dist = metadata.distribution(OPENCV)
    except metadata.PackageNotFoundError:
        return f"{OPENCV} is not installed"
    others = sorted({f"{d.metadata['Name']} {d.version}" for d in metadata.distributions()
                     if d.metadata["Name"] != OPENCV and _ships_cv2(d)})
    if others:
        return f"{' and '.join(others)} {'ships' if len(others) == 1 else 'ship'} cv2 too, beside {OPENCV} {dist.version}"
    spec = importlib.util.find_spec("cv2")
    init = Path(dist.locate_file("cv2/__init__.py")).resolve()
    if spec is None or spec.origin is None:
        return f"cv2 is not importable although {OPENCV} {dist.version} is installed"
    if Path(spec.origin).resolve() != init:
        return f"cv2 is imported from {spec.origin}, not from {OPENCV}'s {init}"
    changed = _changed_files(dist)
    if changed:
        return f"cv2's {changed[0]} is not {OPENCV} {dist.version}'s ({len(changed)} file(s) overwritten)"
    return None


def _ships_cv2(dist: metadata.Distribution) -> bool:
    return any(str(f) == "cv2/__init__.py" for f in dist.files or ())


def _changed_files(dist: metadata.Distribution) -> List[str]:
    """The files of ``dist``'s ``cv2`` whose sha256 differs from its RECORD (another OpenCV wrote over them)."""
    changed = []
    for record in dist.files or ():
        if not str(record).startswith("cv2/") or record.hash is None or record.hash.mode != "sha256":
            continue
        path = Path(dist.locate_file(record))
        digest = hashlib.sha256()
        try:
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    digest.update(block)
        except FileNotFoundError:
            changed.append(str(record))
            continue
        # RECORD holds the urlsafe base64 digest without padding.
        if _record_digest(digest.digest()) != record.hash.value:
            changed.append(str(record))
    return changed


def _record_digest(raw: bytes) -> str:
    import base64

    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode("ascii")


if __name__ == "__main__":
    sys.exit(tyro.cli(CheckInstall).main())
