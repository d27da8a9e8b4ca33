"""The `nvsmask3d` command starts without torch, nerfstudio or open_clip: its --help, every subcommand's --help
and the ap command import only the options (each check runs in a fresh interpreter, which sees what an import
really pulls in)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import List

import numpy as np
import pytest

from nvsmask3d.data.benchmark_io import write_ids, write_predictions
from nvsmask3d.eval.ap import ScenePredictions

HEAVY = ("torch", "nerfstudio", "open_clip")
SUBCOMMANDS = ("demo-scene", "demo", "eval", "export", "query", "prompts", "benchmark", "ap")

#: Runs the command in-process on the given arguments, then prints the heavy modules it imported as JSON on the last
#: line (``--help`` ends in SystemExit 0, which is caught).
PROBE = """
import json, sys
from nvsmask3d.scripts.cli import Commands, run
import tyro
args = json.loads(sys.argv[1])
if args is not None:
    try:
        run(tyro.cli(Commands, args=list(args)))
    except SystemExit as exc:
        assert exc.code in (0, None), exc.code
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {heavy})))
""".format(heavy=set(HEAVY))


def _heavy_modules_of(args, cwd: Path) -> List[str]:
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps(args)], cwd=cwd, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_importing_the_command_imports_no_torch(tmp_path: Path) -> None:
    assert _heavy_modules_of(None, tmp_path) == []


@pytest.mark.parametrize("args", [["--help"], *([name, "--help"] for name in SUBCOMMANDS)], ids=" ".join)
def test_help_imports_no_torch(args: List[str], tmp_path: Path) -> None:
    assert _heavy_modules_of(args, tmp_path) == []


def test_ap_imports_no_torch(tmp_path: Path) -> None:
    gt = np.zeros(200, dtype=np.int64)
    gt[:100] = 20 * 1000 + 1
    write_ids(tmp_path / "gt" / "scene0.txt", gt)
    write_predictions(tmp_path / "pred", "scene0", ScenePredictions.from_list([(gt == 20001, 20, 0.9)], gt.size))
    args = ["ap", "--pred-path", "pred", "--gt-path", "gt", "--output", "results.json"]
    assert _heavy_modules_of(args, tmp_path) == []
    assert json.loads((tmp_path / "results.json").read_text())["AP"] == 1.0
