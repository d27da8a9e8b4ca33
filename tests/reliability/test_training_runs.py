"""Training runs: a fresh run never replaces another run's checkpoints, checkpoints appear whole or not at all,
Ctrl-C during ``ns-train nvsmask3d`` is one line and exit status 130, and older config.yml files still load."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import List

import pytest
import torch

import nvsmask3d

REPO = Path(nvsmask3d.__file__).resolve().parents[1]


def _config(root: Path, out: Path, steps: int):
    from nvsmask3d.train_run import build_trainer_config

    return build_trainer_config(root, "demo", out, steps=steps, rasterizer="torch", device_type="cpu", timestamp="t")


def _listing(folder: Path) -> List[str]:
    """Every entry under ``folder`` (hidden ones included), relative, sorted."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _ns_train_cmd(root: Path, out: Path, *extra: str) -> List[str]:
    return [str(Path(sys.executable).parent / "ns-train"), "nvsmask3d", "--data", str(root / "demo"),
            "--machine.device-type", "cpu", "--vis", "tensorboard", "--pipeline.model.rasterizer", "torch",
            "--output-dir", str(out), "--timestamp", "t", *extra]


def _env() -> dict:
    """This checkout's package first on the path, unbuffered output, no hub."""
    return {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "PYTHONUNBUFFERED": "1", "HF_HUB_OFFLINE": "1", "COLUMNS": "200"}


@pytest.fixture
def first_run(tiny_demo_root: Path, tmp_path: Path):
    """A finished 2-step run at ``<tmp>/out/demo/nvsmask3d/t``: (trainer, its config)."""
    from nvsmask3d.train_run import train

    config = _config(tiny_demo_root, tmp_path / "out", steps=2)
    return train(config), config


@pytest.mark.slow
def test_ns_train_with_the_same_timestamp_is_refused_and_leaves_the_run_as_it_was(
    tiny_demo_root: Path, tmp_path: Path, first_run
) -> None:
    _, config = first_run
    base = config.get_base_dir()
    ckpt_dir = base / "nerfstudio_models"
    (ckpt,) = ckpt_dir.glob("step-*.ckpt")
    before = {name: (base / name).read_bytes() for name in _listing(base) if (base / name).is_file()}

    out = subprocess.run(_ns_train_cmd(tiny_demo_root, tmp_path / "out", "--max-num-iterations", "1"),
                         cwd=tmp_path, capture_output=True, text=True, timeout=600, env=_env())

    lines = (out.stdout + out.stderr).splitlines()
    assert out.returncode == 2, lines[-30:]
    assert [line for line in lines if line.startswith("error:")] == [
        f"error: {ckpt_dir} already holds {ckpt.name} of an earlier run, which training again would replace: "
        f"resume it with --load-dir {ckpt_dir}, or pick another --timestamp, or remove {base}"
    ]
    assert "Traceback" not in out.stdout + out.stderr
    # Nothing was touched: the same files (config.yml included), byte for byte, and nothing new.
    assert {name: (base / name).read_bytes() for name in _listing(base) if (base / name).is_file()} == before


def test_in_process_training_is_refused_the_same_way(tiny_demo_root: Path, tmp_path: Path, first_run, capsys) -> None:
    from nvsmask3d.train_run import train

    _, config = first_run
    ckpt_dir = config.get_checkpoint_dir()
    (ckpt,) = ckpt_dir.glob("step-*.ckpt")
    stamp = ckpt.stat().st_mtime_ns
    expected = (f"error: {ckpt_dir} already holds {ckpt.name} of an earlier run, which training again would replace: "
                f"resume it with --load-dir {ckpt_dir}, or pick another --timestamp, or remove {config.get_base_dir()}")
    for start in (lambda c: train(c), lambda c: c.setup(local_rank=0, world_size=1)):  # with and without save_config
        capsys.readouterr()
        with pytest.raises(SystemExit) as exc:
            start(_config(tiny_demo_root, tmp_path / "out", steps=4))
        assert exc.value.code == 2
        assert [line for line in capsys.readouterr().out.splitlines() if line.strip()] == [expected]
    assert list(ckpt_dir.iterdir()) == [ckpt] and ckpt.stat().st_mtime_ns == stamp


