"""Launchers: one local worker per visible GPU, sbatch pass-through options, what each launcher answers for its jobs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import List

import psutil
import pytest
import torch

from nvsmask3d.benchmark import launchers
from nvsmask3d.benchmark.launcher_registry import job_of, launcher_entry
from nvsmask3d.benchmark.launchers import (
    LaunchedJob,
    Launcher,
    LocalLauncher,
    SlurmLauncher,
    SlurmOptions,
    _extra_parameters,
    job_finished,
    local_workers,
    scheduler_state,
)
from nvsmask3d.console import UserInputError


def test_one_worker_per_visible_gpu(monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    assert local_workers(None, None) == [None]
    assert local_workers(3, "cpu") == [None, None, None]
    with pytest.raises(UserInputError, match="no GPU is visible"):
        local_workers(None, "cuda")
    with pytest.raises(UserInputError, match="--workers must be >= 1"):
        local_workers(0, None)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    assert local_workers(None, None) == ["0", "1"]
    assert local_workers(3, "cuda") == ["0", "1", "0"]
    assert local_workers(None, "cpu") == [None]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "5,GPU-1234")  # the GPUs this process was given, by index or UUID
    assert local_workers(None, None) == ["5", "GPU-1234"]


def test_slurm_extra_options() -> None:
    assert _extra_parameters(["account=mylab", "--qos=high", "exclusive", "mail-type=END"]) == {
        "account": "mylab", "qos": "high", "exclusive": True, "mail_type": "END"}
    with pytest.raises(UserInputError, match="expected KEY=VALUE"):
        _extra_parameters(["=x"])


class _Job:
    """A submitit job as the launchers read it: its id, its log files, done() and state (None: sacct fails)."""

    def __init__(self, job_id, state=None, done=False) -> None:
        self.job_id, self._state, self._done = job_id, state, done
        self.paths = type("Paths", (), {"stdout": f"/jobs/{job_id}.out", "stderr": f"/jobs/{job_id}.err"})()

    def done(self) -> bool:
        return self._done

    @property
    def state(self) -> str:
        if self._state is None:
            raise RuntimeError("sacct: cannot reach slurmdbd")
        return self._state


@pytest.mark.parametrize("launcher, name, scheduled", [(LocalLauncher(), "local", False),
                                                       (SlurmLauncher(SlurmOptions(partition="gpu")), "slurm", True)])
def test_both_launchers_are_launchers(launcher, name, scheduled) -> None:
    class NoReattach:
        name, scheduled = "x", False
        launch = stop = state = job_id = log_path = LocalLauncher.launch

    assert isinstance(launcher, Launcher) and not isinstance(NoReattach(), Launcher)
    assert launcher_entry(name).load() is type(launcher) and launcher.name == name and launcher.scheduled is scheduled
    job = _Job(12 if name == "local" else "12_3", "RUNNING 4")
    assert launcher.job_id(job) == str(job.job_id)
    assert launcher.log_path(job, "stdout") == Path(f"/jobs/{job.job_id}.out")
    assert launcher.log_path(job, "stderr") == Path(f"/jobs/{job.job_id}.err")
    assert launcher.state(job) == scheduler_state(LaunchedJob(job, ["s"], launcher)) == "RUNNING"
    assert LaunchedJob(job, ["s"]).launcher == LocalLauncher()  # a job of this command's processes by default


def test_only_the_scheduler_is_asked_about_a_job_sacct_does_not_know(monkeypatch) -> None:
    asked: List[str] = []
    monkeypatch.setattr(launchers, "_squeue_state", lambda job_id: asked.append(job_id) or squeue[job_id])
    squeue = {"5_0": None, "5_1": "RUNNING", "5_2": "UNKNOWN"}  # None: squeue no longer knows the job
    local, slurm = LocalLauncher(), SlurmLauncher()
    assert local.state(_Job(99)) == "UNKNOWN" and not job_finished(LaunchedJob(_Job(99), ["s"], local))
    assert asked == []
    assert [slurm.state(_Job(j)) for j in squeue] == ["ENDED", "RUNNING", "UNKNOWN"]
    assert [job_finished(LaunchedJob(_Job(j), ["s"], slurm)) for j in squeue] == [True, False, False]
    assert slurm.state(_Job("6_0", "CANCELLED by 0")) == "CANCELLED" and asked == [*squeue, *squeue]
    assert job_finished(LaunchedJob(_Job(99, done=True), ["s"], local))


def test_ctrl_c_stops_local_workers_and_leaves_scheduler_jobs(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        SlurmLauncher().stop([LaunchedJob(_Job(proc.pid), ["s"], SlurmLauncher())])
        assert proc.poll() is None  # scancel is the user's
        LocalLauncher().stop([LaunchedJob(_Job(proc.pid), ["s"]), LaunchedJob(_Job(2**22 + 1), ["t"])], grace_s=5)
        assert not psutil.pid_exists(proc.pid) or psutil.Process(proc.pid).status() == psutil.STATUS_ZOMBIE
    finally:
        proc.kill()
        proc.wait()


def test_a_recorded_job_is_reattached_only_on_the_scheduler(tmp_path: Path) -> None:
    (tmp_path / "jobs.json").write_text(json.dumps({"launcher": "slurm", "scenes": {
        "a": {"job_id": "4321", "launcher": "local", "stdout": "submitit/4321/o.out", "stderr": "submitit/4321/e"},
        "b": {"job_id": "7_1", "launcher": "slurm", "stdout": "slurm/7_1/7_1_0_log.out", "stderr": "x"}}}))
    assert job_of(tmp_path, "a") is None and job_of(tmp_path, "nope") is None
    back = job_of(tmp_path, "b")
    assert back.scenes == ["b"] and back.launcher == SlurmLauncher() and back.job.job_id == "7_1"
    assert Path(back.job.paths.folder) == tmp_path / "slurm" / "7_1"
