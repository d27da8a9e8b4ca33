"""Shared fixtures: a small demo scene generated once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def tiny_demo_root(tmp_path_factory) -> Path:
    """A demo scene at 64x48 in the OpenYOLO3D Replica layout; returns the dataset root (scene ``demo``)."""
    from nvsmask3d.demo.scene import DemoSceneConfig, generate_demo_scene

    root = tmp_path_factory.mktemp("demo_root")
    generate_demo_scene(DemoSceneConfig(output=root, width=64, height=48, num_frames=60, seed=0))
    return root