def test_resuming_with_load_dir_continues_past_a_stale_staging_folder(tiny_demo_root: Path, tmp_path: Path,
                                                                      first_run) -> None:
    from nvsmask3d.train_run import train
    from nvsmask3d.trainer import STAGING_PREFIX

    _, config = first_run
    ckpt_dir = config.get_checkpoint_dir()
    # What a save killed with SIGKILL leaves: a staging folder, beside the checkpoint folder, holding a torn
    # checkpoint.
    stale = ckpt_dir.parent / f"{STAGING_PREFIX}killed"
    stale.mkdir()
    (stale / "step-000000009.ckpt").write_bytes(b"PK\x03\x04 torn")
    resumed = _config(tiny_demo_root, tmp_path / "out", steps=2)
    resumed.load_dir = ckpt_dir
    trainer = train(resumed)
    assert trainer._start_step == 2
    assert not stale.exists()
    assert _listing(ckpt_dir) == ["step-000000003.ckpt"]
    assert torch.load(ckpt_dir / "step-000000003.ckpt", map_location="cpu", weights_only=False)["step"] == 3


def test_an_interrupted_save_leaves_the_previous_checkpoint_and_nothing_else(first_run, monkeypatch) -> None:
    trainer, config = first_run
    ckpt_dir = config.get_checkpoint_dir()
    assert _listing(ckpt_dir) == ["step-000000001.ckpt"]
    real_save = torch.save

    staged_in = []

    def torn_save(obj, f, *args, **kwargs):
        staged_in.append(Path(f).parent.parent)
        with open(f, "wb") as handle:  # half a file, then Ctrl-C
            handle.write(b"PK\x03\x04 half a checkpoint")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", torn_save)
    with pytest.raises(KeyboardInterrupt):
        trainer.save_checkpoint(7)
    assert _listing(ckpt_dir) == ["step-000000001.ckpt"]
    # Staged beside the checkpoint folder (nerfstudio reads every name inside it as a step), and cleaned up.
    assert staged_in == [ckpt_dir.parent]
    assert not [p for p in ckpt_dir.parent.iterdir() if p.name.startswith(".saving-")]
    assert torch.load(ckpt_dir / "step-000000001.ckpt", map_location="cpu", weights_only=False)["step"] == 1
    assert trainer.checkpoint_dir == ckpt_dir

    monkeypatch.setattr(torch, "save", real_save)
    trainer.save_checkpoint(7)  # save_only_latest_checkpoint: the new one replaces the old one
    assert _listing(ckpt_dir) == ["step-000000007.ckpt"]
    assert torch.load(ckpt_dir / "step-000000007.ckpt", map_location="cpu", weights_only=False)["step"] == 7
    trainer.config.save_only_latest_checkpoint = False
    trainer.save_checkpoint(8)
    assert _listing(ckpt_dir) == ["step-000000007.ckpt", "step-000000008.ckpt"]


