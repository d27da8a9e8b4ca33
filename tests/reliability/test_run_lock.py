"""One writer per run folder (nvsmask3d/trainer.py, data/ownership.py): while another live process holds a run's
lock, ``ns-train nvsmask3d`` into the same ``--output-dir`` / experiment / ``--timestamp`` is refused in one line
and writes nothing; a lock whose process is gone is taken over; the lock is released when training ends; and
save-only-latest removes only the checkpoints the run itself wrote."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import List

import pytest
import torch
from helpers.ownership import checksums, env, kill, lock_taken_by_child

from nvsmask3d.data.ownership import RUN_LOCK


def _config(root: Path, out: Path, steps: int):
    from nvsmask3d.train_run import build_trainer_config

    return build_trainer_config(root, "demo", out, steps=steps, rasterizer="torch", device_type="cpu", timestamp="t")


def _refusal(run_dir: Path, pid: int) -> str:
    lock = json.loads((run_dir / RUN_LOCK).read_text())
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(lock["started"]))
    return (f"error: {run_dir}: another writer has this run, ns-train nvsmask3d (pid {pid} on "
            f"{os.uname().nodename}, since {since}); wait for it to end, or pick another --timestamp / --output-dir")


def _ns_train(root: Path, out: Path, *extra: str) -> List[str]:
    return [str(Path(sys.executable).parent / "ns-train"), "nvsmask3d", "--data", str(root / "demo"),
            "--machine.device-type", "cpu", "--vis", "tensorboard", "--pipeline.model.rasterizer", "torch",
            "--output-dir", str(out), "--timestamp", "t", *extra]


def test_a_second_writer_is_refused_while_another_process_holds_the_run(tiny_demo_root: Path, tmp_path: Path,
                                                                         capsys) -> None:
    from nvsmask3d.train_run import train

    config = _config(tiny_demo_root, tmp_path / "out", steps=2)
    run_dir = config.get_base_dir()
    holder = lock_taken_by_child(run_dir)  # as a running ns-train holds it
    try:
        before, dataset = checksums(tmp_path / "out"), checksums(tiny_demo_root)
        assert sorted(before) == ["demo", "demo/nvsmask3d", "demo/nvsmask3d/t", f"demo/nvsmask3d/t/{RUN_LOCK}"]
        expected = _refusal(run_dir, holder.pid)
        for start in (train, lambda c: c.setup(local_rank=0, world_size=1)):  # with and without save_config
            capsys.readouterr()
            with pytest.raises(SystemExit) as exc:
                start(_config(tiny_demo_root, tmp_path / "out", steps=2))
            assert exc.value.code == 2
            assert [line for line in capsys.readouterr().out.splitlines() if line.strip()] == [expected]
            assert checksums(tmp_path / "out") == before and checksums(tiny_demo_root) == dataset
    finally:
        kill(holder)


@pytest.mark.slow
def test_ns_train_is_refused_in_one_line_while_another_writes_the_run(tiny_demo_root: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "out" / "demo" / "nvsmask3d" / "t"
    holder = lock_taken_by_child(run_dir)
    try:
        before, dataset = checksums(tmp_path / "out"), checksums(tiny_demo_root)
        out = subprocess.run(_ns_train(tiny_demo_root, tmp_path / "out", "--max-num-iterations", "2"),
                             cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env())
        lines = (out.stdout + out.stderr).splitlines()
        assert out.returncode == 2, lines[-30:]
        assert [line for line in lines if line.startswith("error:")] == [_refusal(run_dir, holder.pid)]
        assert "Traceback" not in out.stdout + out.stderr and "Saving config" not in out.stdout
        assert checksums(tmp_path / "out") == before and checksums(tiny_demo_root) == dataset
    finally:
        kill(holder)


def test_a_lock_whose_process_is_gone_is_taken_over_and_released_at_the_end(tiny_demo_root: Path,
                                                                             tmp_path: Path) -> None:
    from nvsmask3d.train_run import train

    config = _config(tiny_demo_root, tmp_path / "out", steps=2)
    run_dir = config.get_base_dir()
    kill(lock_taken_by_child(run_dir))  # killed while training: its lock stays, naming a pid that is gone
    stale = json.loads((run_dir / RUN_LOCK).read_text())
    assert stale["host"] == os.uname().nodename
    train(config)
    assert not (run_dir / RUN_LOCK).exists()  # released when training ended
    assert sorted(p.name for p in (run_dir / "nerfstudio_models").iterdir()) == ["step-000000001.ckpt"]
    assert (run_dir / "config.yml").is_file()


def test_save_only_latest_removes_only_the_checkpoints_this_run_wrote(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.train_run import train

    config = _config(tiny_demo_root, tmp_path / "out", steps=2)
    trainer = train(config)
    ckpt_dir = config.get_checkpoint_dir()
    (mine,) = ckpt_dir.glob("step-*.ckpt")
    other = ckpt_dir / "step-000000000.ckpt"  # another run's, in the same folder
    other.write_bytes(mine.read_bytes())
    stamp = checksums(ckpt_dir)[other.name]
    trainer.save_checkpoint(5)  # save_only_latest_checkpoint: this run's step 1 goes, the other run's stays
    assert sorted(p.name for p in ckpt_dir.iterdir()) == ["step-000000000.ckpt", "step-000000005.ckpt"]
    assert checksums(ckpt_dir)[other.name] == stamp
    assert torch.load(ckpt_dir / "step-000000005.ckpt", map_location="cpu", weights_only=False)["step"] == 5
    trainer.save_checkpoint(6)
    assert sorted(p.name for p in ckpt_dir.iterdir()) == ["step-000000000.ckpt", "step-000000006.ckpt"]


def test_a_lock_of_another_host_is_taken_over_once_it_stops_being_refreshed_or_its_job_was_requeued(
        tmp_path: Path, monkeypatch) -> None:
    """Where the pid cannot be asked (another host: a SLURM node), the lock's refreshes tell: one refreshed within
    LOCK_STALE_AFTER_S is live; an older one, or one of this very SLURM job (requeued since), is stale."""
    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.ownership import LOCK_STALE_AFTER_S, release_run_lock, take_run_lock

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    lock = run_dir / RUN_LOCK
    started = 1.7e9
    record = {"written_by": "nvsmask3d", "command": "ns-train nvsmask3d", "host": "gpu-node-7", "pid": 4242,
              "pid_started": started, "job_id": "9001_3", "started": started, "token": "theirs"}
    lock.write_text(json.dumps(record))
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started))
    with pytest.raises(UserInputError) as err:  # refreshed just now (its mtime): a live writer elsewhere
        take_run_lock(run_dir, "ns-train nvsmask3d")
    assert str(err.value) == (f"{run_dir}: another writer has this run, ns-train nvsmask3d (pid 4242 on gpu-node-7, "
                              f"SLURM job 9001_3, since {since}); wait for it to end, or pick another --timestamp / "
                              "--output-dir")
    assert json.loads(lock.read_text())["token"] == "theirs"

    monkeypatch.setenv("SLURM_JOB_ID", "9001")  # this process is that job, requeued: its earlier lock is stale
    monkeypatch.setenv("SLURM_ARRAY_JOB_ID", "9001")
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "3")
    take_run_lock(run_dir, "ns-train nvsmask3d")
    mine = json.loads(lock.read_text())
    assert (mine["host"], mine["pid"], mine["job_id"]) == (os.uname().nodename, os.getpid(), "9001_3")
    release_run_lock(run_dir)
    assert not lock.exists()

    monkeypatch.delenv("SLURM_JOB_ID")
    lock.write_text(json.dumps(record))
    old = time.time() - LOCK_STALE_AFTER_S - 60
    os.utime(lock, (old, old))  # not refreshed for longer than a live writer ever leaves it
    take_run_lock(run_dir, "ns-train nvsmask3d")
    assert json.loads(lock.read_text())["pid"] == os.getpid()
    release_run_lock(run_dir)
    assert sorted(p.name for p in run_dir.iterdir()) == []
