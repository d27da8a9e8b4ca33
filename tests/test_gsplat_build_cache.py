"""benchmarks/gsplat_build_cache.py: after a reinstall of the sources, a restored build leaves ninja nothing to do.

A small C build stands in for gsplat's CUDA one (the same ninja rules torch's JIT loader writes: a depfile per
object, ``deps = gcc``), so this runs on any machine with ninja and a C compiler.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import gsplat_build_cache as cache  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("ninja") is None or shutil.which("cc") is None,
                                reason="needs ninja and a C compiler")


def _install_sources(package: Path) -> Path:
    """Write the package's sources afresh (what reinstalling a wheel does to their mtimes)."""
    csrc = package / "cuda" / "csrc"
    csrc.mkdir(parents=True, exist_ok=True)
    (csrc / "helper.h").write_text("static int twice(int x) { return 2 * x; }\n")
    (csrc / "ext.c").write_text('#include "helper.h"\nint f(int x) { return twice(x); }\n')
    return csrc


def _build(folder: Path, csrc: Path) -> None:
    folder.mkdir()
    (folder / "build.ninja").write_text(
        "rule cc\n"
        f"  command = cc -MMD -MF $out.d -fPIC -I{csrc} -c $in -o $out\n"
        "  depfile = $out.d\n"
        "  deps = gcc\n"
        "rule link\n"
        "  command = cc -shared $in -o $out\n"
        f"build ext.o: cc {csrc}/ext.c\n"
        "build ext.so: link ext.o\n"
    )
    subprocess.run(["ninja", "-C", str(folder)], check=True, capture_output=True)


def _unpack(tarball: Path, folder: Path) -> None:
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    with tarfile.open(tarball) as tar:
        tar.extractall(folder, filter="data")


def test_restore_after_a_reinstall_leaves_ninja_nothing_to_do(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(cache, "versions", lambda: {"gsplat": "test"})
    package, build, tarball = tmp_path / "site" / "gsplat", tmp_path / "build", tmp_path / "build.tgz"
    _build(build, _install_sources(package))
    cache.save(tarball, build)
    time.sleep(1.1)
    _install_sources(package)  # the fresh machine installs the wheel: sources newer than the build

    # Unpacked as archived: the objects are older than the reinstalled sources.
    _unpack(tarball, build)
    ok, why = cache.ninja_dry_run(build)
    assert not ok and "older than most recent input" in why, why
    # Unpacked and touched: now newer than the header dependencies ninja recorded, which it then distrusts.
    now = time.time()
    for path in build.rglob("*"):
        os.utime(path, (now, now))
    ok, why = cache.ninja_dry_run(build)
    assert not ok and "stored deps info out of date" in why, why

    # The tool: archive mtimes kept, sources dated 2020-01-01.
    shutil.rmtree(build)
    assert cache.restore(tarball, build, package)
    assert all(p.stat().st_mtime == cache.PAST for p in (package / "cuda" / "csrc").iterdir())
    run = subprocess.run(["ninja", "-C", str(build)], capture_output=True, text=True, check=True)
    assert "no work to do" in run.stdout, run.stdout
    assert (build / cache.STAMP).exists()


def test_save_refuses_a_folder_without_a_build(tmp_path) -> None:
    with pytest.raises(SystemExit, match="no built extension"):
        cache.save(tmp_path / "x.tgz", tmp_path)


def test_keep_after_a_reinstall_on_the_machine_that_holds_the_build(tmp_path) -> None:
    """A warm machine reinstalls the wheels: its build would be redone unless the sources are dated back."""
    package, build = tmp_path / "site" / "gsplat", tmp_path / "build"
    _build(build, _install_sources(package))
    time.sleep(1.1)
    _install_sources(package)  # pip install --upgrade again: sources newer than the objects
    ok, why = cache.ninja_dry_run(build)
    assert not ok and "older than most recent input" in why, why
    assert cache.keep(build, package)
    run = subprocess.run(["ninja", "-C", str(build)], capture_output=True, text=True, check=True)
    assert "no work to do" in run.stdout, run.stdout
    assert not cache.keep(tmp_path / "empty", package)  # no build: nothing to keep
