"""What a user sees: ``nvsmask3d eval`` run as a user runs it (a process of its own, no pytest warning filters)
prints no warning line, and the entry points silence exactly the known third-party deprecations."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import pytest
from helpers.benchmark_inputs import clip_args, run_cli, write_tiny_clip


def test_the_filters_silence_exactly_the_known_deprecations() -> None:
    from nvsmask3d.quiet import quiet_known_warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        quiet_known_warnings()
        warnings.warn("`torch.jit.script` is deprecated. Please switch to `torch.compile` or `torch.export`.",
                      FutureWarning, stacklevel=1)
        warnings.warn("`torch.cuda.amp.custom_fwd(args...)` is deprecated. Please use ...", FutureWarning,
                      stacklevel=1)
        warnings.warn("`torch.cuda.amp.GradScaler(args...)` is deprecated. Please use ...", FutureWarning,
                      stacklevel=1)
        warnings.warn("something else is deprecated", FutureWarning, stacklevel=1)
        warnings.warn("`torch.jit.script` is deprecated", UserWarning, stacklevel=1)  # another category: shown
    assert [str(w.message) for w in caught] == ["something else is deprecated", "`torch.jit.script` is deprecated"]


def test_ns_train_quits_when_training_completes() -> None:
    from nvsmask3d.method_configs import nvsmask3d_method

    assert nvsmask3d_method.config.viewer.quit_on_train_completion is True


@pytest.mark.slow
def test_eval_as_a_user_runs_it_prints_no_warning(tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    tiny_clip = clip_args(write_tiny_clip(tmp_path / "clip"))  # files: the process registers nothing
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}  # Python's own defaults, as a user has
    proc = run_cli(["eval", "--load-config", str(config_path), "--top-k", "4", *tiny_clip, "--output",
                    str(tmp_path / "results.json")], cwd=tmp_path, env=env)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    lines = (proc.stdout + proc.stderr).splitlines()
    assert not [line for line in lines if "Warning:" in line], "\n".join(lines)


def test_training_in_process_as_a_user_runs_it_prints_no_warning(tiny_demo_root: Path, tmp_path: Path) -> None:
    """``nvsmask3d demo`` trains in its own process (what the benchmark and the API do too): two steps (step 0 is
    logged, so the loss and metrics dicts go through nerfstudio's writer, ``float()`` of each) print no warning
    line. Before the trainer detached them, torch warned "Converting a tensor with requires_grad=True to a
    scalar" from nerfstudio/utils/writer.py on every logged step."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    proc = run_cli(["demo", "--data", str(tiny_demo_root), "--steps", "2", "--rasterizer", "torch", "--no-evaluate",
                    "--output-dir", str(tmp_path / "out")], cwd=tmp_path, env=env)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    lines = (proc.stdout + proc.stderr).splitlines()
    assert any("PSNR on" in line for line in lines), "\n".join(lines)  # it trained and evaluated
    assert not [line for line in lines if "Warning:" in line or "warnings.warn" in line], "\n".join(lines)
