"""`nvsmask3d benchmark --launcher slurm` on a real single-node SLURM (tools/slurm_local.sh): the job array in
squeue, one job cancelled mid-training, --collect reporting it, and a rerun that finishes it from its checkpoint.

Marked ``slurm``: deselected by default, run by ``make test-slurm`` (which installs slurm-wlm and munge); skipped
where the binaries are absent or the tests do not run as root (slurmd must start jobs).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from helpers.benchmark_inputs import REPO, clip_args, make_scenes, run_cli

BINARIES = ("sbatch", "squeue", "scancel", "sinfo", "slurmctld", "slurmd", "munged")
pytestmark = [
    pytest.mark.slurm,
    pytest.mark.slow,
    pytest.mark.skipif(any(shutil.which(b) is None for b in BINARIES),
                       reason="SLURM binaries absent (make test-slurm installs slurm-wlm and munge)"),
    pytest.mark.skipif(os.geteuid() != 0, reason="the local SLURM's slurmd must run as root"),
]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A one-node SLURM up for the module; yields the environment its clients need."""
    d = tmp_path_factory.mktemp("slurm")
    script = REPO / "tools" / "slurm_local.sh"
    subprocess.run([str(script), "start", str(d)], check=True, timeout=180)
    try:
        yield {"SLURM_CONF": str(d / "slurm.conf")}
    finally:
        subprocess.run([str(script), "stop", str(d)], timeout=120)


def _squeue(env) -> dict:
    out = subprocess.run(["squeue", "-h", "-t", "all", "-o", "%i %T"], capture_output=True, text=True, check=True,
                         env={**os.environ, **env}).stdout
    return dict(line.split() for line in out.splitlines() if line.strip())


def _wait(predicate, timeout_s: float, what: str, poll_s: float = 2.0):
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def test_slurm_array_cancel_collect_and_resume(tmp_path: Path, tiny_clip, cluster) -> None:
    data = make_scenes(tmp_path / "data", {"alpha": 0, "beta": 1})
    out = tmp_path / "bench"
    args = ["benchmark", "--data", str(data), "--output", str(out), "--configs", "prompt=crop", "n_interp=0",
            "--steps", "150", "--save-every", "25", "--device", "cpu", "--top-k", "2", "--no-live",
            "--launcher", "slurm", "--slurm.gpus-per-job", "0", "--slurm.cpus-per-job", "1", "--slurm.mem-gb", "None",
            "--slurm.time-min", "60", "--slurm.array-parallelism", "2", "--slurm.extra", "comment=nvsmask3d-test",
            *clip_args(tiny_clip)]

    # 1. Submitted as one array, one job per scene; --no-wait returns at once.
    proc = run_cli([*args, "--no-wait"], cwd=tmp_path, env=cluster, timeout=300)
    text = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 0, text[-4000:]
    assert "2 job(s), one per scene" in text and f"nvsmask3d benchmark --collect {out}" in text
    jobs = json.loads((out / "jobs.json").read_text())["scenes"]
    array = jobs["alpha"]["job_id"].split("_")[0]
    assert (jobs["alpha"]["job_id"], jobs["beta"]["job_id"]) == (f"{array}_0", f"{array}_1")
    queue = _squeue(cluster)  # the array, pending as one line ("N_[0-1%2]") or as its tasks
    assert queue and all(k.startswith(f"{array}_") for k in queue), queue
    sbatch = next((out / "slurm").rglob("*_submission.sh")).read_text()
    for line in ("#SBATCH --array=0-1%2", "#SBATCH --comment=nvsmask3d-test", "#SBATCH --cpus-per-task=1",
                 "#SBATCH --time=60"):
        assert line in sbatch, sbatch
    assert any(p.is_symlink() for p in (out / "logs" / "beta").iterdir())

    # 2. Cancel beta's job mid-training, once it has a checkpoint.
    ckpts = out / "scenes" / "beta" / "train"

    def beta_training_with_checkpoint():
        st = json.loads((out / "scenes" / "beta" / "status.json").read_text())
        return st.get("stage") == "training" and any(ckpts.rglob("step-*.ckpt"))

    _wait(beta_training_with_checkpoint, 900, "beta to train past its first checkpoint")
    subprocess.run(["scancel", jobs["beta"]["job_id"]], check=True, env={**os.environ, **cluster})
    _wait(lambda: all(_squeue(cluster).get(j["job_id"]) not in ("RUNNING", "PENDING", "COMPLETING", None)
                      for j in jobs.values()), 900, "both jobs to end")
    states = _squeue(cluster)
    assert states[jobs["beta"]["job_id"]] == "CANCELLED" and states[jobs["alpha"]["job_id"]] == "COMPLETED"

    # 3. --collect: alpha in the tables, beta reported failed with the job state and its log.
    proc = run_cli(["benchmark", "--collect", str(out)], cwd=tmp_path, env=cluster, timeout=300)
    text = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 0, text[-4000:]
    status = json.loads((out / "scenes" / "beta" / "status.json").read_text())
    assert status["stage"] == "failed" and "job ended (CANCELLED) while the scene was training" in status["error"]
    assert "CANCELLED" in status["error"].split("training", 1)[1]  # slurmstepd's line from the job's log
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["missing"]) == ["beta"]
    assert summary["configs"]["crop_n0"]["scenes"] == ["alpha"]
    assert "beta failed: job ended (CANCELLED)" in text and f"log: {out / 'logs' / 'beta' / 'worker.log'}" in text

    # 4. A rerun submits beta alone and finishes it, resuming its training from the checkpoint.
    proc = run_cli(args, cwd=tmp_path, env=cluster, timeout=1500)
    text = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 0, text[-4000:]
    assert "Up to date, skipped: alpha" in text and "To run: beta" in text and "1 job(s), one per scene" in text
    assert "resuming training from step-" in (out / "logs" / "beta" / "worker.log").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["missing"] == {} and summary["configs"]["crop_n0"]["scenes"] == ["alpha", "beta"]
    assert json.loads((out / "scenes" / "beta" / "status.json").read_text())["stage"] == "done"
