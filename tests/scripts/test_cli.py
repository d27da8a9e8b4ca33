"""The `nvsmask3d` console script: subcommands, --help, the ap command and one-line user errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nvsmask3d.data.benchmark_io import write_ids, write_predictions
from nvsmask3d.eval.ap import ScenePredictions

EXE = Path(sys.executable).parent / "nvsmask3d"


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(EXE), *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_help_lists_subcommands(tmp_path: Path) -> None:
    out = _run("--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    for name in ("demo-scene", "demo", "ap"):
        assert name in out.stdout
    out = _run("ap", "--help", cwd=tmp_path)
    assert out.returncode == 0 and "--pred-path" in out.stdout and "--classes" in out.stdout


def test_eval_help_names_the_protocol_options_and_what_the_paper_does(tmp_path: Path) -> None:
    out = _run("eval", "--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    text = " ".join(out.stdout.replace("│", " ").split())
    for flag in ("--confidence", "--drop-occluded-views", "--min-mask-pixels", "--sam-rounds",
                 "--sam-points-per-round", "--save-prompts"):
        assert flag in text, flag
    assert "{one,softmax,cosine}" in text
    assert "The paper keeps every interpolated view whose object renders at all" in text
    assert "as the authors and OpenMask3D write it" in text


def test_ap_scores_saved_predictions(tmp_path: Path) -> None:
    # Two chairs (Replica id 20) of 150 points each; predictions equal to the ground truth.
    n = 400
    gt = np.zeros(n, dtype=np.int64)
    gt[:150] = 20 * 1000 + 1
    gt[150:300] = 20 * 1000 + 2
    write_ids(tmp_path / "gt" / "scene0.txt", gt)
    preds = ScenePredictions.from_list([(gt == 20001, 20, 0.9), (gt == 20002, 20, 0.8)], n)
    write_predictions(tmp_path / "pred", "scene0", preds)
    out = _run("ap", "--pred-path", str(tmp_path / "pred"), "--gt-path", str(tmp_path / "gt"), "--classes", "replica",
               "--output", str(tmp_path / "results.json"), cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["AP"] == 1.0 and results["AP50"] == 1.0 and results["AP25"] == 1.0
    assert results["per_class"]["chair"]["AP"] == 1.0


def test_user_error_is_one_line_exit_2(tmp_path: Path) -> None:
    out = _run("ap", "--pred-path", str(tmp_path / "nope"), "--gt-path", str(tmp_path / "gt"), cwd=tmp_path)
    assert out.returncode == 2
    text = (out.stdout + out.stderr).strip()
    assert "Traceback" not in text
    assert "error:" in text and str(tmp_path / "gt") in text
    assert len(text.splitlines()) == 1


def test_prompts_command_writes_contact_sheets(tiny_trained_demo, tmp_path: Path) -> None:
    """`nvsmask3d prompts --load-config <run> --save-prompts DIR` writes one PNG per proposal."""
    from PIL import Image

    _, config_path = tiny_trained_demo
    out = _run("prompts", "--load-config", str(config_path), "--save-prompts", str(tmp_path / "sheets"),
               "--max-proposals", "3", "--top-k", "4", cwd=config_path.parent)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    sheets = sorted((tmp_path / "sheets").glob("proposal_*.png"))
    assert len(sheets) == 3
    for sheet in sheets:
        with Image.open(sheet) as im:
            assert im.format == "PNG" and im.width > 100 and im.height > 100


def test_clip_settings_are_one_nested_config_and_the_flat_flags_are_refused(tmp_path: Path) -> None:
    """`--clip.model` etc. (the nested ClipConfig); the flat `--clip-model` spelling of earlier drafts is refused."""
    import tyro

    from nvsmask3d.scripts.cli import Commands
    from nvsmask3d.scripts.eval import Eval
    from nvsmask3d.scripts.query import Query
    from nvsmask3d.settings.clip_options import ClipConfig

    ckpt = tmp_path / "w.pt"
    nested = ["eval", "--load-config", "a.yml", "--clip.model", "ViT-B-32", "--clip.checkpoint", str(ckpt),
              "--clip.precision", "fp32", "--top-k", "3"]
    flat = ["eval", "--load-config", "a.yml", "--clip-model", "ViT-B-32", "--top-k", "3"]
    command = tyro.cli(Commands, args=nested)
    assert isinstance(command, Eval)
    assert command.clip == ClipConfig(model="ViT-B-32", checkpoint=ckpt, precision="fp32")
    assert command.settings.top_k == 3
    with pytest.raises(SystemExit):
        tyro.cli(Commands, args=flat)
    query = tyro.cli(Commands, args=["query", "--load-config", "a.yml", "--text", "a chair",
                                     "--clip.pretrained", "None"])
    assert isinstance(query, Query) and query.clip.pretrained is None and query.clip.model == "ViT-L-14-336"
    assert tyro.cli(Commands, args=["demo", "--offline-clip-model", "ViT-B-16"]).offline_clip_model == "ViT-B-16"
