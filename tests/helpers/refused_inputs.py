"""What a refused input must leave: ``ns-train nvsmask3d`` run as a real process, its one ``error:`` line, and
checksums of the user's folders (byte-identical before and after)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path
from typing import Dict

REPO = Path(__file__).resolve().parents[2]


def ns_train(out: Path, dataparser_args, top_args=()) -> subprocess.CompletedProcess:
    """``ns-train nvsmask3d [top_args] <dataparser_args>`` (CPU, 2 steps, torch rasterizer) as a real process with
    this checkout first on the path, run from ``out``'s parent; ``dataparser_args`` starts with the dataparser."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "COLUMNS": "400",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [str(Path(sys.executable).with_name("ns-train")), "nvsmask3d", "--machine.device-type", "cpu", "--vis",
         "tensorboard", "--output-dir", str(out), "--max-num-iterations", "2", "--pipeline.model.rasterizer", "torch",
         *map(str, top_args), *map(str, dataparser_args)],
        capture_output=True, text=True, env=env, timeout=600, cwd=out.parent,
    )


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    """The one ``error:`` line of a process that exited 2 without a traceback."""
    text = proc.stdout + proc.stderr
    assert proc.returncode == 2, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, errors
    return errors[0]


def tree_digest(folder: Path) -> Dict[str, str]:
    """sha256 of every file under ``folder`` (links as their target path), by relative path."""
    out = {}
    for path in sorted(Path(folder).rglob("*")):
        key = str(path.relative_to(folder))
        if path.is_symlink():
            out[key] = "link:" + os.readlink(path)
        elif path.is_file():
            out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out
