"""Benchmark: start-up of the ``nvsmask3d`` command (``--help``, ``ap --help``, and ``ap`` on one tiny scene).

Each command runs ``--repeats`` times in a fresh interpreter (the console script next to this Python, else
``python -m nvsmask3d.scripts.cli``); the table shows the median wall time and the heavy packages that command
imported (from one extra ``python -X importtime`` run), next to ``python -c "import torch"`` for scale. The ap
case is 2000 points with one predicted instance, written to a temporary folder.

    python benchmarks/startup.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Sequence

import numpy as np
from rich.table import Table

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.benchmark_io import write_ids, write_predictions
from nvsmask3d.eval.ap import ScenePredictions

HEAVY = ("torch", "nerfstudio", "open_clip", "gsplat", "scipy", "matplotlib")
"""Packages worth naming when a command imports them (the first three must stay out of --help and ap)."""


def command_prefix() -> List[str]:
    """How to start ``nvsmask3d``: the installed console script, else the cli module."""
    script = Path(sys.executable).parent / "nvsmask3d"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "nvsmask3d.scripts.cli"]


def write_tiny_case(folder: Path) -> List[str]:
    """One scene's ground truth and predictions under ``folder``; returns the ap arguments that score them."""
    gt = np.zeros(2000, dtype=np.int64)
    gt[:500] = 20 * 1000 + 1
    write_ids(folder / "gt" / "scene0.txt", gt)
    write_predictions(folder / "pred", "scene0", ScenePredictions.from_list([(gt == 20001, 20, 0.9)], gt.size))
    return ["ap", "--pred-path", str(folder / "pred"), "--gt-path", str(folder / "gt")]


def median_seconds(argv: Sequence[str], repeats: int, cwd: Path) -> float:
    """Median wall time of ``argv`` over ``repeats`` runs (each must exit 0)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(list(argv), cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def heavy_imports(python_args: Sequence[str], cwd: Path) -> List[str]:
    """The :data:`HEAVY` packages ``python -X importtime <python_args>`` imports."""
    out = subprocess.run([sys.executable, "-X", "importtime", *python_args], cwd=cwd, capture_output=True, text=True,
                         check=True)
    names = {line.rsplit("|", 1)[-1].strip().split(".")[0] for line in out.stderr.splitlines()
             if line.startswith("import time:")}
    return [h for h in HEAVY if h in names]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="nvsmask3d-startup-"))
    try:
        ap_args = write_tiny_case(folder)
        cases = {"nvsmask3d --help": ["--help"], "nvsmask3d ap --help": ["ap", "--help"], "nvsmask3d ap (tiny)": ap_args}
        table = Table(title=f"Start-up, median of {args.repeats} fresh interpreters")
        for col in ("command", "seconds", "heavy imports"):
            table.add_column(col)
        for name, cli_args in cases.items():
            seconds = median_seconds([*command_prefix(), *cli_args], args.repeats, folder)
            heavy = heavy_imports(["-m", "nvsmask3d.scripts.cli", *cli_args], folder)
            table.add_row(name, f"{seconds:.2f}", ", ".join(heavy) or "none")
        torch_args = ["-c", "import torch"]
        seconds = median_seconds([sys.executable, *torch_args], args.repeats, folder)
        table.add_row('python -c "import torch"', f"{seconds:.2f}", ", ".join(heavy_imports(torch_args, folder)))
        CONSOLE.print(table)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