@pytest.mark.slow
def test_ctrl_c_in_ns_train_is_one_line_exit_130_and_complete_checkpoints(tiny_demo_root: Path,
                                                                          tmp_path: Path) -> None:
    out_dir = tmp_path / "out"
    ckpt_dir = out_dir / "demo" / "nvsmask3d" / "t" / "nerfstudio_models"
    cmd = _ns_train_cmd(tiny_demo_root, out_dir, "--max-num-iterations", "1000000", "--steps-per-save", "1",
                        "--logging.steps-per-log", "1")
    # SIGINT delivered as in a terminal, also when the suite itself runs with it ignored (under `&` or nohup)
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=_env(), preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines: List[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 300
    # The first step has been logged (nerfstudio's step table) and checkpointed.
    while not (any("Step (% Done)" in line for line in lines) and list(ckpt_dir.glob("step-*.ckpt"))):
        assert proc.poll() is None, "".join(lines)[-3000:]
        assert time.monotonic() < deadline, "".join(lines)[-3000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    rc = proc.wait(timeout=120)
    reader.join(timeout=30)
    text = "".join(lines)

    assert rc == 130, text[-3000:]
    assert "Traceback" not in text and "KeyboardInterrupt" not in text
    interrupted = [line.rstrip("\n") for line in lines if "interrupted" in line]
    assert len(interrupted) == 1, interrupted
    m = re.fullmatch(r"interrupted at step (\d+): the last complete checkpoint is (\S+) \(resume with --load-dir "
                     r"(\S+)\)", interrupted[0])
    assert m, interrupted[0]
    # Only complete checkpoints are left (no staging folder, no temporary file), and the line names the newest.
    entries = _listing(ckpt_dir)
    assert entries and all(re.fullmatch(r"step-\d{9}\.ckpt", e) for e in entries), entries
    assert Path(m.group(2)) == ckpt_dir / entries[-1] and Path(m.group(3)) == ckpt_dir
    for entry in entries:
        assert torch.load(ckpt_dir / entry, map_location="cpu", weights_only=False)["step"] == int(entry[5:14])
    assert int(m.group(1)) >= int(entries[-1][5:14])
    assert not list(out_dir.rglob("*.tmp"))


def test_new_runs_name_the_nvsmask3d_trainer_and_older_configs_still_eval(cli, first_run, tiny_clip_args,
                                                                          tmp_path: Path) -> None:
    """config.yml of runs made before the nvsmask3d Trainer name nerfstudio's TrainerConfig / Trainer: such a run
    folder still loads in ``nvsmask3d eval``."""
    from nerfstudio.engine.trainer import Trainer, TrainerConfig

    from nvsmask3d.scene import read_run_config
    from nvsmask3d.trainer import NVSMask3DTrainer, NVSMask3DTrainerConfig

    _, config = first_run
    config_path = config.get_base_dir() / "config.yml"
    text = config_path.read_text()
    new_tags = ("!!python/object:nvsmask3d.trainer.NVSMask3DTrainerConfig",
                "!!python/name:nvsmask3d.trainer.NVSMask3DTrainer ''")
    assert all(text.count(tag) == 1 for tag in new_tags)
    loaded = read_run_config(config_path)
    assert type(loaded) is NVSMask3DTrainerConfig and loaded._target is NVSMask3DTrainer

    old = text.replace(new_tags[0], "!!python/object:nerfstudio.engine.trainer.TrainerConfig").replace(
        new_tags[1], "!!python/name:nerfstudio.engine.trainer.Trainer ''")
    config_path.write_text(old)
    loaded = read_run_config(config_path)
    assert type(loaded) is TrainerConfig and loaded._target is Trainer

    results = tmp_path / "results.json"
    r = cli("eval", "--load-config", config_path, "--output", results, "--no-use-cache", *tiny_clip_args)
    assert r.code == 0, r.text[-3000:]
    assert results.is_file()
    assert not any(line.startswith("error:") for line in r.lines)


def test_ctrl_c_before_the_first_checkpoint_says_none_was_written(tiny_demo_root: Path, tmp_path: Path, capsys,
                                                                  monkeypatch) -> None:
    from nvsmask3d.train_run import train
    from nvsmask3d.trainer import NVSMask3DTrainer

    def interrupted(self, step):
        raise KeyboardInterrupt

    monkeypatch.setattr(NVSMask3DTrainer, "train_iteration", interrupted)
    config = _config(tiny_demo_root, tmp_path / "out", steps=5)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        train(config)
    assert exc.value.code == 130
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert [line for line in lines if "interrupted" in line] == ["interrupted at step 0: no checkpoint was written"]
    assert lines[-1] == "interrupted at step 0: no checkpoint was written"
    left = [p.name for p in config.get_base_dir().rglob("*") if p.suffix in (".ckpt", ".tmp") or "saving" in p.name]
    assert left == []
