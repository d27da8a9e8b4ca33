"""Inputs of real captures: tracker-noise poses train, and poses, depth maps, points, intrinsics and scene names
that cannot be right are one line naming the file, before any training."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nvsmask3d.console import UserInputError

REPO = Path(__file__).resolve().parents[2]
REAL_ROOM0 = REPO.parent / "shared" / "data" / "replica-room0"
needs_room0 = pytest.mark.skipif(not REAL_ROOM0.is_dir(), reason=f"real Replica frames not found at {REAL_ROOM0}")


def _demo_copy(tiny_demo_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "root"
    shutil.copytree(tiny_demo_root, root)
    return root


def _parse(data: Path, **kwargs):
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    return ReplicaDataParserConfig(data=data, **kwargs).setup().get_dataparser_outputs("train")


def _refusal(data: Path, **kwargs) -> str:
    with pytest.raises(UserInputError) as exc:
        _parse(data, **kwargs)
    return str(exc.value)


def _ns_train(data: Path, out: Path) -> subprocess.CompletedProcess:
    """``ns-train nvsmask3d`` as a real process (its exit status and its one line)."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "COLUMNS": "400",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [str(Path(sys.executable).with_name("ns-train")), "nvsmask3d", "--data", str(data), "--machine.device-type",
         "cpu", "--vis", "tensorboard", "--output-dir", str(out), "--max-num-iterations", "2",
         "--pipeline.model.rasterizer", "torch"],
        capture_output=True, text=True, env=env, timeout=300, cwd=out.parent,
    )


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stdout + proc.stderr
    errors = [line for line in (proc.stdout + proc.stderr).splitlines() if line.startswith("error:")]
    assert len(errors) == 1, errors
    return errors[0]


# ------------------------------------------------------------------------------------------------------ poses


@pytest.fixture(scope="module")
def room0_3_decimals(tmp_path_factory) -> Path:
    """room0 with its trajectory written with 3 decimals (rotations orthonormal only to ~1e-3), frames copied (the
    dataparser reads no frame through a link that leaves the scene folder)."""
    scene = tmp_path_factory.mktemp("room0_rounded") / "room0"
    scene.mkdir()
    shutil.copytree(REAL_ROOM0 / "results", scene / "results")
    shutil.copy(REAL_ROOM0 / "cam_params.json", scene / "cam_params.json")
    traj = np.loadtxt(REAL_ROOM0 / "traj.txt")
    np.savetxt(scene / "traj.txt", traj, fmt="%.3f")
    return scene


@needs_room0
def test_poses_with_3_decimals_keep_every_frame_and_train(room0_3_decimals: Path, tmp_path: Path, capsys) -> None:
    from nvsmask3d.datasets.base import orthonormal_deviation
    from nvsmask3d.train_run import build_trainer_config, train

    rounded = np.loadtxt(room0_3_decimals / "traj.txt").reshape(-1, 4, 4)
    deviation = orthonormal_deviation(rounded[:, :3, :3])
    assert 1e-4 < deviation.max() < 2e-3 and (deviation > 1e-4).all()  # what a 1e-4 rule refused, every frame
    capsys.readouterr()
    points = tmp_path / "points"
    outputs = _parse(room0_3_decimals, cache_dir=points, voxel_size=0.1, fusion_pixel_stride=8)
    lines = [line for line in capsys.readouterr().out.splitlines() if "re-orthonormalised" in line]
    assert lines == [f"{room0_3_decimals}: re-orthonormalised the rotations of 20 of 20 frame(s) (largest "
                     f"max|RᵀR − I| {deviation.max():.2g})"]
    assert outputs.metadata["scene"].frame_indices == list(range(20))
    R = outputs.cameras.camera_to_worlds[:, :, :3].double().numpy()
    assert orthonormal_deviation(R).max() < 1e-6
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    # the corrected cameras stay where the rounded trajectory put them
    np.testing.assert_allclose(outputs.cameras.camera_to_worlds[:, :, 3].double().numpy(), rounded[:, :3, 3],
                               atol=1e-6)

    config = build_trainer_config(room0_3_decimals.parent, "room0", tmp_path / "out", steps=2, rasterizer="torch",
                                  device_type="cpu", timestamp="t")
    parser = config.pipeline.datamanager.dataparser
    parser.cache_dir, parser.voxel_size, parser.fusion_pixel_stride = points, 0.1, 8
    trainer = train(config)
    assert [p.name for p in trainer.checkpoint_dir.glob("*.ckpt")] == ["step-000000001.ckpt"]


