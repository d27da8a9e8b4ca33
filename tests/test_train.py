"""Training nvsmask3d on CPU keeps Gaussian i = point i: means bit-equal to the points, count unchanged."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch


def _points_of(scene_dir: Path) -> np.ndarray:
    from plyfile import PlyData

    vertex = PlyData.read(str(scene_dir / f"{scene_dir.name}_mesh.ply"))["vertex"]
    return np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float32)


def _latest_checkpoint(base_dir: Path) -> Path:
    ckpts = sorted((base_dir / "nerfstudio_models").glob("step-*.ckpt"))
    assert ckpts, f"no checkpoint under {base_dir}"
    return ckpts[-1]


@pytest.mark.slow
def test_cpu_training_keeps_means_and_count(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.train_run import build_trainer_config, train

    config = build_trainer_config(
        tiny_demo_root, "demo", tmp_path / "outputs", steps=6, rasterizer="torch", device_type="cpu",
        eval_interval=8, timestamp="t",
    )
    trainer = train(config)
    model = trainer.pipeline.model
    points = _points_of(tiny_demo_root / "demo")
    state = torch.load(_latest_checkpoint(config.get_base_dir()), map_location="cpu", weights_only=False)["pipeline"]
    means = state["_model.gauss_params.means"]
    assert means.shape == (points.shape[0], 3)
    assert torch.equal(means, torch.from_numpy(points)), "means must equal the input points bit for bit"
    for name in ["scales", "quats", "features_dc", "features_rest", "opacities"]:
        assert state[f"_model.gauss_params.{name}"].shape[0] == points.shape[0], name
    assert not model.gauss_params["means"].requires_grad
    # Training did something: colours and opacities moved away from their initial values.
    init_opacity = torch.logit(torch.tensor(0.1))
    assert not torch.allclose(state["_model.gauss_params.opacities"], init_opacity.expand(points.shape[0], 1))
    # The means have no optimiser at all.
    assert "means" not in trainer.optimizers.optimizers


def test_initial_colours_follow_point_order(tiny_demo_root: Path) -> None:
    """The model's initial SH DC is the points' colours in file order (no permutation)."""
    from nerfstudio.models.splatfacto import SH2RGB
    from plyfile import PlyData

    from nvsmask3d.model import NVSMask3DModelConfig

    vertex = PlyData.read(str(tiny_demo_root / "demo" / "demo_mesh.ply"))["vertex"]
    xyz = torch.from_numpy(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1).astype(np.float32))
    rgb = torch.from_numpy(np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1).astype(np.uint8))
    from nerfstudio.data.scene_box import SceneBox

    model = NVSMask3DModelConfig(rasterizer="torch").setup(
        scene_box=SceneBox(torch.tensor([[-5.0, -5, -5], [5, 5, 5]])), num_train_data=1, seed_points=(xyz, rgb)
    )
    assert torch.equal(model.means.data, xyz)
    assert torch.allclose(SH2RGB(model.features_dc.data), rgb.float() / 255, atol=1e-6)
    assert model.num_points == xyz.shape[0]


def _ns(cmd: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / cmd[0]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run([str(exe), *cmd[1:]], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


def test_ns_train_lists_method_and_dataparser(tmp_path: Path) -> None:
    out = _ns(["ns-train", "--help"], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "nvsmask3d" in out.stdout
    out = _ns(["ns-train", "nvsmask3d", "--help"], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "nvsmask3d-replica" in out.stdout
    assert "rasterizer" in out.stdout


@pytest.mark.slow
def test_ns_train_scene_folder_default_dataparser(tiny_demo_root: Path, tmp_path: Path) -> None:
    """`ns-train nvsmask3d --data <scene folder>` (no dataparser named) trains on CPU."""
    out = _ns(
        [
            "ns-train", "nvsmask3d", "--data", str(tiny_demo_root / "demo"), "--max-num-iterations", "3",
            "--machine.device-type", "cpu", "--vis", "tensorboard", "--pipeline.model.rasterizer", "torch",
            "--output-dir", str(tmp_path / "out"), "--timestamp", "t", "--steps-per-save", "3",
        ],
        tmp_path,
    )
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-3000:])
    ckpt = _latest_checkpoint(tmp_path / "out" / "demo" / "nvsmask3d" / "t")
    state = torch.load(ckpt, map_location="cpu", weights_only=False)["pipeline"]
    assert torch.equal(state["_model.gauss_params.means"], torch.from_numpy(_points_of(tiny_demo_root / "demo")))


def test_ns_train_with_the_viewer_returns_once_trained(tiny_demo_root: Path, tmp_path: Path) -> None:
    """With the viewer on (nerfstudio's default --vis), `ns-train nvsmask3d` returns after training instead of
    waiting at "Use ctrl+c to quit" (the method's viewer.quit_on_train_completion)."""
    from nvsmask3d.testing.viewer import free_port

    out = _ns(
        [
            "ns-train", "nvsmask3d", "--data", str(tiny_demo_root / "demo"), "--max-num-iterations", "2",
            "--machine.device-type", "cpu", "--vis", "viewer", "--viewer.websocket-port", str(free_port()),
            "--pipeline.model.rasterizer", "torch", "--output-dir", str(tmp_path / "out"), "--timestamp", "t",
        ],
        tmp_path,
    )
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-3000:])
    assert "Training Finished" in out.stdout and "ctrl+c to quit" not in out.stdout.lower()


def test_ns_train_bad_path_is_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_scene"
    out = _ns(["ns-train", "nvsmask3d", "--data", str(missing), "--machine.device-type", "cpu", "--vis", "tensorboard",
               "--output-dir", str(tmp_path / "out")], tmp_path)
    assert out.returncode != 0
    combined = out.stdout + out.stderr
    assert str(missing) in combined
    assert "Traceback" not in combined
