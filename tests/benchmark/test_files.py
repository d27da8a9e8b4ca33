"""The benchmark folder's files: a log's most telling error line."""

from __future__ import annotations

from pathlib import Path

from nvsmask3d.benchmark.files import last_error_line


def test_last_error_line(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    assert last_error_line(log) is None
    log.write_text("step 1\nTraceback (most recent call last):\n  File x\nOSError: image file is truncated\n"
                   "a later line\n")
    assert last_error_line(log) == "OSError: image file is truncated"
    log.write_text("srun: launch\nslurmstepd: error: *** JOB 7 ON vm CANCELLED AT 2026-01-01T00:00:00 ***\n\n")
    assert last_error_line(log) == "slurmstepd: error: *** JOB 7 ON vm CANCELLED AT 2026-01-01T00:00:00 ***"
    log.write_text("slurmstepd-vm: error: *** JOB 1 ON vm CANCELLED AT 2026-12-16T15:30:55 ***\n"
                   "srun: forcing job termination\nsrun: error: vm: task 0: Killed\nsrun: Force Terminated\n")
    assert last_error_line(log) == "slurmstepd-vm: error: *** JOB 1 ON vm CANCELLED AT 2026-12-16T15:30:55 ***"
    log.write_text("all fine\nthe end\n")
    assert last_error_line(log) == "the end"
