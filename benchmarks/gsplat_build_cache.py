"""Keep gsplat's JIT-compiled CUDA extension between machines, so a fresh machine does not rebuild it.

gsplat 1.4.0 ships CUDA sources and compiles them with ``torch.utils.cpp_extension.load`` (ninja) on first use,
into ``$TORCH_EXTENSIONS_DIR/py<ver>_cu<ver>/gsplat_cuda`` (minutes on an H100). ``save`` packs that folder into a
tarball; ``restore`` unpacks it on a new machine *after* gsplat is installed and makes ninja see it as up to date.

Why restoring the folder alone is not enough (ninja 1.11, seen with ``ninja -n -d explain`` on a torch JIT build):
installing the wheel again writes gsplat's sources with the install time, so ninja finds every object "older than
most recent input" and rebuilds. Touching the restored files afterwards does not help either: ninja then finds
the objects newer than the header dependencies it recorded in ``.ninja_deps`` ("stored deps info out of date") and
rebuilds too; that holds even with old sources. ``restore`` therefore unpacks the folder with its original mtimes
(``save`` stores them in whole seconds, rounded down: never later than ninja's records) and sets the mtimes of
gsplat's installed CUDA sources and headers to a fixed past time (2020-01-01), so every input is older than every
output and the recorded dependencies still match. It ends with a dry run (``ninja -n``)
and says whether any work is left. The build is only valid for the same gsplat, torch, CUDA and Python versions
(the folder name holds the last two; the tarball records all four).

    python benchmarks/gsplat_build_cache.py save TARBALL       # after the first build
    python benchmarks/gsplat_build_cache.py restore TARBALL    # on a fresh machine, after installing gsplat
    python benchmarks/gsplat_build_cache.py check              # dry run: would ninja rebuild? (and why)
    python benchmarks/gsplat_build_cache.py keep               # after reinstalling gsplat where its build is
                                                               # already (a warm machine): date the sources again

``keep`` is for the machine that still holds the build: reinstalling the wheels there (``pip install --upgrade``)
writes gsplat's sources anew, and the next use rebuilds for minutes (seen on an H100: 383 s) unless the sources are
dated back again.

Importing gsplat is never needed here (the import itself would start the build).
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import json
import os
import subprocess
import sys
import tarfile
import time
from pathlib import Path
from typing import Dict, Optional, Tuple

NAME = "gsplat_cuda"
PAST = time.mktime((2020, 1, 1, 0, 0, 0, 0, 0, -1))
STAMP = "gsplat_build_cache.json"


def gsplat_dir() -> Path:
    """The installed gsplat package folder (found without importing it)."""
    spec = importlib.util.find_spec("gsplat")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("gsplat is not installed")
    return Path(list(spec.submodule_search_locations)[0])


def build_dir() -> Path:
    """Where torch's JIT loader builds gsplat (honours TORCH_EXTENSIONS_DIR)."""
    from torch.utils.cpp_extension import _get_build_directory

    return Path(_get_build_directory(NAME, verbose=False))


def versions() -> Dict[str, str]:
    import torch

    spec = importlib.util.find_spec("gsplat")
    where = Path(list(spec.submodule_search_locations)[0]).parent if spec and spec.submodule_search_locations else None
    meta = where.glob("gsplat-*.dist-info") if where else []
    gs = next((p.name[len("gsplat-"):-len(".dist-info")] for p in meta), "unknown")
    return {"gsplat": gs, "torch": torch.__version__, "cuda": str(torch.version.cuda),
            "python": f"{sys.version_info.major}.{sys.version_info.minor}"}


def ninja_dry_run(folder: Path) -> Tuple[bool, str]:
    """(up to date, ninja's explanation) for the build folder."""
    if not (folder / "build.ninja").exists():
        return False, "no build.ninja"
    out = subprocess.run(["ninja", "-C", str(folder), "-n", "-d", "explain"], capture_output=True, text=True)
    text = (out.stdout + out.stderr).strip()
    return "no work to do" in text, text