def _pose_refusal(tiny_demo_root: Path, tmp_path: Path, change) -> str:
    root = _demo_copy(tiny_demo_root, tmp_path)
    path = root / "demo" / "poses" / "3.txt"
    c2w = np.loadtxt(path)
    change(c2w)
    np.savetxt(path, c2w)
    return _refusal(root, sequence="demo")


def test_scaled_pose_is_refused_by_name(tiny_demo_root: Path, tmp_path: Path) -> None:
    def scale(c2w):
        c2w[:3, :3] *= 1.1

    assert _pose_refusal(tiny_demo_root, tmp_path, scale) == (
        f"{tmp_path / 'root' / 'demo'}: poses/3.txt: rotation has scale 1.100 (not a rigid pose); fix the pose or "
        "remove the frame")


def test_sheared_pose_is_refused_by_name(tiny_demo_root: Path, tmp_path: Path) -> None:
    def shear(c2w):
        c2w[:3, :3] = c2w[:3, :3] @ np.array([[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])

    assert _pose_refusal(tiny_demo_root, tmp_path, shear) == (
        f"{tmp_path / 'root' / 'demo'}: poses/3.txt: rotation has shear (singular values 1.105, 1.000, 0.905) (not a "
        "rigid pose); fix the pose or remove the frame")


def test_reflected_pose_stops_ns_train_in_one_line(tiny_demo_root: Path, tmp_path: Path) -> None:
    root = _demo_copy(tiny_demo_root, tmp_path)
    path = root / "demo" / "poses" / "3.txt"
    c2w = np.loadtxt(path)
    c2w[:3, 0] *= -1
    np.savetxt(path, c2w)
    out = tmp_path / "out"
    proc = _ns_train(root / "demo", out)
    assert _one_error_line(proc) == (f"error: {root / 'demo'}: poses/3.txt: rotation is a reflection (det -1) (not a "
                                     "rigid pose); fix the pose or remove the frame")
    assert list(out.rglob("*.ckpt")) == []


# ------------------------------------------------------------------------------------------------------ depth


def test_8_bit_depth_map_stops_ns_train_in_one_line(tiny_demo_root: Path, tmp_path: Path) -> None:
    import cv2

    root = _demo_copy(tiny_demo_root, tmp_path)
    path = root / "demo" / "depth" / "5.png"
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert cv2.imwrite(str(path), (depth // 256).astype(np.uint8))
    out = tmp_path / "out"
    proc = _ns_train(root / "demo", out)
    assert _one_error_line(proc) == (
        f"error: {path}: depth map is 8-bit or colour (image mode L); expected a single-channel 16-bit PNG (8 bits "
        "cannot hold depth: export the sensor depth at 16 bits)")
    assert list(out.rglob("*.ckpt")) == []


def test_all_zero_depth_maps_are_refused(tiny_demo_root: Path, tmp_path: Path) -> None:
    import cv2

    root = _demo_copy(tiny_demo_root, tmp_path)
    for path in (root / "demo" / "depth").glob("*.png"):
        assert cv2.imwrite(str(path), np.zeros((48, 64), np.uint16))
    assert _refusal(root, sequence="demo") == (
        f"{root / 'demo' / 'depth' / '0.png'}: depth map has no valid pixel (all 0), nor have the 7 other depth maps "
        "checked of 60; restore the depth maps from the dataset")


def test_depth_scale_that_does_not_fit_the_maps_is_refused(tiny_demo_root: Path, tmp_path: Path) -> None:
    import cv2

    root = _demo_copy(tiny_demo_root, tmp_path)
    for path in (root / "demo" / "depth").glob("*.png"):
        assert cv2.imwrite(str(path), np.full((48, 64), 13107, np.uint16))  # 2 m at Replica's 6553.5 per metre
    assert len(_parse(root, sequence="demo").image_filenames) == 60
    assert _refusal(root, sequence="demo", depth_scale=1.0) == (
        f"{root / 'demo' / 'depth' / '0.png'}: median depth of 8 depth maps is 1.31e+04 m at a depth scale of 1 "
        "values per metre, outside the plausible 0.05 to 100 m; check the depth scale (depth_scale) or the depth maps")


@needs_room0
def test_real_room0_depth_passes_the_checks() -> None:
    from nvsmask3d.data.depth import check_depth_maps

    paths = sorted((REAL_ROOM0 / "results").glob("depth*.png"))
    assert len(paths) == 20
    check_depth_maps(paths, 6553.5)  # raises on a map that cannot be right


# ------------------------------------------------------------------------------------- points and intrinsics


def test_nan_mesh_vertices_are_refused_with_their_count(tiny_demo_root: Path, tmp_path: Path) -> None:
    from plyfile import PlyData

    root = _demo_copy(tiny_demo_root, tmp_path)
    mesh = root / "demo" / "demo_mesh.ply"
    ply = PlyData.read(str(mesh), mmap=False)
    vertex = ply["vertex"].data
    vertex["x"][[3, 10]] = np.nan
    vertex["z"][20] = np.inf
    ply.write(str(mesh))
    assert _refusal(root, sequence="demo") == (
        f"{mesh}: 3 of {len(vertex)} vertices have NaN or infinite coordinates; repair or re-export the points")


def test_nan_principal_point_is_named(tiny_demo_root: Path, tmp_path: Path) -> None:
    root = _demo_copy(tiny_demo_root, tmp_path)
    path = root / "demo" / "intrinsics.txt"
    K = np.loadtxt(path)
    K[0, 2] = np.nan
    np.savetxt(path, K)
    assert _refusal(root, sequence="demo") == (
        f"{path}: intrinsics need a finite principal point (got cx=nan, cy={float(K[1, 2])})")
    K[0, 2], K[1, 1] = 32.0, np.nan
    np.savetxt(path, K)
    assert _refusal(root, sequence="demo") == (
        f"{path}: intrinsics need finite, positive focal lengths (got fx={float(K[0, 0])}, fy=nan)")


def test_nan_in_cam_params_json_is_named(tmp_path: Path) -> None:
    import json

    from nvsmask3d.data.io import read_cam_params_json

    path = tmp_path / "cam_params.json"
    path.write_text(json.dumps({"camera": {"w": 64, "h": 48, "fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": float("nan")}}))
    with pytest.raises(UserInputError) as exc:
        read_cam_params_json(path)
    assert str(exc.value) == f"{path}: intrinsics need a finite principal point (got cx=31.5, cy=nan)"


# ------------------------------------------------------------------------------------------------- scene names

LONGEST = "é" * 123  # 246 bytes: <scene>_mesh.ply is 255 bytes


def test_the_longest_scene_name_makes_and_parses_a_scene(tmp_path: Path) -> None:
    from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene

    generate_demo_scene(DemoSceneConfig(output=tmp_path, scene=LONGEST, width=16, height=16, num_frames=2))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ground_truth", "replica_masks", LONGEST]  # no staging left
    outputs = _parse(tmp_path, sequence=LONGEST)
    assert outputs.metadata["scene"].points_path == tmp_path / LONGEST / f"{LONGEST}_mesh.ply"


def test_a_scene_name_too_long_for_its_files_is_one_line(cli, tmp_path: Path) -> None:
    out = tmp_path / "data"
    result = cli("demo-scene", "--output", out, "--scene", LONGEST + "a", "--width", "16", "--height", "16")
    assert result.code == 2
    assert result.lines == ["error: --scene: a name of 247 bytes is too long for the scene's files (<scene>_mesh.ply "
                            "must fit in 255 bytes); use at most 246 bytes"]
    assert not out.exists()


def test_temporary_names_beside_a_255_byte_file_fit(tmp_path: Path) -> None:
    from nvsmask3d.data.io import atomic_write_bytes, staging_directory

    path = tmp_path / ("x" * 255)
    atomic_write_bytes(path, b"data")
    assert path.read_bytes() == b"data" and sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    with staging_directory(tmp_path, f".{'y' * 250}.partial-") as staging:
        assert staging.is_dir() and len(staging.name) < 80
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_fused_cloud_of_a_long_scene_name_gets_a_short_file_name(tmp_path: Path) -> None:
    from nvsmask3d.data.rgbd_fusion import FusionSettings, RGBDFrame, fused_points_path

    name = "r" * 250
    frames = [RGBDFrame(tmp_path / name / "a.jpg", tmp_path / name / "a.png", np.eye(3), np.eye(4))]
    path = fused_points_path(frames, FusionSettings(1000.0, 0.01, 1, None), tmp_path, name)
    assert path.parent == tmp_path and len(path.name.encode()) <= 255
    assert path.name.startswith("r" * 40) and path.name.endswith(".ply")
    path.write_bytes(b"")  # a name the filesystem takes
