"""Shared fixtures: a small demo scene generated once per test session, the ``nvsmask3d`` command run in-process
and a tiny random-weight CLIP."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import pytest

# Tests never download weights: with the hub offline a missing model fails at once instead of after retries
# (set before huggingface_hub is imported, which reads it then).
os.environ.setdefault("HF_HUB_OFFLINE", "1")


#: What makes a test end to end (``make test`` runs them, ``make test-fast`` leaves them out): a trained demo run, the
#: browser, or the reliability suite (every command run as users run it, one module per case it guards).
END_TO_END_FIXTURES = frozenset({"tiny_trained_demo", "chromium"})
END_TO_END_FOLDERS = ("reliability",)


@pytest.hookimpl(tryfirst=True)  # before the -m selection reads the markers
def pytest_collection_modifyitems(config, items) -> None:
    # `-m "not e2e"` is the fast unit suite; the marker follows from what a test uses, so no test is forgotten.
    for item in items:
        folder = Path(str(item.fspath)).relative_to(Path(__file__).parent).parts[0]
        if (folder in END_TO_END_FOLDERS or END_TO_END_FIXTURES & set(getattr(item, "fixturenames", ()))
                or item.get_closest_marker("slow")):
            item.add_marker(pytest.mark.e2e)


def pytest_configure(config) -> None:
    # Under pytest-xdist, share the cores between workers instead of oversubscribing them.
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        import torch

        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def tiny_demo_root(tmp_path_factory) -> Path:
    """A demo scene at 64x48 in the OpenYOLO3D Replica layout; returns the dataset root (scene ``demo``)."""
    from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene

    root = tmp_path_factory.mktemp("demo_root")
    generate_demo_scene(DemoSceneConfig(output=root, width=64, height=48, num_frames=60, seed=0))
    return root


@pytest.fixture(scope="session")
def tiny_demo_scene(tiny_demo_root: Path):
    """The tiny demo scene through the Replica dataparser: (dataparser outputs, points [N,3], GT ids [N])."""
    import numpy as np
    import torch

    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    outputs = ReplicaDataParserConfig(data=tiny_demo_root, sequence="demo").setup().get_dataparser_outputs("train")
    points = outputs.metadata["points3D_xyz"].float()
    gt = np.loadtxt(tiny_demo_root / "ground_truth" / "demo.txt", dtype=np.int64)
    return outputs, points, torch.from_numpy(gt)


@pytest.fixture(scope="session")
def tiny_trained_demo(tiny_demo_root: Path, tmp_path_factory):
    """nvsmask3d trained on the tiny demo scene on CPU (torch rasterizer): (model in eval mode, config.yml path)."""
    from nvsmask3d.train_run import build_trainer_config, train

    out = tmp_path_factory.mktemp("trained")
    config = build_trainer_config(
        tiny_demo_root, "demo", out, steps=300, rasterizer="torch", device_type="cpu", timestamp="t"
    )
    trainer = train(config)
    model = trainer.pipeline.model
    model.eval()
    return model, config.get_base_dir() / "config.yml"


@pytest.fixture(scope="session")
def chromium() -> str:
    """The headless Chromium of the screenshot tests. ``make install-test`` installs it; without it the tests skip
    on a developer's machine and fail under CI (``CI=true``), where a skipped screenshot test would hide a defect."""
    from nvsmask3d.testing.browser import find_chromium

    binary = find_chromium()
    if binary is None:
        message = "no Chromium for the screenshot tests (apt-get install chromium, or set NVSMASK3D_CHROMIUM)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(message)
        pytest.skip(message)
    return binary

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
