"""The live status table and the settling of scenes whose job ended early."""

from __future__ import annotations

import time
from pathlib import Path

from rich.console import Console

from nvsmask3d.benchmark.files import read_status, write_status
from nvsmask3d.benchmark.live import reconcile, stage_times, status_table


def _render(table) -> str:
    console = Console(width=200, record=True, color_system=None)
    console.print(table)
    return console.export_text()


def test_table_shows_every_scene_stage_time_and_failure(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    tmp_path = Path("out")  # short, so the log path is not folded
    now = time.time()
    write_status(tmp_path, "a", stage="done", train_s=61.0, eval_s=3725.0, job_id="5_0")
    write_status(tmp_path, "b", stage="evaluating", started=now - 100, train_s=40.0, config="crop_n1", progress="2/4")
    write_status(tmp_path, "c", stage="failed", error="OSError: truncated", log="logs/c/worker.log")
    text = _render(status_table(tmp_path, ["a", "b", "c", "d"]))
    rows = [ln for ln in text.splitlines() if ln.startswith("│") and ln.split("│")[1].strip()]
    lines = {ln.split("│")[1].strip(): ln for ln in rows}
    assert "done" in lines["a"] and "1:01" in lines["a"] and "1:02:05" in lines["a"] and "5_0" in lines["a"]
    assert "evaluating" in lines["b"] and "crop_n1 (2/4)" in lines["b"] and "1:00" in lines["b"]
    assert "failed" in lines["c"] and "OSError: truncated" in lines["c"]
    assert "log: out/logs/c/worker.log" in text  # where the log is in the folder now
    assert "queued" in lines["d"]
    assert "queued: 1  evaluating: 1  done: 1  failed: 1" in text
    assert stage_times({"stage": "training", "started": now - 30}, now) == {"train": 30.0, "eval": None}


def test_a_job_that_ended_early_fails_its_scene_with_the_log_line(tmp_path: Path) -> None:
    write_status(tmp_path, "s", stage="training", log=str(tmp_path / "worker.log"))
    (tmp_path / "job.err").write_text("step 3\nslurmstepd: error: *** JOB 9 ON vm CANCELLED AT 2026 ***\n")
    assert reconcile(tmp_path, "s", False, "RUNNING", str(tmp_path / "job.err"))["stage"] == "training"
    st = reconcile(tmp_path, "s", True, "CANCELLED", str(tmp_path / "job.err"))
    assert st["stage"] == "failed"
    assert st["error"] == ("job ended (CANCELLED) while the scene was training: "
                           "slurmstepd: error: *** JOB 9 ON vm CANCELLED AT 2026 ***")
    write_status(tmp_path, "t", stage="done")
    assert reconcile(tmp_path, "t", True, "COMPLETED", None)["stage"] == "done"
    assert read_status(tmp_path, "never")["stage"] == "queued"


class _FakeJob:
    """A job that ends after ``polls`` calls of done(); its state and stderr path as submitit's jobs give them."""

    def __init__(self, polls: int, state: str, stderr: Path) -> None:
        self.polls, self._state = polls, state
        self.paths = type("Paths", (), {"stderr": stderr})()

    def done(self) -> bool:
        self.polls -= 1
        return self.polls < 0

    @property
    def state(self) -> str:
        return self._state if self.polls < 0 else "RUNNING"


def test_watch_draws_the_live_table_until_the_jobs_end(tmp_path: Path, monkeypatch) -> None:
    import io

    import nvsmask3d.benchmark.live as live
    from nvsmask3d.benchmark.launchers import LaunchedJob

    buf = io.StringIO()
    monkeypatch.setattr(live, "CONSOLE", Console(file=buf, force_terminal=True, width=160, color_system=None))
    write_status(tmp_path, "a", stage="done")
    write_status(tmp_path, "b", stage="training", log=str(tmp_path / "b.log"))
    (tmp_path / "b.err").write_text("Killed\n")
    jobs = [LaunchedJob(_FakeJob(1, "FINISHED", tmp_path / "a.err"), ["a"]),
            LaunchedJob(_FakeJob(2, "OUT_OF_MEMORY", tmp_path / "b.err"), ["b"])]
    live.watch(tmp_path, ["a", "b"], jobs, refresh_s=0.01, live=True)
    assert read_status(tmp_path, "b")["stage"] == "failed"
    assert read_status(tmp_path, "b")["error"] == "job ended (OUT_OF_MEMORY) while the scene was training: Killed"
    out = buf.getvalue()
    assert "nvsmask3d benchmark" in out and "training" in out and "done: 1  failed: 1" in out
