"""Keep gsplat's JIT-compiled CUDA extension between machines, so a fresh machine does not rebuild it.

gsplat 1.4.0 ships CUDA sources and compiles them with ``torch.utils.cpp_extension.load`` (ninja) on first use,
into ``$TORCH_EXTENSIONS_DIR/py<ver>_cu<ver>/gsplat_cuda`` (minutes on an H100). ``save`` packs that folder into a
tarball; ``restore`` unpacks it on a new machine *after* gsplat is installed and makes ninja see it as up to date.

Why restoring the folder alone is not enough: ninja rebuilds a target when an input is newer than the output
*or* newer than the output's mtime recorded in the folder's ``.ninja_log``. Installing the wheel again writes
gsplat's sources with the install time, later than both, so touching the restored objects does not help: the log
still holds the first build's times (``ninja -d explain`` says "recorded mtime of ... older than most recent
input"). Touching the objects is even harmful: ninja then finds them newer than the header dependencies it
recorded in ``.ninja_deps`` and treats those as stale. ``restore`` therefore unpacks the folder with its
original mtimes and sets the mtimes of gsplat's installed CUDA sources and headers to a fixed past time
(2020-01-01), so every input is older than every recorded and on-disk output time. It ends with ``ninja -n`` (a dry run) and says whether any work is left. The build is only valid for
the same gsplat, torch, CUDA and Python versions (the folder name holds the last two; the tarball records all).

    python benchmarks/gsplat_build_cache.py save TARBALL       # after the first build
    python benchmarks/gsplat_build_cache.py restore TARBALL    # on a fresh machine, after installing gsplat
    python benchmarks/gsplat_build_cache.py check              # dry run: would ninja rebuild? (and why)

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
from typing import Dict, Tuple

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

    meta = gsplat_dir().parent.glob("gsplat-*.dist-info")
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


def save(tarball: Path) -> None:
    folder = build_dir()
    if not (folder / f"{NAME}.so").exists():
        raise SystemExit(f"no built {NAME}.so in {folder}: run something that uses gsplat first")
    tarball.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(tarball, "w:gz") as tar:
        for path in sorted(folder.iterdir()):
            if path.name != "lock":
                tar.add(path, arcname=path.name)
        blob = json.dumps(versions()).encode()
        info = tarfile.TarInfo(STAMP)
        info.size, info.mtime = len(blob), int(time.time())
        tar.addfile(info, io.BytesIO(blob))
    print(f"saved {folder} -> {tarball} ({tarball.stat().st_size / 1e6:.1f} MB), {versions()}")


def restore(tarball: Path) -> bool:
    folder = build_dir()
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(tarball) as tar:
        tar.extractall(folder, filter="data")
    stamp = folder / STAMP
    saved = json.loads(stamp.read_text()) if stamp.exists() else {}
    if saved and saved != versions():
        print(f"[warning] the build was made with {saved}, this machine has {versions()}: it will be rebuilt")
    n = age_sources(gsplat_dir())
    ok, why = ninja_dry_run(folder)
    print(f"restored {tarball} -> {folder}; {n} gsplat sources dated 2020-01-01; ninja: "
          f"{'up to date' if ok else 'WOULD REBUILD'}")
    if not ok:
        print(why[:2000])
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("action", choices=["save", "restore", "check"])
    ap.add_argument("tarball", nargs="?", type=Path)
    args = ap.parse_args()
    if args.action == "check":
        ok, why = ninja_dry_run(build_dir())
        print(f"{build_dir()}: {'up to date' if ok else 'would rebuild'}\n{why[:2000]}")
        sys.exit(0 if ok else 1)
    if args.tarball is None:
        ap.error(f"{args.action} needs TARBALL")
    if args.action == "save":
        save(args.tarball)
    else:
        sys.exit(0 if restore(args.tarball) else 1)


if __name__ == "__main__":
    main()
