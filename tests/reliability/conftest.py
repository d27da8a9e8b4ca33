"""Fixtures of the reliability tests: the ``nvsmask3d`` command run in-process, and a tiny random-weight CLIP."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Callable

import pytest


@pytest.fixture
def cli(capsys) -> Callable[..., SimpleNamespace]:
    """``cli("eval", "--load-config", ...)`` runs the command as the console script does and returns its exit
    code and its output lines (stdout and stderr together, blank lines dropped)."""
    import tyro

    from nvsmask3d.scripts.cli import Commands, run

    def call(*args: str) -> SimpleNamespace:
        capsys.readouterr()
        code = 0
        try:
            run(tyro.cli(Commands, args=[str(a) for a in args]))
        except SystemExit as exc:
            code = exc.code
        out = capsys.readouterr()
        lines = [line for line in (out.out + out.err).splitlines() if line.strip()]
        return SimpleNamespace(code=code, lines=lines, text="\n".join(lines))

    return call


@pytest.fixture(scope="session")
def tiny_clip_args():
    """CLIP flags of the tiny open_clip test model with seeded random weights (no file, no network)."""
    from nvsmask3d.features.clip import TINY_TEST_MODEL, register_tiny_test_model

    register_tiny_test_model()
    return ["--clip.model", TINY_TEST_MODEL, "--clip.pretrained", "None", "--clip.device", "cpu"]


@pytest.fixture
def labelling_calls(monkeypatch):
    """Records the scenes ``nvsmask3d eval`` labels (views, prompts, CLIP), still labelling them (the command imports
    ``evaluate_scene`` from the labelling module when it runs)."""
    from nvsmask3d.eval import labelling

    calls = []
    real = labelling.evaluate_scene

    def recording(trained, *args, **kwargs):
        calls.append(trained.name)
        return real(trained, *args, **kwargs)

    monkeypatch.setattr(labelling, "evaluate_scene", recording)
    return calls