def age_sources(package: Path) -> int:
    """Set the mtimes of gsplat's CUDA sources and headers (the build's inputs) to :data:`PAST`; returns count."""
    n = 0
    for path in (package / "cuda" / "csrc").rglob("*"):
        if path.is_file():
            os.utime(path, (PAST, PAST))
            n += 1
    return n


def save(tarball: Path, folder: Optional[Path] = None) -> None:
    """Pack the build folder (default: gsplat's) into ``tarball``, with the versions it was built with."""
    folder = build_dir() if folder is None else Path(folder)
    if not any(folder.glob("*.so")):
        raise SystemExit(f"no built extension in {folder}: run something that uses gsplat first")
    tarball.parent.mkdir(parents=True, exist_ok=True)
    def whole_seconds(info: tarfile.TarInfo) -> tarfile.TarInfo:
        # Whole seconds, rounded down: a pax float mtime can come back a few hundred ns LATER than the original,
        # and an object newer than its recorded dependencies is rebuilt.
        info.mtime = int(info.mtime)
        return info

    with tarfile.open(tarball, "w:gz") as tar:
        for path in sorted(folder.iterdir()):
            if path.name != "lock":
                tar.add(path, arcname=path.name, filter=whole_seconds)
        blob = json.dumps(versions()).encode()
        info = tarfile.TarInfo(STAMP)
        info.size, info.mtime = len(blob), int(time.time())
        tar.addfile(info, io.BytesIO(blob))
    print(f"saved {folder} -> {tarball} ({tarball.stat().st_size / 1e6:.1f} MB), {versions()}")


def restore(tarball: Path, folder: Optional[Path] = None, package: Optional[Path] = None) -> bool:
    """Unpack ``tarball`` into the build folder (default: gsplat's), date the package's sources (default: the
    installed gsplat's) 2020-01-01, and return whether ninja now finds nothing to do."""
    folder = build_dir() if folder is None else Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(tarball) as tar:
        tar.extractall(folder, filter="data")  # keeps the archive's mtimes
    stamp = folder / STAMP
    saved = json.loads(stamp.read_text()) if stamp.exists() else {}
    if saved and saved != versions():
        print(f"[warning] the build was made with {saved}, this machine has {versions()}: it will be rebuilt")
    n = age_sources(gsplat_dir() if package is None else Path(package))
    ok, why = ninja_dry_run(folder)
    print(f"restored {tarball} -> {folder}; {n} sources dated 2020-01-01; ninja: "
          f"{'up to date' if ok else 'WOULD REBUILD'}")
    if not ok:
        print(why[:2000])
    return ok


def keep(folder: Optional[Path] = None, package: Optional[Path] = None) -> bool:
    """Date the installed gsplat's sources 2020-01-01 so that the build already in ``folder`` (default: gsplat's)
    stays up to date after a reinstall; whether ninja now finds nothing to do (False also when there is no build)."""
    folder = build_dir() if folder is None else Path(folder)
    if not any(folder.glob("*.so")):
        print(f"no build in {folder}: nothing to keep")
        return False
    n = age_sources(gsplat_dir() if package is None else Path(package))
    ok, why = ninja_dry_run(folder)
    print(f"kept {folder}; {n} sources dated 2020-01-01; ninja: {'up to date' if ok else 'WOULD REBUILD'}")
    if not ok:
        print(why[:2000])
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("action", choices=["save", "restore", "check", "keep"])
    ap.add_argument("tarball", nargs="?", type=Path)
    args = ap.parse_args()
    if args.action == "check":
        ok, why = ninja_dry_run(build_dir())
        print(f"{build_dir()}: {'up to date' if ok else 'would rebuild'}\n{why[:2000]}")
        sys.exit(0 if ok else 1)
    if args.action == "keep":
        sys.exit(0 if keep() else 1)
    if args.tarball is None:
        ap.error(f"{args.action} needs TARBALL")
    if args.action == "save":
        save(args.tarball)
    else:
        sys.exit(0 if restore(args.tarball) else 1)


if __name__ == "__main__":
    main()
