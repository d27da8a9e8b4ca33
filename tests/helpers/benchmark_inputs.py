"""Benchmark test inputs: tiny demo scenes of different seeds, a tiny CLIP saved to files, the command line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Sequence

import nvsmask3d

REPO = Path(nvsmask3d.__file__).resolve().parents[1]
# Coarse tessellation: about 10k points per scene, so CPU training and the interpolated renders stay short.
SCENE_ARGS = dict(width=48, height=36, num_frames=16, room_spacing=0.25, object_spacing=0.08, texture_spacing=0.025,
                  min_object_vertices=120)


def make_scenes(root: Path, seeds: Dict[str, int]) -> Path:
    """Demo scenes ``name -> seed`` under one dataset root."""
    from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene

    for name, seed in seeds.items():
        generate_demo_scene(DemoSceneConfig(output=root, scene=name, seed=seed, **SCENE_ARGS))
    return root


def write_tiny_clip(d: Path) -> Dict[str, Path]:
    """The tiny test architecture as an open_clip JSON and seeded random weights in a file (also registered in this
    process)."""
    import open_clip
    import torch

    from nvsmask3d.features.clip import TINY_TEST_MODEL, TINY_TEST_MODEL_CONFIG, register_tiny_test_model

    d.mkdir(parents=True, exist_ok=True)
    cfg = d / f"{TINY_TEST_MODEL}.json"
    cfg.write_text(json.dumps(TINY_TEST_MODEL_CONFIG))
    register_tiny_test_model()
    torch.manual_seed(0)
    weights = d / "tiny.pt"
    torch.save(open_clip.create_model(TINY_TEST_MODEL, pretrained=None).state_dict(), weights)
    return {"name": TINY_TEST_MODEL, "config": cfg, "weights": weights}


def clip_args(tiny_clip: Dict[str, Path]) -> List[str]:
    """The tiny CLIP as ``nvsmask3d benchmark`` options (its architecture JSON registered in every worker)."""
    return ["--clip.model", str(tiny_clip["name"]), "--clip.model-config", str(tiny_clip["config"]),
            "--clip.checkpoint", str(tiny_clip["weights"]), "--clip.pretrained", "None"]


def run_cli(args: Sequence[str], cwd: Path, env: Dict[str, str] = None, timeout: int = 1800):
    """``nvsmask3d ARGS`` with this checkout's package first on the path (the workers inherit it)."""
    full_env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                "HF_HUB_OFFLINE": "1", "COLUMNS": "200", **(env or {})}
    return subprocess.run([sys.executable, "-m", "nvsmask3d.scripts.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=full_env)


def truncate(path: Path) -> bytes:
    """Cut a file to half its size; returns the original bytes (to repair it)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return data
