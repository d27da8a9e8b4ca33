"""The install: one OpenCV (cv2 is the headless build's files), and tools/check_install.py, the check `make test`
runs first, passes on this install and names what is missing in one line."""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata as metadata
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

REPO = Path(__file__).resolve().parents[2]
CHECK = REPO / "tools" / "check_install.py"
MISSING_LIBRARY = "libnvsmask3d-not-installed.so.0"
OPEN3D_NEEDS = ("error: install check: open3d (nerfstudio's ns-export and ns-process-data, the PLY tests) needs {}, "
                "which is not installed: install Debian's libusb-1.0-0 (make install does, as root or through sudo)")
OPENCV_FIX = ("make install (or: pip uninstall -y opencv-python && pip install --force-reinstall --no-deps "
              "-c constraints.txt opencv-python-headless)")


def _check(*args: str, pythonpath: str = "", env: dict = None) -> SimpleNamespace:
    """``python tools/check_install.py ARGS``: its exit status and its output lines."""
    full_env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (pythonpath, str(REPO)) if p),
                "COLUMNS": "200", **(env or {})}
    done = subprocess.run([sys.executable, str(CHECK), *args], capture_output=True, text=True, env=full_env,
                          cwd=REPO, timeout=300)
    return SimpleNamespace(code=done.returncode, lines=(done.stdout + done.stderr).splitlines(), stdout=done.stdout)


def _record_sha256(path: Path) -> str:
    return base64.urlsafe_b64encode(hashlib.sha256(path.read_bytes()).digest()).rstrip(b"=").decode()


def test_cv2_is_the_headless_opencv() -> None:
    import cv2

    headless = metadata.distribution("opencv-python-headless")
    # No other installed distribution ships cv2 (nerfstudio's nuscenes-devkit pulls opencv-python).
    owners = sorted(d.metadata["Name"] for d in metadata.distributions()
                    if any(str(f) == "cv2/__init__.py" for f in d.files or ()))
    assert owners == ["opencv-python-headless"]
    # The cv2 Python imports is the headless distribution's, byte for byte as its RECORD lists them.
    assert Path(cv2.__file__).resolve() == Path(headless.locate_file("cv2/__init__.py")).resolve()
    recorded = [f for f in headless.files if str(f).startswith("cv2/") and f.hash is not None]
    assert len(recorded) > 10 and any(str(f).endswith(".so") for f in recorded)
    assert [str(f) for f in recorded if _record_sha256(Path(headless.locate_file(f))) != f.hash.value] == []
    assert cv2.__version__ == ".".join(headless.version.split(".")[:3])


def test_the_install_check_passes_on_this_install(chromium: str) -> None:
    done = _check("--browser", env={"CI": "true"})
    version = metadata.version("opencv-python-headless")
    assert (done.code, done.lines) == (0, [f"install check: ok (libusb-1.0.so.0, cv2 from opencv-python-headless "
                                          f"{version}, chromium)"])
    assert _check("--missing-packages", "--browser").stdout == "\n"  # nothing for make install to apt-get


def test_a_missing_library_is_one_line_and_its_debian_package() -> None:
    faked = ("--libraries.libusb-1.0-0", MISSING_LIBRARY)
    done = _check(*faked)
    assert (done.code, done.lines) == (1, [OPEN3D_NEEDS.format(MISSING_LIBRARY)])
    # What make install hands to apt-get.
    assert _check(*faked, "--missing-packages").stdout == "libusb-1.0-0\n"


def test_chromium_missing_fails_only_under_ci(tmp_path: Path) -> None:
    no_browser = {"NVSMASK3D_CHROMIUM": str(tmp_path / "no-chromium")}
    line = ("the screenshot tests need Chromium, which is not installed: install Debian's chromium fonts-dejavu-core "
            "(make install-test does) or set NVSMASK3D_CHROMIUM")
    done = _check("--browser", env={**no_browser, "CI": "true"})
    assert (done.code, done.lines) == (1, [f"error: install check: {line}"])
    done = _check("--browser", env={**no_browser, "CI": ""})
    assert (done.code, done.lines) == (0, [f"install check: {line}; they skip", "install check: ok (libusb-1.0.so.0, "
                                           f"cv2 from opencv-python-headless {_headless()})"])
    assert _check("--browser", "--missing-packages", env=no_browser).stdout == "chromium fonts-dejavu-core\n"


def _fake_site(root: Path, dist_name: str = None, cv2_module: bool = False) -> Path:
    """A folder for PYTHONPATH holding a second OpenCV's metadata (it ships cv2) or a stray ``cv2`` package."""
    root.mkdir()
    if dist_name:
        info = root / f"{dist_name.replace('-', '_')}-9.9.9.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist_name}\nVersion: 9.9.9\n")
        (info / "RECORD").write_text("cv2/__init__.py,,\n")
    if cv2_module:
        (root / "cv2").mkdir()
        (root / "cv2" / "__init__.py").write_text("raise ImportError('not OpenCV')\n")
    return root


@pytest.mark.parametrize("case", ["second OpenCV", "stray cv2"])
def test_a_wrong_cv2_is_one_line(case: str, tmp_path: Path) -> None:
    if case == "second OpenCV":
        site = _fake_site(tmp_path / "site", dist_name="opencv-python")
        reason = f"opencv-python 9.9.9 ships cv2 too, beside opencv-python-headless {_headless()}"
    else:
        site = _fake_site(tmp_path / "site", cv2_module=True)
        init = Path(metadata.distribution("opencv-python-headless").locate_file("cv2/__init__.py")).resolve()
        reason = f"cv2 is imported from {site / 'cv2' / '__init__.py'}, not from opencv-python-headless's {init}"
    before = _checksums(site)
    done = _check(pythonpath=str(site))
    assert (done.code, done.lines) == (1, [f"error: install check: {reason}: {OPENCV_FIX}"])
    assert _checksums(site) == before  # the check reads, it changes nothing


def _headless() -> str:
    return metadata.version("opencv-python-headless")


def _checksums(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}
