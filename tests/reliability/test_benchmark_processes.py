"""`nvsmask3d benchmark` processes and folders: local workers end with their command (SIGKILL, Ctrl-C), a scene
whose worker is gone is reported stale and redone, and --collect reads and writes only the folder it is given."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List

import psutil
import pytest
from helpers.benchmark_inputs import REPO, clip_args, make_scenes, run_cli, write_tiny_clip

from nvsmask3d.benchmark.files import write_json, write_status
from nvsmask3d.benchmark.processes import STALE_AFTER_S, heartbeat_path, running_worker, stale_reason

INTERRUPTED = "Interrupted: local workers stopped; a rerun resumes where they were"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Dict[str, object]:
    root = tmp_path_factory.mktemp("inputs")
    return {"data": make_scenes(root / "data", {"good": 0}), "clip": clip_args(write_tiny_clip(root / "clip"))}


def _args(inputs, out: Path, steps: int) -> List[str]:
    return ["benchmark", "--data", str(inputs["data"]), "--output", str(out), "--configs", "prompt=crop",
            "n_interp=0", "--steps", str(steps), "--save-every", str(steps), "--device", "cpu", "--top-k", "2",
            "--no-live", *inputs["clip"]]


def _start(args: List[str], log: Path, ignore_sigint: bool = False) -> subprocess.Popen:
    """The command in its own session (as a terminal's foreground job), its output in ``log``; ``ignore_sigint``
    as under ``&`` / ``nohup``."""
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "HF_HUB_OFFLINE": "1", "COLUMNS": "200"}
    # Either way set explicitly: a test suite started under `&` or nohup would hand its own ignored SIGINT down.
    action = signal.SIG_IGN if ignore_sigint else signal.SIG_DFL
    preexec = lambda: signal.signal(signal.SIGINT, action)  # noqa: E731
    return subprocess.Popen([sys.executable, "-m", "nvsmask3d.scripts.cli", *args], stdout=log.open("w"),
                            stderr=subprocess.STDOUT, env=env, start_new_session=True, preexec_fn=preexec)


def _status(out: Path) -> dict:
    try:
        return json.loads((out / "scenes" / "good" / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def _training(out: Path, proc: subprocess.Popen, log: Path, not_pid: int = None, timeout: float = 240) -> dict:
    """The status once a worker (other than ``not_pid``) trains the scene."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        st = _status(out)
        if st.get("stage") == "training" and st.get("pid") not in (None, not_pid):
            return st
        assert proc.poll() is None, log.read_text()[-3000:]
        time.sleep(0.5)
    raise AssertionError(f"no worker started training: {log.read_text()[-3000:]}")


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _all_gone(pids: List[int], within: float) -> bool:
    t0 = time.time()
    while time.time() - t0 < within:
        if all(_gone(p) for p in pids):
            return True
        time.sleep(0.1)
    return False


def _tree(proc: subprocess.Popen) -> List[int]:
    return [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]


@pytest.mark.slow
def test_a_killed_command_leaves_no_worker_its_scene_is_stale_and_a_rerun_redoes_it(tmp_path: Path, inputs) -> None:
    out, log = tmp_path / "bench", tmp_path / "command.log"
    # Started as under `&` (SIGINT ignored), killed with SIGKILL and not reaped (a zombie until the end).
    proc = _start(_args(inputs, out, 5000), log, ignore_sigint=True)
    st = _training(out, proc, log)
    time.sleep(2)  # training is under way
    workers = _tree(proc)
    assert st["pid"] in workers and int(st["job_id"]) in workers
    os.kill(proc.pid, signal.SIGKILL)
    assert _all_gone(workers, within=5.0), [(p, psutil.Process(p).status()) for p in workers if not _gone(p)]
    assert _status(out)["stage"] == "training"  # as the worker left it; readers tell it is stale

    collect = run_cli(["benchmark", "--collect", str(out)], cwd=tmp_path)
    text = " ".join((collect.stdout + collect.stderr).split())
    beat = json.loads(heartbeat_path(out, "good").read_text())
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(beat["time"]))
    reason = f"worker gone since {since} (pid {st['pid']} on {os.uname().nodename}, job {st['job_id']}, was training)"
    assert collect.returncode == 0, text[-3000:]
    assert f"good stale: {reason} (log: {out / 'logs' / 'good' / 'worker.log'})" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["missing"]["good"]["stage"] == "stale" and summary["missing"]["good"]["error"] == reason
    assert f"- good: stale: {reason}" in (out / "tables.md").read_text()
    proc.wait()

    # A rerun redoes the stale scene with a new worker; Ctrl-C sent to the command alone stops that one too.
    proc = _start(_args(inputs, out, 5000), log)
    st2 = _training(out, proc, log, not_pid=st["pid"])
    time.sleep(2)
    workers = _tree(proc)
    size = log.stat().st_size
    os.kill(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    assert "To run: good" in log.read_text()[:size] and "Still running" not in log.read_text()
    assert log.read_text()[size:] == INTERRUPTED + "\n"
    assert all(_gone(p) for p in workers)
    final = _status(out)
    assert final["stage"] == "failed" and final["pid"] == st2["pid"]
    assert final["error"].startswith("interrupted at ") and final["error"].endswith("(Ctrl-C); a rerun resumes the scene")


@pytest.mark.slow
def test_ctrl_c_in_the_terminal_is_one_line_and_exit_130(tmp_path: Path, inputs) -> None:
    out, log = tmp_path / "bench", tmp_path / "command.log"
    proc = _start(_args(inputs, out, 5000), log)
    _training(out, proc, log)
    time.sleep(2)
    workers = _tree(proc)
    size = log.stat().st_size
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole foreground process group
    assert proc.wait(timeout=60) == 130
    assert log.read_text()[size:] == INTERRUPTED + "\n"  # one line: no traceback of submitit's controller
    assert "Traceback" not in log.read_text()
    assert all(_gone(p) for p in workers)
    assert _status(out)["stage"] == "failed" and "(Ctrl-C)" in _status(out)["error"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory, inputs) -> Path:
    """A finished benchmark folder (one scene, one configuration)."""
    root = tmp_path_factory.mktemp("finished")
    proc = run_cli(_args(inputs, root / "bench", 10), cwd=root)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert _status(root / "bench")["stage"] == "done"
    return root / "bench"


def _snapshot(folder: Path) -> Dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.is_symlink()}


