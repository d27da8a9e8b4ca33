"""Tests for nvsmask3d.data.rgbd_fusion: back-projection, voxel downsampling, the fused-cloud cache."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

# for 32x24 images, continuous pixel convention (pixel j covers [j, j + 1)): the principal point is the image centre
K_TEST = np.array([[20.0, 0.0, 16.0], [0.0, 21.0, 12.0], [0.0, 0.0, 1.0]])
W_TEST, H_TEST = 32, 24
BOX_LO = np.array([-1.5, -1.0, -0.5])
BOX_HI = np.array([2.0, 1.25, 1.75])


def _rot(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    x, y, z = axis
    Kx = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def _pose(R, t):
    c2w = np.eye(4)
    c2w[:3, :3] = R
    c2w[:3, 3] = t
    return c2w


def _pixel_rays(K, W, H, c2w):
    u, v = np.meshgrid(np.arange(W, dtype=np.float64) + 0.5, np.arange(H, dtype=np.float64) + 0.5)  # centres
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)  # z = 1
    return d_cam @ c2w[:3, :3].T, c2w[:3, 3]


def raycast_box(K, W, H, c2w, lo=BOX_LO, hi=BOX_HI):
    """Depth (along the optical axis) and hit points of the inside of an axis-aligned box; camera inside."""
    d, o = _pixel_rays(K, W, H, c2w)  # [H, W, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    t = t_axes.min(axis=-1)  # ray parameter; d_cam has z = 1, so t is the depth
    return t, o + t[..., None] * d


def test_backproject_box_exact():
    from nvsmask3d.data.rgbd_fusion import backproject_depth

    c2w = _pose(_rot([0.3, 1.0, 0.2], 0.7), [0.2, 0.1, 0.4])
    depth, hits = raycast_box(K_TEST, W_TEST, H_TEST, c2w)
    xyz, pix = backproject_depth(depth, K_TEST, c2w)
    assert xyz.shape == (W_TEST * H_TEST, 3) and pix.shape == (W_TEST * H_TEST, 2)
    np.testing.assert_allclose(xyz, hits[pix[:, 1], pix[:, 0]], atol=1e-5)
    # every point lies on the box surface
    dist_to_face = np.minimum(np.abs(xyz - BOX_LO), np.abs(xyz - BOX_HI)).min(axis=1)
    assert dist_to_face.max() < 1e-5
    assert (xyz > BOX_LO - 1e-5).all() and (xyz < BOX_HI + 1e-5).all()
    # row-major pixel order
    assert pix[1].tolist() == [1, 0] and pix[W_TEST].tolist() == [0, 1]


def test_backproject_tilted_plane_and_invalid_pixels():
    from nvsmask3d.data.rgbd_fusion import backproject_depth

    # plane n . X = d in camera coordinates
    n = np.array([0.2, -0.3, 1.0])
    d = 3.0
    u, v = np.meshgrid(np.arange(W_TEST, dtype=np.float64) + 0.5, np.arange(H_TEST, dtype=np.float64) + 0.5)
    ray = np.stack([(u - K_TEST[0, 2]) / K_TEST[0, 0], (v - K_TEST[1, 2]) / K_TEST[1, 1], np.ones_like(u)], -1)
    depth = d / (ray @ n)
    depth[0, 0] = 0.0
    depth[1, 2] = np.nan
    depth[2, 3] = -1.0
    depth[3, 4] = 100.0
    c2w = _pose(_rot([1, 0, 0], 0.4), [1.0, 2.0, 3.0])
    xyz, pix = backproject_depth(depth, K_TEST, c2w, max_depth=50.0)
    assert len(xyz) == W_TEST * H_TEST - 4
    skipped = {(0, 0), (2, 1), (3, 2), (4, 3)}
    assert not skipped & set(map(tuple, pix.tolist()))
    cam = (xyz - c2w[:3, 3]) @ c2w[:3, :3]  # world -> camera
    np.testing.assert_allclose(cam @ n, d, atol=1e-5)
    # each point re-projects onto the centre of the pixel it came from
    np.testing.assert_allclose(K_TEST[0, 0] * cam[:, 0] / cam[:, 2] + K_TEST[0, 2], pix[:, 0] + 0.5, atol=1e-6)
    np.testing.assert_allclose(K_TEST[1, 1] * cam[:, 1] / cam[:, 2] + K_TEST[1, 2], pix[:, 1] + 0.5, atol=1e-6)
    # pixel stride keeps every second pixel in both directions
    _, pix2 = backproject_depth(np.ones((H_TEST, W_TEST)), K_TEST, np.eye(4), pixel_stride=2)
    assert len(pix2) == (W_TEST // 2) * (H_TEST // 2)
    assert (pix2 % 2 == 0).all()


def voxel_downsample(xyz, rgb, voxel_size):
    """Every point through one accumulator, as fuse_rgbd feeds it."""
    from nvsmask3d.data.rgbd_fusion import VoxelAccumulator

    acc = VoxelAccumulator(voxel_size)
    acc.add(xyz, rgb)
    return acc.result()


def test_voxel_accumulator_hand_example():

    xyz = np.array([[0.01, 0.01, 0.01], [0.03, 0.05, 0.07], [-0.01, 0.05, 0.05], [0.15, 0.0, 0.0]])
    rgb = np.array([[10, 20, 30], [20, 40, 50], [7, 8, 9], [255, 255, 255]])
    out_xyz, out_rgb = voxel_downsample(xyz, rgb, 0.1)
    assert out_xyz.dtype == np.float32 and out_rgb.dtype == np.uint8
    # voxel order: (-1,0,0), (0,0,0), (1,0,0)
    np.testing.assert_allclose(out_xyz, [[-0.01, 0.05, 0.05], [0.02, 0.03, 0.04], [0.15, 0.0, 0.0]], atol=1e-7)
    np.testing.assert_array_equal(out_rgb, [[7, 8, 9], [15, 30, 40], [255, 255, 255]])


def test_voxel_accumulator_deterministic():
    from nvsmask3d.data.rgbd_fusion import VoxelAccumulator

    rng = np.random.default_rng(3)
    xyz = rng.uniform(-2, 2, size=(20000, 3))
    rgb = rng.integers(0, 256, size=(20000, 3))
    a = voxel_downsample(xyz, rgb, 0.5)
    b = voxel_downsample(xyz, rgb, 0.5)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    assert len(a[0]) == 8**3  # every voxel of the 4 m cube is occupied
    # permuted input: same voxels in the same order
    perm = rng.permutation(len(xyz))
    c = voxel_downsample(xyz[perm], rgb[perm], 0.5)
    np.testing.assert_allclose(c[0], a[0], atol=1e-6)
    assert np.abs(c[1].astype(int) - a[1].astype(int)).max() <= 1
    # fed in chunks with frequent compaction: same result
    acc = VoxelAccumulator(0.5, compact_rows=1000)
    for chunk in np.array_split(np.arange(len(xyz)), 7):
        acc.add(xyz[chunk], rgb[chunk])
    assert len(acc) == len(xyz)
    d = acc.result()
    np.testing.assert_allclose(d[0], a[0], atol=1e-6)
    assert np.abs(d[1].astype(int) - a[1].astype(int)).max() <= 1
    # voxel means stay inside their voxel, order is lexicographic in (i, j, k)
    ijk = np.floor(a[0].astype(np.float64) / 0.5).astype(int)
    assert len(np.unique(ijk, axis=0)) == len(ijk)
    assert (np.lexsort(ijk.T[::-1]) == np.arange(len(ijk))).all()


def test_fuse_rgbd_plane_with_smaller_depth_maps(tmp_path):
    import cv2

    from nvsmask3d.data.rgbd_fusion import RGBDFrame, fuse_rgbd

    # fronto-parallel plane at z = 2 m (13107 / 6553.5 exactly); depth maps at half the colour resolution
    depth = np.full((H_TEST // 2, W_TEST // 2), 13107, np.uint16)
    rgb = np.zeros((H_TEST, W_TEST, 3), np.uint8)
    rgb[:, : W_TEST // 2] = (255, 0, 0)  # left half red
    rgb[:, W_TEST // 2 :] = (0, 0, 255)  # right half blue
    cv2.imwrite(str(tmp_path / "d.png"), depth)
    cv2.imwrite(str(tmp_path / "c.png"), rgb[..., ::-1])
    c2w = _pose(_rot([0, 1, 0], 0.5), [0.3, -0.1, 0.2])
    frame = RGBDFrame(tmp_path / "c.png", tmp_path / "d.png", K_TEST, c2w)
    xyz, cols = fuse_rgbd([frame], depth_scale=6553.5, voxel_size=0.05, show_progress=False)
    cam = (xyz.astype(np.float64) - c2w[:3, 3]) @ c2w[:3, :3]
    np.testing.assert_allclose(cam[:, 2], 2.0, atol=1e-5)
    # the plane patch covers the colour camera's frustum at z = 2
    x_edge = 2.0 * (np.array([0.0, W_TEST]) - K_TEST[0, 2]) / K_TEST[0, 0]  # the image spans u in [0, W)
    assert cam[:, 0].min() >= x_edge[0] - 1e-6 and cam[:, 0].max() <= x_edge[1] + 1e-6
    left = cam[:, 0] < -0.15
    right = cam[:, 0] > 0.15
    assert left.any() and right.any()
    assert (cols[left] == (255, 0, 0)).all() and (cols[right] == (0, 0, 255)).all()


# ------------------------------------------------------------------------------------------------------------
# The fused-cloud cache, through the dataparser (NICE-SLAM layout box room, no mesh)
# ------------------------------------------------------------------------------------------------------------


def make_box_room(parent: Path, name: str = "boxroom", n: int = 4) -> Path:
    import cv2

    scene = parent / name
    (scene / "results").mkdir(parents=True)
    rows = []
    for i in range(n):
        c2w = _pose(_rot([0.1, 1.0, 0.05], 0.8 * i), [0.1 * i, 0.05, 0.3])
        depth, _ = raycast_box(K_TEST, W_TEST, H_TEST, c2w)
        cv2.imwrite(str(scene / "results" / f"depth{i:06d}.png"), np.round(depth * 6553.5).astype(np.uint16))
        img = np.full((H_TEST, W_TEST, 3), 40 * i, np.uint8)
        cv2.imwrite(str(scene / "results" / f"frame{i:06d}.jpg"), img)
        rows.append(c2w.reshape(-1))
    np.savetxt(scene / "traj.txt", np.array(rows))
    # cam_params.json holds Replica's integer-centre K: the dataparser's +0.5 gives back K_TEST
    cam = {"w": W_TEST, "h": H_TEST, "fx": K_TEST[0, 0], "fy": K_TEST[1, 1], "cx": K_TEST[0, 2] - 0.5,
           "cy": K_TEST[1, 2] - 0.5}
    (parent / "cam_params.json").write_text(json.dumps({"camera": {**cam, "scale": 6553.5}}))
    return scene


def test_fused_cloud_cached_bit_identical_and_keyed(tmp_path, monkeypatch):
    import nvsmask3d.data.rgbd_fusion as fusion
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    scene = make_box_room(tmp_path / "data")
    points_dir = tmp_path / "points"
    out1 = ReplicaDataParserConfig(data=scene, voxel_size=0.1, cache_dir=points_dir).setup().get_dataparser_outputs()
    path = out1.metadata["scene"].points_path
    assert out1.metadata["scene"].points_source == "fused"
    assert path.parent == points_dir and path.suffix == ".ply"
    assert sorted(p.name for p in points_dir.iterdir()) == [path.name]  # no temp files
    xyz1 = out1.metadata["points3D_xyz"]
    assert xyz1.dtype.is_floating_point and xyz1.shape[1] == 3 and len(xyz1) > 100
    # points on the box surface (voxels on edges average two faces, so allow a few)
    p = xyz1.double().numpy()
    dist = np.minimum(np.abs(p - BOX_LO), np.abs(p - BOX_HI)).min(axis=1)
    assert np.mean(dist < 1e-3) > 0.85
    mtime = path.stat().st_mtime_ns

    def no_fusion(*args, **kwargs):
        raise AssertionError("the cached cloud should have been reused")

    monkeypatch.setattr(fusion, "fuse_rgbd", no_fusion)
    out2 = ReplicaDataParserConfig(data=scene, voxel_size=0.1, cache_dir=points_dir).setup().get_dataparser_outputs()
    assert out2.metadata["scene"].points_path == path and path.stat().st_mtime_ns == mtime
    assert out2.metadata["points3D_xyz"].numpy().tobytes() == xyz1.numpy().tobytes()
    assert out2.metadata["points3D_rgb"].numpy().tobytes() == out1.metadata["points3D_rgb"].numpy().tobytes()
    monkeypatch.undo()

    # another voxel size: another file, other points; the first file is untouched
    out3 = ReplicaDataParserConfig(data=scene, voxel_size=0.2, cache_dir=points_dir).setup().get_dataparser_outputs()
    assert out3.metadata["scene"].points_path != path
    assert len(out3.metadata["points3D_xyz"]) < len(xyz1)
    assert len(list(points_dir.iterdir())) == 2 and path.stat().st_mtime_ns == mtime
    # other training frames (stride) invalidate it too
    out4 = ReplicaDataParserConfig(data=scene, voxel_size=0.1, frame_stride=2, cache_dir=points_dir).setup()
    assert out4.get_dataparser_outputs().metadata["scene"].points_path not in (path, out3.metadata["scene"].points_path)


def test_default_points_dir_is_outputs_scene(tmp_path, monkeypatch):
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    scene = make_box_room(tmp_path / "data", n=2)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    out = ReplicaDataParserConfig(data=scene, voxel_size=0.2).setup().get_dataparser_outputs()
    path = Path(out.metadata["scene"].points_path)
    assert path.parent == Path("outputs") / "boxroom"
    assert (work / path).is_file()


def test_empty_fusion_raises_and_writes_nothing(tmp_path):
    from nvsmask3d.console import UserInputError
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    scene = make_box_room(tmp_path / "data", n=2)
    points_dir = tmp_path / "points"
    with pytest.raises(UserInputError, match=str(scene) + ".*empty point cloud"):  # every depth beyond 1 mm
        parser = ReplicaDataParserConfig(data=scene, cache_dir=points_dir, fusion_max_depth=0.001).setup()
        parser.get_dataparser_outputs()
    assert not points_dir.exists()


def test_the_fused_cloud_is_keyed_by_the_frames_files_and_the_settings(tmp_path):
    """One key (rgbd_fusion.fused_points_path): the dataparser's cloud is the file named by its training frames and
    fusion settings; a depth map rewritten with the same bytes fuses again into a new file, the old one untouched."""
    import os

    from nvsmask3d.data.rgbd_fusion import FusionSettings, RGBDFrame, fused_points_path
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig, scan_scene

    scene = make_box_room(tmp_path / "data", n=2)
    cache = tmp_path / "cache"

    def parse():
        return ReplicaDataParserConfig(data=scene, voxel_size=0.2, cache_dir=cache).setup().get_dataparser_outputs()

    first = parse().metadata["scene"].points_path
    scanned = scan_scene(scene)
    frames = [RGBDFrame(scanned.image_paths[i], scanned.depth_paths[i], scanned.K, scanned.c2w_cv[i]) for i in (0, 1)]
    assert first == fused_points_path(frames, FusionSettings(scanned.depth_scale, 0.2, 1, None), cache, "boxroom")
    before = first.read_bytes()

    depth = scanned.depth_paths[1]
    os.utime(depth, ns=(depth.stat().st_atime_ns, depth.stat().st_mtime_ns + 1_000_000_000))
    second = parse().metadata["scene"].points_path
    assert second != first and second.parent == cache and first.read_bytes() == before
    assert sorted(p.name for p in cache.iterdir()) == sorted([first.name, second.name])
    assert second.read_bytes() == before  # the same inputs, fused again: the same cloud
