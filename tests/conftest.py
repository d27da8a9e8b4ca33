"""Shared fixtures: a small demo scene generated once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Tests never download weights: with the hub offline a missing model fails at once instead of after retries
# (set before huggingface_hub is imported, which reads it then).
os.environ.setdefault("HF_HUB_OFFLINE", "1")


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