def _reports(folder: Path) -> str:
    return "".join((folder / name).read_text() for name in ("tables.md", "tables.csv", "summary.json"))


@pytest.mark.slow
def test_collect_on_a_copy_reads_and_writes_only_the_copy(tmp_path: Path, finished: Path) -> None:
    spec = json.loads((finished / "benchmark.json").read_text())
    assert spec["output"] == "."
    done = json.loads(next(finished.rglob("train_done.json")).read_text())
    assert done["config"] == "config.yml" and done["checkpoint"].startswith("nerfstudio_models/step-")
    copy = tmp_path / "copy"
    shutil.copytree(finished, copy, symlinks=True)
    before = _snapshot(finished)
    time.sleep(0.05)
    proc = run_cli(["benchmark", "--collect", str(copy)], cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert _snapshot(finished) == before  # the original: byte for byte, and no file added
    summary = json.loads((copy / "summary.json").read_text())
    assert summary["missing"] == {} and summary["configs"]["crop_n0"]["scenes"] == ["good"]
    assert str(finished) not in _reports(copy) and f"Tables written to {copy / 'tables.md'}" in proc.stdout


@pytest.mark.slow
def test_collect_on_a_moved_folder_works(tmp_path: Path, finished: Path) -> None:
    moved = tmp_path / "moved"
    shutil.copytree(finished, tmp_path / "here", symlinks=True)
    os.rename(tmp_path / "here", moved)
    expected = json.loads((finished / "summary.json").read_text())
    proc = run_cli(["benchmark", "--collect", str(moved)], cwd=tmp_path)
    assert proc.returncode == 0 and "Traceback" not in proc.stdout + proc.stderr, (proc.stdout + proc.stderr)[-3000:]
    assert json.loads((moved / "summary.json").read_text()) == expected
    assert not (tmp_path / "here").exists()


@pytest.mark.slow
def test_collect_without_the_dataset_still_writes_the_tables(tmp_path: Path, finished: Path) -> None:
    """The tables come from the benchmark folder alone (the hashes recorded with each result, the scene's copy of
    its ground truth): the dataset moved away changes none of them."""
    folder = tmp_path / "elsewhere"
    shutil.copytree(finished, folder, symlinks=True)
    spec = json.loads((folder / "benchmark.json").read_text())
    spec["data"] = str(tmp_path / "gone")
    (folder / "benchmark.json").write_text(json.dumps(spec))
    for name in ("tables.md", "tables.csv", "summary.json"):
        (folder / name).unlink()
    proc = run_cli(["benchmark", "--collect", str(folder)], cwd=tmp_path)
    assert proc.returncode == 0 and "Traceback" not in proc.stdout + proc.stderr, (proc.stdout + proc.stderr)[-3000:]
    expected = {**json.loads((finished / "summary.json").read_text()), "data": str(tmp_path / "gone")}
    assert json.loads((folder / "summary.json").read_text()) == expected
    assert expected["missing"] == {} and expected["configs"]["crop_n0"]["scenes"] == ["good"]
    assert (folder / "tables.md").read_text() == (finished / "tables.md").read_text()
    assert (folder / "scenes" / "good" / "truth" / "ground_truth.txt").is_file()


def test_an_older_absolute_folder_still_loads_where_it_is_now(tmp_path: Path) -> None:
    from nvsmask3d.benchmark.files import in_folder
    from nvsmask3d.benchmark.grid import parse_configs
    from nvsmask3d.benchmark.spec import BenchmarkSpec, TrainOptions
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.settings.eval_options import EvalConfig

    spec = BenchmarkSpec(tmp_path / "new", "replica", tmp_path / "data", ["s"], parse_configs([]), EvalConfig(),
                         ClipConfig(model="m", pretrained=None), TrainOptions(steps=3))
    older = {**spec.to_json(), "output": "/old/bench"}  # what earlier versions wrote
    write_json(tmp_path / "new" / "benchmark.json", older)
    back = BenchmarkSpec.load(tmp_path / "new")
    assert back.output == (tmp_path / "new").resolve() and back.recorded_output == Path("/old/bench")
    assert in_folder(back.output, "/old/bench/slurm/7/x.out", back.recorded_output) == back.output / "slurm/7/x.out"
    assert in_folder(back.output, "logs/s/worker.log") == back.output / "logs/s/worker.log"
    assert in_folder(back.output, "/elsewhere/w.pt", back.recorded_output) == Path("/elsewhere/w.pt")


def test_a_running_stage_is_stale_only_when_its_worker_is_gone(tmp_path: Path) -> None:
    here, now = os.uname().nodename, time.time()
    write_status(tmp_path, "s", stage="training")
    assert stale_reason(tmp_path, "s") is None and running_worker(tmp_path, "s") is None  # no heartbeat: unknown
    me = psutil.Process()
    write_json(heartbeat_path(tmp_path, "s"), {"host": here, "pid": me.pid, "pid_started": me.create_time(),
                                               "job_id": None, "time": now - 3600})
    assert stale_reason(tmp_path, "s") is None and running_worker(tmp_path, "s") == f"pid {me.pid} on {here}"
    write_json(heartbeat_path(tmp_path, "s"), {"host": here, "pid": me.pid, "pid_started": me.create_time() - 50,
                                               "job_id": None, "time": now})  # the pid, recycled
    assert stale_reason(tmp_path, "s").startswith("worker gone since ")
    dead = subprocess.Popen(["true"])
    dead.wait()
    write_json(heartbeat_path(tmp_path, "s"), {"host": here, "pid": dead.pid, "pid_started": None, "job_id": "12",
                                               "time": 1700000000.0})
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(1700000000.0))
    assert stale_reason(tmp_path, "s") == f"worker gone since {since} (pid {dead.pid} on {here}, job 12, was training)"
    assert running_worker(tmp_path, "s") is None
    write_json(heartbeat_path(tmp_path, "s"), {"host": "node7", "pid": 1, "job_id": "9_0", "time": now - 10})
    assert stale_reason(tmp_path, "s", now=now) is None and running_worker(tmp_path, "s") == "pid 1 on node7"
    late = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(now - 10))
    assert stale_reason(tmp_path, "s", now=now + STALE_AFTER_S) == (
        f"no heartbeat since {late} (pid 1 on node7, job 9_0, was training)")
    write_status(tmp_path, "s", stage="done")
    assert stale_reason(tmp_path, "s", now=now + STALE_AFTER_S) is None
