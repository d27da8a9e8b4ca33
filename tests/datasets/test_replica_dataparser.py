"""Tests for the nvsmask3d-replica dataparser: both layouts on tiny fake datasets, bad input, real data."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

W, H = 16, 12
K = np.array([[14.0, 0.0, 7.5], [0.0, 15.0, 5.5], [0.0, 0.0, 1.0]])
REAL_ROOM0 = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "replica-room0"


def _rot(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    x, y, z = axis
    Kx = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def pose_of(i: int) -> np.ndarray:
    """A hand-made OpenCV camera-to-world for frame i."""
    c2w = np.eye(4)
    c2w[:3, :3] = _rot([0.2, 1.0, -0.3], 0.15 * i + 0.1)
    c2w[:3, 3] = [0.1 * i, 0.2, -0.3 + 0.01 * i]
    return c2w


def _write_rgb(path: Path, seed: int, size=(W, H)):
    import cv2

    img = np.random.default_rng(seed).integers(0, 256, size=(size[1], size[0], 3)).astype(np.uint8)
    assert cv2.imwrite(str(path), img)


def _write_depth(path: Path, value: int = 13107, size=(W, H)):
    import cv2

    assert cv2.imwrite(str(path), np.full((size[1], size[0]), value, np.uint16))


def _mesh_points(n=30, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 2, size=(n, 3)).astype(np.float32), rng.integers(0, 256, size=(n, 3)).astype(np.uint8)


def make_openyolo3d(root: Path, name: str = "office0", n: int = 12, mesh: bool = True) -> Path:
    from nvsmask3d.data.io import write_ply_points

    scene = root / name
    for sub in ("color", "depth", "poses"):
        (scene / sub).mkdir(parents=True)
    for i in range(n):
        _write_rgb(scene / "color" / f"{i}.jpg", i)
        _write_depth(scene / "depth" / f"{i}.png")
        np.savetxt(scene / "poses" / f"{i}.txt", pose_of(i))
    K4 = np.eye(4)
    K4[:3, :3] = K
    np.savetxt(scene / "intrinsics.txt", K4)
    if mesh:
        write_ply_points(scene / f"{name}_mesh.ply", *_mesh_points())
    return scene


def make_niceslam(parent: Path, name: str = "room0", n: int = 6, scale: float = 1000.0, mesh: bool = True,
                  depth_size=(W // 2, H // 2)) -> Path:
    from nvsmask3d.data.io import write_ply_points

    scene = parent / name
    (scene / "results").mkdir(parents=True)
    for i in range(n):
        _write_rgb(scene / "results" / f"frame{i:06d}.jpg", i)
        _write_depth(scene / "results" / f"depth{i:06d}.png", value=2000, size=depth_size)
    np.savetxt(scene / "traj.txt", np.stack([pose_of(i).reshape(-1) for i in range(n)]))
    cam = {"w": W, "h": H, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "scale": scale}
    (parent / "cam_params.json").write_text(json.dumps({"camera": cam}))
    if mesh:
        write_ply_points(parent / f"{name}_mesh.ply", *_mesh_points(seed=1))
    return scene


def parse(split="train", **kwargs):
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    return ReplicaDataParserConfig(**kwargs).setup().get_dataparser_outputs(split=split)


def expected_gl(c2w_cv: np.ndarray) -> np.ndarray:
    """OpenGL camera-to-world written out by hand: x kept, y and z camera axes negated, centre kept."""
    R, t = c2w_cv[:3, :3], c2w_cv[:3, 3]
    return np.stack([R[:, 0], -R[:, 1], -R[:, 2], t], axis=1)


# ------------------------------------------------------------------------------------------------------------


def test_openyolo3d_layout(tmp_path):
    import torch
    from nerfstudio.cameras.cameras import CameraType

    root = tmp_path / "replica"
    scene = make_openyolo3d(root)
    out = parse(data=root, sequence="office0", cache_dir=tmp_path / "points")
    md = out.metadata
    assert md["scene"].layout == "openyolo3d" and md["scene"].scene_name == "office0"
    assert md["scene"].frame_indices == list(range(12))
    # numeric sort: 10.jpg after 9.jpg
    assert [p.name for p in out.image_filenames] == [f"{i}.jpg" for i in range(12)]
    assert [p.name for p in md["depth_filenames"]] == [f"{i}.png" for i in range(12)]
    assert all(p.parent == scene / "depth" for p in md["depth_filenames"])
    assert md["depth_unit_scale_factor"] == pytest.approx(1 / 6553.5)
    assert md["scene"].depth_size == (W, H)
    cams = out.cameras
    assert cams.camera_to_worlds.shape == (12, 3, 4)
    assert torch.all(cams.fx == 14.0) and torch.all(cams.fy == 15.0)
    # intrinsics.txt holds cx 7.5, cy 5.5: integer pixel centres (the middle of a 16x12 image); the dataparser
    # converts them once to the continuous convention (pixel j covers [j, j + 1)): 7.5 + 0.5 = 8.0, 5.5 + 0.5 = 6.0
    assert torch.all(cams.cx == 8.0) and torch.all(cams.cy == 6.0)
    assert torch.all(cams.width == W) and torch.all(cams.height == H)
    assert torch.all(cams.camera_type == CameraType.PERSPECTIVE.value)
    # points: mesh vertices in file order
    xyz, rgb = _mesh_points()
    assert md["points3D_xyz"].dtype == torch.float32 and md["points3D_rgb"].dtype == torch.uint8
    assert md["points3D_xyz"].numpy().tobytes() == xyz.tobytes()
    assert md["points3D_rgb"].numpy().tobytes() == rgb.tobytes()
    assert md["scene"].points_path == scene / "office0_mesh.ply" and md["scene"].points_source == "mesh"
    assert md["scene"].proposals_path is None and md["scene"].gt_path is None
    # no re-orientation or rescaling; scene box = point bounds + margin
    assert out.dataparser_scale == 1.0
    assert torch.equal(out.dataparser_transform, torch.eye(4)[:3])
    np.testing.assert_allclose(out.scene_box.aabb.numpy(), [xyz.min(0) - 0.1, xyz.max(0) + 0.1], atol=1e-6)
    assert not (tmp_path / "points").exists()  # nothing fused, nothing written


@pytest.mark.parametrize("layout", ["openyolo3d", "nice-slam"])
def test_pose_conversion_exact(tmp_path, layout):
    scene = make_openyolo3d(tmp_path) if layout == "openyolo3d" else make_niceslam(tmp_path)
    out = parse(data=scene)
    c2w = out.cameras.camera_to_worlds.double().numpy()
    for i, frame in enumerate(out.metadata["scene"].frame_indices):
        np.testing.assert_allclose(c2w[i], expected_gl(pose_of(frame)), atol=1e-6)
    # the OpenGL camera looks down its -z: the OpenCV optical axis (+z column of the dataset pose)
    np.testing.assert_allclose(-c2w[3][:, 2], pose_of(3)[:3, 2], atol=1e-6)
    assert np.allclose(np.linalg.det(c2w[:, :, :3]), 1.0, atol=1e-5)


def test_niceslam_layout_depth_scale_and_mesh_beside(tmp_path):
    parent = tmp_path / "Replica"
    scene = make_niceslam(parent, scale=1000.0)
    out = parse(data=parent, sequence="room0")
    md = out.metadata
    assert md["scene"].layout == "nice-slam" and md["scene"].scene_name == "room0"
    assert [p.name for p in out.image_filenames] == [f"frame{i:06d}.jpg" for i in range(6)]
    assert [p.name for p in md["depth_filenames"]] == [f"depth{i:06d}.png" for i in range(6)]
    assert md["depth_unit_scale_factor"] == pytest.approx(1e-3)  # cam_params.json scale
    assert md["scene"].depth_size == (W // 2, H // 2)  # depth maps smaller than the images
    assert int(out.cameras.width[0]) == W and int(out.cameras.height[0]) == H
    assert md["scene"].points_path == parent / "room0_mesh.ply"
    xyz, _ = _mesh_points(seed=1)
    assert md["points3D_xyz"].numpy().tobytes() == xyz.tobytes()
    # an explicit depth scale wins over cam_params.json
    assert parse(data=scene, depth_scale=5000.0).metadata["depth_unit_scale_factor"] == pytest.approx(1 / 5000)
    # cam_params.json in the scene folder is preferred over the parent's
    cam = json.loads((parent / "cam_params.json").read_text())
    cam["camera"]["scale"] = 4000.0
    (scene / "cam_params.json").write_text(json.dumps(cam))
    assert parse(data=scene).metadata["depth_unit_scale_factor"] == pytest.approx(1 / 4000)


def test_intrinsics_rescaled_to_image_size(tmp_path):
    scene = make_niceslam(tmp_path)
    cam = json.loads((tmp_path / "cam_params.json").read_text())
    cam["camera"].update(w=2 * W, h=2 * H, fx=2 * K[0, 0], fy=2 * K[1, 1], cx=2 * K[0, 2] + 0.5, cy=2 * K[1, 2] + 0.5)
    (tmp_path / "cam_params.json").write_text(json.dumps(cam))
    cams = parse(data=scene).cameras
    assert float(cams.fx[0]) == pytest.approx(K[0, 0]) and float(cams.fy[0]) == pytest.approx(K[1, 1])
    # the file's cx = 2·7.5 + 0.5 = 15.5 (integer centres at 32x24) is 16.0 continuous; halved to 16x12: 8.0, i.e.
    # K[0, 2] + 0.5 (likewise cy: 2·5.5 + 0.5 = 11.5 -> 12.0 -> 6.0 = K[1, 2] + 0.5)
    assert float(cams.cx[0]) == pytest.approx(K[0, 2] + 0.5) and float(cams.cy[0]) == pytest.approx(K[1, 2] + 0.5)


def test_scene_resolution(tmp_path):
    from nvsmask3d.console import UserInputError

    root = tmp_path / "replica"
    make_openyolo3d(root, "office0", n=3)
    make_openyolo3d(root, "office1", n=3)
    (root / "replica_masks").mkdir()
    assert parse(data=root / "office1").metadata["scene"].scene_name == "office1"  # scene folder, no --sequence
    assert parse(data=root / "office1", sequence="office1").metadata["scene"].scene_name == "office1"
    assert parse(data=root, sequence="office0").metadata["scene"].scene_name == "office0"
    with pytest.raises(UserInputError, match=f"{root}.*--sequence.*office0, office1"):
        parse(data=root)
    with pytest.raises(UserInputError, match=f"{root / 'office9'}.*office0, office1"):
        parse(data=root, sequence="office9")


def test_proposals_and_gt_defaults(tmp_path):
    from nvsmask3d.console import UserInputError

    root = tmp_path / "replica"
    make_openyolo3d(root, n=3)
    (root / "replica_masks").mkdir()
    (root / "ground_truth").mkdir()
    (root / "replica_masks" / "office0.pt").write_bytes(b"x")
    (root / "ground_truth" / "office0.txt").write_text("0\n")
    md = parse(data=root, sequence="office0").metadata
    assert md["scene"].proposals_path == root / "replica_masks" / "office0.pt"
    assert md["scene"].gt_path == root / "ground_truth" / "office0.txt"
    own = tmp_path / "mine.pt"
    own.write_bytes(b"y")
    assert parse(data=root / "office0", proposals_path=own).metadata["scene"].proposals_path == own
    with pytest.raises(UserInputError, match="missing.pt"):
        parse(data=root / "office0", proposals_path=tmp_path / "missing.pt")


def test_nonfinite_poses_dropped_with_one_warning(tmp_path, capsys):
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    scene = make_openyolo3d(tmp_path)
    (scene / "poses" / "5.txt").write_text("inf inf inf inf\n" * 4)
    bad = pose_of(7)
    bad[0, 3] = np.nan
    np.savetxt(scene / "poses" / "7.txt", bad)
    parser = ReplicaDataParserConfig(data=scene).setup()
    train = parser.get_dataparser_outputs("train")
    val = parser.get_dataparser_outputs("val")
    out = capsys.readouterr().out
    assert out.count("non-finite") == 1
    assert "poses/5.txt" in out and "poses/7.txt" in out and "poses/6.txt" not in out
    expected = [i for i in range(12) if i not in (5, 7)]
    assert train.metadata["scene"].frame_indices == expected and val.metadata["scene"].frame_indices == expected
    assert [p.name for p in train.image_filenames] == [f"{i}.jpg" for i in expected]
    c2w = train.cameras.camera_to_worlds.double().numpy()
    np.testing.assert_allclose(c2w[5], expected_gl(pose_of(6)), atol=1e-6)  # frames stay paired with their poses


def test_noisy_rotations_corrected_and_nonrigid_poses_refused(tmp_path, capsys):
    from nvsmask3d.console import UserInputError
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    scene = make_openyolo3d(tmp_path)
    nearly = pose_of(9)
    nearly[:3, :3] *= 1 + 3e-3  # tracker noise: kept, its rotation made exact
    np.savetxt(scene / "poses" / "9.txt", nearly)
    train = ReplicaDataParserConfig(data=scene).setup().get_dataparser_outputs("train")
    out = capsys.readouterr().out
    assert "re-orthonormalised the rotations of 1 of 12 frame(s)" in out and "non-finite" not in out
    assert train.metadata["scene"].frame_indices == list(range(12))
    c2w = train.cameras.camera_to_worlds.double().numpy()
    np.testing.assert_allclose(c2w[9], expected_gl(pose_of(9)), atol=1e-6)
    mirrored = pose_of(8)
    mirrored[:3, 0] *= -1  # orthonormal, det -1
    np.savetxt(scene / "poses" / "8.txt", mirrored)
    with pytest.raises(UserInputError) as exc:
        ReplicaDataParserConfig(data=scene).setup().get_dataparser_outputs("train")
    assert str(exc.value) == (f"{scene}: poses/8.txt: rotation is a reflection (det -1) (not a rigid pose); fix the "
                              "pose or remove the frame")


def test_nonfinite_trajectory_line_named(tmp_path, capsys):
    scene = make_niceslam(tmp_path)
    traj = np.loadtxt(scene / "traj.txt")
    traj[2, :] = np.inf
    np.savetxt(scene / "traj.txt", traj)
    out = parse(data=scene)
    assert "traj.txt line 3 (frame 2)" in capsys.readouterr().out
    assert out.metadata["scene"].frame_indices == [0, 1, 3, 4, 5]


@pytest.mark.parametrize(
    "stride, interval, train, evals",
    [
        (1, 0, list(range(12)), list(range(12))),
        (2, 0, [0, 2, 4, 6, 8, 10], [0, 2, 4, 6, 8, 10]),
        (5, 0, [0, 5, 10], [0, 5, 10]),
        (1, 4, [1, 2, 3, 5, 6, 7, 9, 10, 11], [0, 4, 8]),
        (2, 3, [2, 4, 8, 10], [0, 6]),
        (3, 2, [3, 9], [0, 6]),
    ],
)
def test_stride_and_eval_interval(tmp_path, stride, interval, train, evals):
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    scene = make_openyolo3d(tmp_path)
    parser = ReplicaDataParserConfig(data=scene, frame_stride=stride, eval_interval=interval).setup()
    for split, frames in (("train", train), ("val", evals), ("test", evals)):
        out = parser.get_dataparser_outputs(split)
        assert out.metadata["scene"].frame_indices == frames, split
        assert [p.name for p in out.image_filenames] == [f"{i}.jpg" for i in frames]
        assert [p.name for p in out.metadata["depth_filenames"]] == [f"{i}.png" for i in frames]
        assert len(out.cameras) == len(frames)
        expected = np.stack([expected_gl(pose_of(i)) for i in frames])
        np.testing.assert_allclose(out.cameras.camera_to_worlds.double().numpy(), expected, atol=1e-6)


def test_fused_points_use_training_frames_only(tmp_path):
    scene = make_niceslam(tmp_path, mesh=False, n=6)
    a = parse(data=scene, eval_interval=2, voxel_size=0.5, cache_dir=tmp_path / "pts")
    b = parse("val", data=scene, eval_interval=2, voxel_size=0.5, cache_dir=tmp_path / "pts")
    assert a.metadata["scene"].points_path == b.metadata["scene"].points_path  # both splits: one cloud from frames 1, 3, 5
    assert len(list((tmp_path / "pts").iterdir())) == 1
    c = parse(data=scene, eval_interval=0, voxel_size=0.5, cache_dir=tmp_path / "pts")
    assert c.metadata["scene"].points_path != a.metadata["scene"].points_path


# ------------------------------------------------------------------------------------------------------------
# Bad input: one UserInputError naming the path; nothing written anywhere
# ------------------------------------------------------------------------------------------------------------


def _garbage(path: Path):
    path.write_bytes(b"\x00 not an image")


def _case_missing_data(root, scene):
    return root / "nothing_here", dict(data=root / "nothing_here")


def _case_missing_depth_dir(root, scene):
    shutil.rmtree(scene / "depth")
    return scene / "depth", {}


def _case_missing_poses_dir(root, scene):
    shutil.rmtree(scene / "poses")
    return scene / "poses", {}


def _case_missing_intrinsics(root, scene):
    (scene / "intrinsics.txt").unlink()
    return scene / "intrinsics.txt", {}


def _case_bad_intrinsics(root, scene):
    (scene / "intrinsics.txt").write_text("1 2\n3 4\n")
    return scene / "intrinsics.txt", {}


def _case_depth_count(root, scene):
    (scene / "depth" / "4.png").unlink()
    return scene, {}


def _case_pose_count(root, scene):
    np.savetxt(scene / "poses" / "12.txt", pose_of(12))
    return scene, {}


def _case_no_images(root, scene):
    for p in (scene / "color").iterdir():
        p.unlink()
    return scene / "color", {}


def _case_unreadable_image(root, scene):
    _garbage(scene / "color" / "3.jpg")
    return scene / "color" / "3.jpg", {}


def _case_unreadable_depth(root, scene):
    _garbage(scene / "depth" / "2.png")
    return scene / "depth" / "2.png", {}


def _case_image_size(root, scene):
    _write_rgb(scene / "color" / "4.jpg", 0, size=(W + 2, H))
    return scene / "color" / "4.jpg", {}


def _case_bad_pose_file(root, scene):
    (scene / "poses" / "6.txt").write_text("1 2 3\n")
    return scene / "poses" / "6.txt", {}


def _case_all_poses_nonfinite(root, scene):
    for p in (scene / "poses").iterdir():
        p.write_text("inf 0 0 0\n" * 4)
    return scene, {}


def _case_empty_mesh(root, scene):
    from nvsmask3d.data.io import write_ply_points

    write_ply_points(scene / "office0_mesh.ply", np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
    return scene / "office0_mesh.ply", {}


def _case_bad_mesh(root, scene):
    _garbage(scene / "office0_mesh.ply")
    return scene / "office0_mesh.ply", {}


def _case_bad_sequence(root, scene):
    return root / "office7", dict(data=root, sequence="office7")


def _case_no_sequence(root, scene):
    return root, dict(data=root)


def _case_eval_interval_one(root, scene):
    return scene, dict(eval_interval=1)


def _case_stride_zero(root, scene):
    return scene, dict(frame_stride=0)


def _case_missing_proposals(root, scene):
    return root / "props.pt", dict(proposals_path=root / "props.pt")


def _case_nice_traj_short(root, scene):
    traj = np.loadtxt(scene / "traj.txt")
    np.savetxt(scene / "traj.txt", traj[:-1])
    return scene / "traj.txt", {}


def _case_nice_traj_missing(root, scene):
    (scene / "traj.txt").unlink()
    return scene / "traj.txt", {}


def _case_nice_cam_params_missing(root, scene):
    (root / "cam_params.json").unlink()
    return scene / "cam_params.json", {}


def _case_nice_cam_params_bad(root, scene):
    (root / "cam_params.json").write_text('{"camera": {"w": 3}}')
    return root / "cam_params.json", {}


def _case_nice_depth_missing(root, scene):
    (scene / "results" / "depth000003.png").unlink()
    return scene, {}


def _case_nice_unreadable_image(root, scene):
    _garbage(scene / "results" / "frame000001.jpg")
    return scene / "results" / "frame000001.jpg", {}


def _case_nice_empty_fusion(root, scene):
    for i in range(6):
        _write_depth(scene / "results" / f"depth{i:06d}.png", value=0, size=(W // 2, H // 2))
    return scene, {}


OPENYOLO3D_CASES = [
    _case_missing_data, _case_missing_depth_dir, _case_missing_poses_dir, _case_missing_intrinsics,
    _case_bad_intrinsics, _case_depth_count, _case_pose_count, _case_no_images, _case_unreadable_image,
    _case_unreadable_depth, _case_image_size, _case_bad_pose_file, _case_all_poses_nonfinite, _case_empty_mesh,
    _case_bad_mesh, _case_bad_sequence, _case_no_sequence, _case_eval_interval_one, _case_stride_zero,
    _case_missing_proposals,
]
NICESLAM_CASES = [
    _case_nice_traj_short, _case_nice_traj_missing, _case_nice_cam_params_missing, _case_nice_cam_params_bad,
    _case_nice_depth_missing, _case_nice_unreadable_image, _case_nice_empty_fusion,
]


def _snapshot(folder: Path):
    return sorted((str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*"))


@pytest.mark.parametrize(
    "layout, case",
    [("openyolo3d", c) for c in OPENYOLO3D_CASES] + [("nice-slam", c) for c in NICESLAM_CASES],
    ids=lambda x: x.__name__.replace("_case_", "") if callable(x) else x,
)
def test_bad_input_raises_one_clear_error(tmp_path, layout, case):
    from nvsmask3d.console import UserInputError

    root = tmp_path / "replica"
    if layout == "openyolo3d":
        scene = make_openyolo3d(root)
    else:
        scene = make_niceslam(root, mesh=False)
    expected_path, overrides = case(root, scene)
    before = _snapshot(tmp_path)
    kwargs = dict(data=scene, cache_dir=tmp_path / "points", voxel_size=0.5)
    kwargs.update(overrides)
    with pytest.raises(UserInputError) as info:
        parse(**kwargs)
    message = str(info.value)
    assert str(expected_path) in message, message
    assert "\n" not in message
    assert _snapshot(tmp_path) == before  # nothing half-written, no points folder
    assert not (tmp_path / "points").exists()


# ------------------------------------------------------------------------------------------------------------
# nerfstudio integration
# ------------------------------------------------------------------------------------------------------------


def test_seed_points_reach_the_datamanager(tmp_path):
    """VanillaPipeline takes seed points from datamanager.train_dataparser_outputs.metadata["points3D_*"]."""
    import torch
    from nerfstudio.data.datamanagers.full_images_datamanager import FullImageDatamanagerConfig

    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    scene = make_openyolo3d(tmp_path, n=4)
    # cache_images="gpu" caches on the datamanager's device (CPU here); "cpu" calls pin_memory, which needs CUDA
    config = FullImageDatamanagerConfig(dataparser=ReplicaDataParserConfig(), data=scene, cache_images="gpu")
    dm = config.setup(device="cpu", test_mode="val")
    md = dm.train_dataparser_outputs.metadata
    xyz, rgb = _mesh_points()
    assert torch.equal(md["points3D_xyz"], torch.from_numpy(xyz))
    assert torch.equal(md["points3D_rgb"], torch.from_numpy(rgb))
    assert len(dm.train_dataset) == 4 and len(dm.eval_dataset) == 4
    camera, batch = dm.next_train(0)
    assert batch["image"].shape == (H, W, 3)
    assert int(camera.width) == W and int(camera.height) == H


def test_registered_as_nerfstudio_dataparser(monkeypatch):
    from nerfstudio.plugins.registry_dataparser import discover_dataparsers

    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    monkeypatch.setenv("NERFSTUDIO_DATAPARSER_CONFIGS", "nvsmask3d-replica=nvsmask3d.datasets.replica.dataparser:replica_dataparser")
    configs, descriptions = discover_dataparsers()
    assert isinstance(configs["nvsmask3d-replica"], ReplicaDataParserConfig)
    assert "Replica" in descriptions["nvsmask3d-replica"]


def test_every_config_field_has_a_docstring_and_cli_parses(tmp_path):
    import ast
    import inspect

    import tyro

    from nvsmask3d.datasets import base
    from nvsmask3d.datasets.replica import dataparser as replica
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    fields = []
    for module, name in ((replica, "ReplicaDataParserConfig"), (base, "SceneDataParserConfig")):
        tree = ast.parse(inspect.getsource(module))
        body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == name).body
        for i, node in enumerate(body):
            if isinstance(node, ast.AnnAssign):
                fields.append(node.target.id)
                nxt = body[i + 1] if i + 1 < len(body) else None
                assert isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant), node.target.id
    assert {"data", "sequence", "depth_scale", "frame_stride", "eval_interval", "voxel_size", "cache_dir",
            "proposals_path", "gt_path", "scene_box_margin"} <= set(fields)
    cfg = tyro.cli(
        ReplicaDataParserConfig,
        args=["--data", str(tmp_path), "--sequence", "office0", "--depth-scale", "1000", "--eval-interval", "8"],
    )
    assert cfg.data == tmp_path and cfg.sequence == "office0" and cfg.depth_scale == 1000.0 and cfg.eval_interval == 8
    assert cfg.proposals_path is None and cfg.gt_path is None  # resolved at parse time, not at definition


# ------------------------------------------------------------------------------------------------------------
# Real data: 20 Replica room0 frames, NICE-SLAM layout, no mesh
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.skipif(not REAL_ROOM0.is_dir(), reason=f"real Replica frames not found at {REAL_ROOM0}")
def test_real_replica_room0_fused_cloud_agrees_with_depth(tmp_path):
    from nvsmask3d.data import io as dio
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    parser = ReplicaDataParserConfig(data=REAL_ROOM0, cache_dir=tmp_path).setup()
    out = parser.get_dataparser_outputs("train")
    md = out.metadata
    assert len(out.image_filenames) == 20 and md["scene"].frame_indices == list(range(20))
    assert torch_all_equal(out.cameras.width, 1200) and torch_all_equal(out.cameras.height, 680)
    assert md["scene"].layout == "nice-slam" and md["scene"].points_source == "fused"
    assert md["depth_unit_scale_factor"] == pytest.approx(1 / 6553.5)
    xyz = md["points3D_xyz"].double().numpy()
    assert 50_000 < len(xyz) < 2_000_000, len(xyz)

    # re-project into frame 10 with the nerfstudio (OpenGL) camera, compare with that frame's sensor depth
    i = md["scene"].frame_indices.index(10)
    c2w = np.eye(4)
    c2w[:3] = out.cameras.camera_to_worlds[i].double().numpy()
    w2c = np.linalg.inv(c2w)
    cam = xyz @ w2c[:3, :3].T + w2c[:3, 3]
    z = -cam[:, 2]  # OpenGL: the camera looks down -z
    fx, fy = float(out.cameras.fx[i]), float(out.cameras.fy[i])
    cx, cy = float(out.cameras.cx[i]), float(out.cameras.cy[i])
    with np.errstate(divide="ignore", invalid="ignore"):
        u = fx * cam[:, 0] / z + cx
        v = -fy * cam[:, 1] / z + cy
    ui, vi = np.floor(u), np.floor(v)  # pixel j covers [j, j + 1)
    inside = (z > 0) & (ui >= 0) & (ui < 1200) & (vi >= 0) & (vi < 680)
    depth = dio.read_depth_png(md["depth_filenames"][i]).astype(np.float64) * md["depth_unit_scale_factor"]
    sensor = depth[vi[inside].astype(int), ui[inside].astype(int)]
    frac = float(np.mean(np.abs(sensor - z[inside]) <= 0.02))
    assert inside.sum() > 0.5 * len(xyz)
    assert frac >= 0.95, frac


def torch_all_equal(tensor, value) -> bool:
    return bool((tensor == value).all())
