"""Trained runs for tests that write beside them."""

from __future__ import annotations

from pathlib import Path


def run_copy(config_path: Path, dest: Path) -> Path:
    """A copy of a trained run's config.yml in ``dest/run``: the same scene and checkpoint, its own caches."""
    copy = dest / "run" / "config.yml"
    copy.parent.mkdir(parents=True)
    copy.write_text(config_path.read_text())
    return copy
