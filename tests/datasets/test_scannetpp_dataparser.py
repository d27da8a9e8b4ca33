"""ScanNet++ dataparser: every pose carrier recovers the demo cameras, depth agrees with the mesh, bad input is one
line naming the file."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.scannetpp_fixture import (
    FISHEYE_DISTORTION,
    IPHONE_RGB_SCALE,
    c2w_to_w2c_qt,
    opencv_c2w_to_nerfstudio,
    write_scannetpp_fixture,
)


@pytest.fixture(scope="module")
def spp(tiny_demo_root, tmp_path_factory):
    """The demo scene written in the ScanNet++ layout (read-only for the tests; copy it to modify)."""
    return write_scannetpp_fixture(tiny_demo_root, tmp_path_factory.mktemp("scannetpp"))


@pytest.fixture
def spp_copy(spp, tmp_path):
    """A private copy of the fixture root that a test may break."""
    root = tmp_path / "root"
    shutil.copytree(spp.root, root)
    return root


def _parse(root, scene_id, cache, split="train", **kw):
    """Parse the fixture; DSLR tests see every usable frame unless they ask for a stride (the default is
    tested by test_dslr_keeps_every_fifth_usable_frame_by_default)."""
    from nvsmask3d.datasets.scannetpp.dataparser import ScanNetppDataParserConfig

    if kw.get("device", "dslr") == "dslr":
        kw.setdefault("frame_stride", 1)
    cfg = ScanNetppDataParserConfig(data=Path(root), sequence=scene_id, cache_dir=Path(cache), **kw)
    return cfg.setup().get_dataparser_outputs(split)


def _demo_index(name: str) -> int:
    return int(name[3:8]) - 100  # DSC%05d.JPG with DSC00100 = demo frame 0


def _gl(c2w_cv):
    from nvsmask3d.data.io import opencv_c2w_to_opengl

    return opencv_c2w_to_opengl(c2w_cv)[..., :3, :]


# ------------------------------------------------------------------------------------------------------------------
# Plain readers
# ------------------------------------------------------------------------------------------------------------------


def test_quaternion_round_trip_and_colmap_convention():
    from nerfstudio.data.utils.colmap_parsing_utils import qvec2rotmat, rotmat2qvec
    from scipy.spatial.transform import Rotation

    from nvsmask3d.datasets.scannetpp import scannetpp_io as sio

    rng = np.random.default_rng(0)
    Rs = Rotation.random(200, random_state=1).as_matrix()
    # include the awkward ones: identity and 180 degree turns about each axis
    Rs = np.concatenate([Rs, np.eye(3)[None], np.diag([1.0, -1, -1])[None], np.diag([-1.0, 1, -1])[None],
                         np.diag([-1.0, -1, 1])[None]])
    for R in Rs:
        q = rotmat2qvec(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        assert np.abs(qvec2rotmat(q) - R).max() < 1e-12
    # scipy's quaternion is (x, y, z, w), COLMAP's (w, x, y, z), both Hamilton
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    assert np.abs(qvec2rotmat(q) - Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()).max() < 1e-12
    # world-to-camera -> camera-to-world: the camera centre maps to the camera origin
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = Rs[0], [1.0, -2.0, 3.0]
    qv, tv = c2w_to_w2c_qt(c2w)
    assert np.abs(qvec2rotmat(qv) @ c2w[:3, 3] + tv).max() < 1e-12
    assert np.abs(sio.w2c_to_c2w(qv, tv) - c2w).max() < 1e-12


def test_colmap_text_readers(tmp_path):
    from nvsmask3d.datasets.scannetpp import scannetpp_io as sio

    images = tmp_path / "images.txt"
    images.write_text(
        "# comment\n# another\n"
        "1 1 0 0 0 0.5 0 0 1 DSC00001.JPG\n"
        "\n"  # empty points line
        "7 0.7071067811865476 0 0.7071067811865476 0 1 2 3 2 sub dir/DSC 00002.JPG\n"
        "10.0 20.0 -1 11.0 21.0 5\n"
    )
    ims = sio.read_colmap_images_txt(images)
    assert [im.image_id for im in ims] == [1, 7]
    assert ims[1].name == "sub dir/DSC 00002.JPG" and ims[1].camera_id == 2
    assert np.allclose(ims[0].c2w()[:3, 3], [-0.5, 0, 0])
    cams = tmp_path / "cameras.txt"
    cams.write_text("# c\n1 OPENCV_FISHEYE 640 480 500 501 320 240 0.1 0.01 0 0\n2 PINHOLE 64 48 40 41 32 24\n")
    cam = sio.read_colmap_cameras_txt(cams)
    assert cam[1].model == "OPENCV_FISHEYE" and np.allclose(cam[1].distortion(), [0.1, 0.01, 0, 0])
    assert np.allclose(cam[2].K(), [[40, 0, 32], [0, 41, 24], [0, 0, 1]])

    from nvsmask3d.console import UserInputError

    cams.write_text("1 OPENCV_FISHEYE 640 480 500 501 320 240 0.1\n")
    with pytest.raises(UserInputError, match=r"cameras.txt: line 1: OPENCV_FISHEYE needs 8 parameters"):
        sio.read_colmap_cameras_txt(cams)
    images.write_text("1 1 0 0 0 0.5 0 DSC00001.JPG\n\n")
    with pytest.raises(UserInputError, match=r"images.txt: line 1 is not 'IMAGE_ID QW"):
        sio.read_colmap_images_txt(images)


def test_nerfstudio_permutation_undone():
    from nvsmask3d.datasets.scannetpp import scannetpp_io as sio

    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation

    c2w = np.eye(4)
    c2w[:3, :3] = Rotation.random(random_state=4).as_matrix()
    c2w[:3, 3] = rng.normal(size=3)
    T = opencv_c2w_to_nerfstudio(c2w)
    # ScanNet++'s JSON: x and y swapped, z negated, OpenGL camera axes
    P = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
    assert np.abs(T[:3, :3] - P @ c2w[:3, :3] @ np.diag([1.0, -1, -1])).max() < 1e-12
    assert np.abs(T[:3, 3] - P @ c2w[:3, 3]).max() < 1e-12
    assert np.abs(sio.nerfstudio_to_opencv_c2w(T) - c2w).max() < 1e-12
    # a JSON that records its own applied_transform (newer nerfstudio) is undone with it
    A = np.eye(4)[:3][[0, 2, 1]]
    A[2] *= -1
    assert np.abs(sio.nerfstudio_to_opencv_c2w(opencv_c2w_to_nerfstudio(c2w, A), A) - c2w).max() < 1e-12


# ------------------------------------------------------------------------------------------------------------------
# Cameras
# ------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("pose_source", ["colmap", "nerfstudio"])
def test_dslr_recovers_demo_cameras(spp, tmp_path, pose_source):
    out = _parse(spp.root, spp.scene_id, tmp_path, pose_source=pose_source)
    md = out.metadata
    names = md["scene"].frame_names
    expected = [n for i, n in enumerate(spp.dslr_names) if i not in spp.bad_frames]  # test frames included
    assert names == expected
    assert [p.name for p in out.image_filenames] == names
    assert md["scene"].frame_indices == [spp.dslr_names.index(n) for n in names]  # name order = demo order here
    idx = [_demo_index(n) for n in names]
    c2w = out.cameras.camera_to_worlds.double().numpy()
    assert np.abs(c2w - _gl(spp.c2w_cv[idx])).max() < 1e-6
    K = spp.K
    for attr, val in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
        assert np.abs(getattr(out.cameras, attr).numpy() - val).max() < 1e-5, attr
    assert int(out.cameras.width[0]) == spp.size[0] and int(out.cameras.height[0]) == spp.size[1]
    assert md["scene"].device == "dslr" and md["scene"].scene_name == spp.scene_id


def test_dslr_keeps_every_fifth_usable_frame_by_default(spp, tmp_path):
    from nvsmask3d.datasets.scannetpp.dataparser import ScanNetppDataParserConfig

    cfg = ScanNetppDataParserConfig(data=spp.root, sequence=spp.scene_id, cache_dir=tmp_path)
    assert cfg.frame_stride is None
    md = cfg.setup().get_dataparser_outputs("train").metadata
    # The usable (non-is_bad) list, sorted by name = demo order, is demo frames 0-2, 4-16, 18-59 (3 and 17 are
    # is_bad; the test frames 10 and 40 are included), 58 frames. Positions 0, 5, 10, 15 of it are frames 0, 6, 11,
    # 16; from position 16 on, position p is frame p + 2: positions 20, 25, ..., 55 are frames 22, 27, ..., 57.
    assert spp.bad_frames == (3, 17) and len(spp.dslr_names) == 60
    frames = [0, 6, 11, 16, 22, 27, 32, 37, 42, 47, 52, 57]
    assert md["scene"].frame_names == [spp.dslr_names[i] for i in frames]
    assert md["scene"].frame_indices == frames  # position in the name-sorted list of all JSON frames
    # iPhone keeps its own stride (every 5th video frame)
    iphone = _parse(spp.root, spp.scene_id, tmp_path, device="iphone").metadata["scene"]
    assert iphone.frame_indices == list(range(0, len(spp.c2w_cv), 5))


def test_iphone_nonrigid_poses_refused_and_noise_corrected(spp, spp_copy, tmp_path, capsys):
    from nvsmask3d.console import UserInputError

    path = spp_copy / "data" / spp.scene_id / "iphone" / "pose_intrinsic_imu.json"
    poses = json.loads(path.read_text())
    c2w = np.array(poses["frame_000020"]["aligned_pose"])
    c2w[:3, :3] *= 1.0 + 2e-4  # tracker noise: corrected
    poses["frame_000020"]["aligned_pose"] = c2w.tolist()
    path.write_text(json.dumps(poses))
    md = _parse(spp_copy, spp.scene_id, tmp_path, device="iphone").metadata
    out = capsys.readouterr().out
    assert out.count("re-orthonormalised the rotations of 1 of") == 1
    assert md["scene"].frame_indices == list(range(0, len(spp.c2w_cv), 5))
    c2w = np.array(poses["frame_000010"]["aligned_pose"])
    c2w[:3, :3] *= 0.95
    poses["frame_000010"]["aligned_pose"] = c2w.tolist()
    path.write_text(json.dumps(poses))
    with pytest.raises(UserInputError) as exc:
        _parse(spp_copy, spp.scene_id, tmp_path, device="iphone")
    assert str(exc.value) == (f"{path}: frame_000010: rotation has scale 0.950 (not a rigid pose); fix the pose or "
                              "remove the frame")


def test_dslr_pose_sources_agree_and_test_frames_option(spp, tmp_path):
    a = _parse(spp.root, spp.scene_id, tmp_path, pose_source="colmap")
    b = _parse(spp.root, spp.scene_id, tmp_path, pose_source="nerfstudio")
    assert a.metadata["scene"].frame_names == b.metadata["scene"].frame_names
    diff = a.cameras.camera_to_worlds.double().numpy() - b.cameras.camera_to_worlds.double().numpy()
    assert np.abs(diff).max() < 1e-6
    c = _parse(spp.root, spp.scene_id, tmp_path, include_test_frames=False, frame_stride=2, dslr_depth="gaussians")
    kept = [n for i, n in enumerate(spp.dslr_names) if i not in spp.bad_frames and i not in spp.test_frames][::2]
    assert c.metadata["scene"].frame_names == kept


def test_iphone_recovers_demo_cameras_and_scales_to_depth(spp, tmp_path):
    out = _parse(spp.root, spp.scene_id, tmp_path, device="iphone")
    md = out.metadata
    assert md["scene"].frame_indices == list(range(0, len(spp.c2w_cv), 5))  # every 5th frame by default
    assert [p.name for p in out.image_filenames] == [f"frame_{i:06d}.jpg" for i in md["scene"].frame_indices]
    assert [p.name for p in md["depth_filenames"]] == [f"frame_{i:06d}.png" for i in md["scene"].frame_indices]
    c2w = out.cameras.camera_to_worlds.double().numpy()
    assert np.abs(c2w - _gl(spp.c2w_cv[md["scene"].frame_indices])).max() < 1e-6  # aligned_pose, not pose
    w, h = spp.size
    assert int(out.cameras.width[0]) == w * IPHONE_RGB_SCALE and int(out.cameras.height[0]) == h * IPHONE_RGB_SCALE
    assert md["scene"].depth_size == (w, h)
    assert md["scene"].depth_source == "sensor" and md["scene"].depth_origin == "iphone"
    assert md["depth_unit_scale_factor"] == pytest.approx(1e-3)
    # intrinsics at the RGB size; scaled to the depth size they are the demo's
    s = md["scene"].depth_size[0] / float(out.cameras.width[0])
    assert abs(float(out.cameras.fx[0]) * s - spp.K[0, 0]) < 1e-5
    assert abs(float(out.cameras.cx[0]) * s - spp.K[0, 2]) < 1e-5
    ten = _parse(spp.root, spp.scene_id, tmp_path, device="iphone", frame_stride=10)
    assert ten.metadata["scene"].frame_indices == list(range(0, len(spp.c2w_cv), 10))


# ------------------------------------------------------------------------------------------------------------------
# Depth and points
# ------------------------------------------------------------------------------------------------------------------


def _mesh_agreement(xyz, c2w_gl, K, size, depth, tol=0.02):
    """(fraction of in-view vertices whose z is within tol of the depth, fraction lying in front of it)."""
    R, t = c2w_gl[:3, :3], c2w_gl[:3, 3]
    cam = (xyz - t) @ R
    z = -cam[:, 2]
    front = z > 0.05
    zs = np.where(front, z, 1.0)
    u = K[0, 0] * cam[:, 0] / zs + K[0, 2]
    v = -K[1, 1] * cam[:, 1] / zs + K[1, 2]
    ok = front & (u >= 0) & (u < size[0]) & (v >= 0) & (v < size[1])
    d = depth[v[ok].astype(int), u[ok].astype(int)]
    valid = d > 0
    zz, d = z[ok][valid], d[valid]
    return float(np.mean(np.abs(zz - d) <= tol)), float(np.mean(zz < d - tol))


def test_mesh_reprojects_onto_depth(spp, tmp_path):
    """Mesh vertices projected with the parser's cameras (scaled to the depth size) agree with its depth maps exactly
    as well as they do with the demo's own cameras and depth, for iPhone and remapped DSLR depth."""
    from nvsmask3d.data import io as dio

    xyz = dio.read_ply_points(spp.scene_dir / "scans" / "mesh_aligned_0.05.ply")[0].astype(np.float64)
    for device in ("iphone", "dslr"):
        out = _parse(spp.root, spp.scene_id, tmp_path, device=device)
        md = out.metadata
        size = md["scene"].depth_size
        for k in range(0, len(out.image_filenames), 6):
            i = md["scene"].frame_indices[k] if device == "iphone" else _demo_index(md["scene"].frame_names[k])
            s = size[0] / float(out.cameras.width[k])
            K = out.cameras.get_intrinsics_matrices()[k].double().numpy()
            K[:2] *= s
            depth = dio.read_depth_png(md["depth_filenames"][k]).astype(np.float64) * md["depth_unit_scale_factor"]
            got = _mesh_agreement(xyz, out.cameras.camera_to_worlds[k].double().numpy(), K, size, depth)
            ref = _mesh_agreement(xyz, _gl(spp.c2w_cv[i]), spp.K, spp.size, spp.demo_depth_m[i])
            assert got[0] > 0.3, (device, k, got)
            if device == "iphone":  # the demo's own depth, only the intrinsics are scaled: identical statistics
                assert abs(got[0] - ref[0]) < 2e-3 and abs(got[1] - ref[1]) < 2e-3, (k, got, ref)
                # negative control: the RGB-size intrinsics used on the depth map do not agree
                K_rgb = out.cameras.get_intrinsics_matrices()[k].double().numpy()
                wrong = _mesh_agreement(xyz, out.cameras.camera_to_worlds[k].double().numpy(), K_rgb, size, depth)
                assert wrong[0] < got[0] - 0.1, (k, wrong, got)
            else:  # resampled into the fisheye and back (nearest neighbour twice)
                assert got[0] > ref[0] - 0.1 and got[1] < ref[1] + 0.05, (k, got, ref)


def test_dslr_fisheye_depth_is_remapped_into_the_undistorted_geometry(spp, tmp_path):
    from nvsmask3d.data import io as dio

    out = _parse(spp.root, spp.scene_id, tmp_path)
    md = out.metadata
    assert md["scene"].depth_source == "sensor" and md["scene"].depth_origin == "mesh-remapped"
    assert md["scene"].depth_size == spp.size
    assert all(p.parent.parent == Path(tmp_path) for p in md["depth_filenames"])  # cache, not the dataset
    same_remapped, same_raw = [], []
    for k, name in enumerate(md["scene"].frame_names):
        demo_mm = np.rint(spp.demo_depth_m[_demo_index(name)] * 1000)
        remapped = dio.read_depth_png(md["depth_filenames"][k]).astype(np.float64)
        raw = dio.read_depth_png(spp.scene_dir / "dslr" / "render_depth" / name.replace(".JPG", ".png"))
        assert remapped.shape == demo_mm.shape
        same_remapped.append(np.mean(remapped == demo_mm))
        same_raw.append(np.mean(raw == demo_mm))
    # nearest-neighbour resampling into the compressed fisheye periphery loses some pixels, nothing more
    assert min(same_remapped) > 0.75, min(same_remapped)
    assert np.mean(same_remapped) > np.mean(same_raw) + 0.25, (np.mean(same_remapped), np.mean(same_raw))

    # pixel-exact check of the remap against OpenCV's own fisheye projection of the pinhole pixel centres
    import cv2

    from nvsmask3d.datasets.scannetpp import scannetpp_io as sio
    from nvsmask3d.datasets.scannetpp.scannetpp_depth import remap_depth, undistort_maps

    w, h = spp.size
    cam = sio.ColmapCamera(1, "OPENCV_FISHEYE", w, h, np.r_[spp.K[0, 0], spp.K[1, 1], spp.K[0, 2], spp.K[1, 2],
                                                             FISHEYE_DISTORTION])
    src = (np.arange(w * h, dtype=np.uint16).reshape(h, w) + 1)  # every fisheye pixel its own code
    dst = remap_depth(src, undistort_maps(cam, spp.K, (w, h)))
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    norm = np.stack([(u - spp.K[0, 2]) / spp.K[0, 0], (v - spp.K[1, 2]) / spp.K[1, 1]], -1).reshape(-1, 1, 2)
    fish = cv2.fisheye.distortPoints(norm, spp.K, FISHEYE_DISTORTION.reshape(4, 1)).reshape(h, w, 2)
    fu, fv = np.rint(fish[..., 0]).astype(int), np.rint(fish[..., 1]).astype(int)
    inside = (fu >= 0) & (fu < w) & (fv >= 0) & (fv < h)
    away = np.abs(fish - np.rint(fish)).max(-1) < 0.45  # not on a rounding tie
    sel = inside & away
    assert sel.mean() > 0.5
    assert np.array_equal(dst[sel], src[fv[sel], fu[sel]])
    # a pinhole source with the target's K is the identity; a target of twice the focal length magnifies the centre
    pin = sio.ColmapCamera(2, "PINHOLE", w, h, np.r_[spp.K[0, 0], spp.K[1, 1], spp.K[0, 2], spp.K[1, 2]])
    assert np.array_equal(remap_depth(src, undistort_maps(pin, spp.K, (w, h))), src)
    K_wide = spp.K.copy()
    K_wide[0, 0] *= 2
    K_wide[1, 1] *= 2
    zoom = remap_depth(src, undistort_maps(pin, K_wide, (w, h)))
    assert zoom[int(spp.K[1, 2]), int(spp.K[0, 2])] == src[int(spp.K[1, 2]), int(spp.K[0, 2])]
    assert zoom[0, 0] == src[int(spp.K[1, 2]) // 2, int(spp.K[0, 2]) // 2]


def test_dslr_depth_cache_reused_and_gaussian_fallback(spp, spp_copy, tmp_path):
    first = _parse(spp.root, spp.scene_id, tmp_path / "c").metadata["depth_filenames"]
    stamp = [p.stat().st_mtime_ns for p in first]
    again = _parse(spp.root, spp.scene_id, tmp_path / "c").metadata["depth_filenames"]
    assert again == first and [p.stat().st_mtime_ns for p in again] == stamp

    g = _parse(spp.root, spp.scene_id, tmp_path / "g", dslr_depth="gaussians").metadata
    assert g["depth_filenames"] is None and g["scene"].depth_source == "rendered" and g["scene"].depth_size == spp.size
    shutil.rmtree(spp_copy / "data" / spp.scene_id / "dslr" / "render_depth")
    auto = _parse(spp_copy, spp.scene_id, tmp_path / "a").metadata
    assert auto["depth_filenames"] is None and auto["scene"].depth_source == "rendered"

    from nvsmask3d.console import UserInputError

    with pytest.raises(UserInputError, match=r"render_depth: missing"):
        _parse(spp_copy, spp.scene_id, tmp_path / "a", dslr_depth="remap")


def test_points_and_metadata(spp, spp_copy, tmp_path):
    from plyfile import PlyData

    out = _parse(spp.root, spp.scene_id, tmp_path, device="iphone", eval_interval=4)
    md = out.metadata
    vertex = PlyData.read(str(spp.scene_dir / "scans" / "mesh_aligned_0.05.ply"))["vertex"]
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], 1).astype(np.float32)
    assert md["points3D_xyz"].shape == (spp.num_points, 3)
    assert np.array_equal(md["points3D_xyz"].numpy(), xyz)  # file order, untouched
    assert md["points3D_rgb"].dtype.is_floating_point is False and md["points3D_rgb"].shape == (spp.num_points, 3)
    assert md["scene"].points_path == spp.scene_dir / "scans" / "mesh_aligned_0.05.ply"
    assert md["scene"].ignore_mask_path == spp.scene_dir / "scans" / "mesh_aligned_0.05_mask.txt"
    assert md["scene"].gt_path == spp.root / "ground_truth" / f"{spp.scene_id}.txt"
    assert md["scene"].proposals_path is None
    assert md["scene"].frame_indices == [5, 10, 15, 25, 30, 35, 45, 50, 55]  # every 4th position held out
    ev = _parse(spp.root, spp.scene_id, tmp_path, split="test", device="iphone", eval_interval=4).metadata
    assert ev["scene"].frame_indices == [0, 20, 40]
    assert float(out.dataparser_scale) == 1.0

    # proposals at the authors' place are picked up
    (spp_copy / "mask3d_processed").mkdir()
    (spp_copy / "mask3d_processed" / f"{spp.scene_id}.pt").write_bytes(b"placeholder")
    md2 = _parse(spp_copy, spp.scene_id, tmp_path, device="iphone").metadata
    assert md2["scene"].proposals_path == spp_copy / "mask3d_processed" / f"{spp.scene_id}.pt"
    # --data may also be <root>/data or the scene folder itself
    md3 = _parse(spp_copy / "data" / spp.scene_id, None, tmp_path, device="iphone").metadata
    assert md3["scene"].scene_name == spp.scene_id and md3["scene"].proposals_path == md2["scene"].proposals_path


def test_ground_truth_converted_from_annotation_when_absent(spp, spp_copy, tmp_path):
    from nvsmask3d.data.benchmark_io import read_ids, read_ignore

    (spp_copy / "ground_truth" / f"{spp.scene_id}.txt").unlink()
    md = _parse(spp_copy, spp.scene_id, tmp_path / "cache", device="iphone").metadata
    assert md["scene"].gt_path.parent == tmp_path / "cache"
    ids = read_ids(md["scene"].gt_path, spp.num_points)
    ignore = read_ignore(md["scene"].ignore_mask_path, spp.num_points)
    assert np.array_equal(ids, spp.gt)
    assert ignore.sum() == len(range(0, spp.num_points, 97))
    # the instance of segGroup 0 is the room: dropped like every vertex of a non-instance class
    assert (ids[ids > 0] >= 1000).all()
    off = _parse(spp_copy, spp.scene_id, tmp_path / "cache2", device="iphone", gt_from_annotation=False).metadata
    assert off["scene"].gt_path is None


# ------------------------------------------------------------------------------------------------------------------
# Bad input: one line naming the file
# ------------------------------------------------------------------------------------------------------------------


def _one_line_error(fn, *patterns):
    from nvsmask3d.console import UserInputError

    with pytest.raises(UserInputError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg, msg
    for p in patterns:
        assert p in msg, (p, msg)
    return msg


def test_unknown_scene_lists_existing_ones(spp, tmp_path):
    msg = _one_line_error(lambda: _parse(spp.root, "ffffffffff", tmp_path), "ffffffffff", "no such ScanNet++ scene",
                          spp.scene_id)
    assert str(spp.root / "data") in msg
    _one_line_error(lambda: _parse(spp.root, None, tmp_path), "pass --sequence", spp.scene_id)
    _one_line_error(lambda: _parse(tmp_path / "nowhere", "x", tmp_path), "nowhere", "dataset folder not found")


def test_wrong_point_counts(spp, spp_copy, tmp_path):
    scans = spp_copy / "data" / spp.scene_id / "scans"
    gt = spp_copy / "ground_truth" / f"{spp.scene_id}.txt"
    gt.write_text("".join(gt.read_text().splitlines(keepends=True)[:-5]))
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path, device="iphone"), str(gt),
                    f"expected {spp.num_points}")
    (scans / "mesh_aligned_0.05_mask.txt").write_text(f"1\n{spp.num_points + 3}\n")
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path, device="iphone"), "mesh_aligned_0.05_mask.txt",
                    "out of range")
    gt.unlink()
    (scans / "mesh_aligned_0.05_mask.txt").unlink()
    (scans / "segments.json").write_text(json.dumps({"segIndices": [0] * (spp.num_points - 1)}))
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path / "c", device="iphone"), "segments.json",
                    f"expected {spp.num_points}")


def test_image_listed_in_colmap_but_missing(spp, spp_copy, tmp_path):
    name = spp.dslr_names[7]
    missing = spp_copy / "data" / spp.scene_id / "dslr" / "undistorted_images" / name
    missing.unlink()
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path), str(missing), "images.txt", "image missing")


def test_depth_of_unexpected_size(spp, spp_copy, tmp_path):
    import cv2

    scene = spp_copy / "data" / spp.scene_id
    w, h = spp.size
    bad = scene / "iphone" / "depth" / "frame_000010.png"
    cv2.imwrite(str(bad), np.zeros((h, w + 7), np.uint16))
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path, device="iphone"), str(bad), "differs")
    for p in (scene / "iphone" / "depth").glob("*.png"):
        cv2.imwrite(str(p), np.zeros((h, w + 7), np.uint16))
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path, device="iphone"), "depth map is", "aspect ratio")
    render = scene / "dslr" / "render_depth" / spp.dslr_names[5].replace(".JPG", ".png")
    cv2.imwrite(str(render), np.zeros((h // 2, w // 2), np.uint16))
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path), str(render), f"expected {w}x{h}")


def test_other_bad_input(spp, spp_copy, tmp_path):
    scene = spp_copy / "data" / spp.scene_id
    _one_line_error(lambda: _parse(spp.root, spp.scene_id, tmp_path, eval_interval=1), "eval_interval")
    poses = json.loads((scene / "iphone" / "pose_intrinsic_imu.json").read_text())
    del poses["frame_000015"]
    (scene / "iphone" / "pose_intrinsic_imu.json").write_text(json.dumps(poses))
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path, device="iphone"), "pose_intrinsic_imu.json",
                    "frame_000015")
    images_txt = scene / "dslr" / "colmap" / "images.txt"
    lines = images_txt.read_text().splitlines()
    at = next(k for k, ln in enumerate(lines) if ln.endswith(" " + spp.dslr_names[20]))
    images_txt.write_text("\n".join(lines[:at] + lines[at + 2:]) + "\n")  # the image line and its points line
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path), str(images_txt), "no pose", spp.dslr_names[20])
    assert _parse(spp_copy, spp.scene_id, tmp_path, pose_source="nerfstudio").metadata["scene"].frame_names
    (scene / "scans" / "mesh_aligned_0.05.ply").unlink()
    _one_line_error(lambda: _parse(spp_copy, spp.scene_id, tmp_path), "mesh_aligned_0.05.ply", "missing")


# ------------------------------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_ns_train_trains_a_few_cpu_steps(spp, tmp_path):
    """``ns-train nvsmask3d nvsmask3d-scannetpp --data <root> --sequence <id>`` on CPU, registered through
    ``NERFSTUDIO_DATAPARSER_CONFIGS`` (so it runs before the entry point is installed); means stay the mesh vertices."""
    import torch

    from nvsmask3d.data import io as dio

    exe = Path(sys.executable).parent / "ns-train"
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               NERFSTUDIO_DATAPARSER_CONFIGS="nvsmask3d-scannetpp=nvsmask3d.datasets.scannetpp.dataparser:scannetpp_dataparser")
    cmd = [str(exe), "nvsmask3d", "--machine.device-type", "cpu", "--pipeline.model.rasterizer", "torch",
           "--pipeline.model.num-downscales", "0", "--max-num-iterations", "2", "--steps-per-save", "2",
           "--vis", "tensorboard", "--output-dir", str(tmp_path / "outputs"), "--experiment-name", "spp",
           "--timestamp", "t",
           "nvsmask3d-scannetpp", "--data", str(spp.root), "--sequence", spp.scene_id, "--frame-stride", "10",
           "--cache-dir", str(tmp_path / "cache")]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-3000:])
    ckpts = sorted((tmp_path / "outputs" / "spp" / "nvsmask3d" / "t" / "nerfstudio_models").glob("step-*.ckpt"))
    assert ckpts, out.stdout[-3000:]
    state = torch.load(ckpts[-1], map_location="cpu", weights_only=False)["pipeline"]
    xyz = dio.read_ply_points(spp.scene_dir / "scans" / "mesh_aligned_0.05.ply")[0]
    assert torch.equal(state["_model.gauss_params.means"], torch.from_numpy(xyz))
    assert list((tmp_path / "cache").glob("dslr_depth_undistorted_*/*.png"))  # default mode: DSLR, remapped depth


def test_registration_through_the_environment_and_cli_flags(monkeypatch, tmp_path):
    """``NERFSTUDIO_DATAPARSER_CONFIGS`` finds the spec before the entry point exists; the flags parse with tyro."""
    import tyro
    from nerfstudio.plugins.registry_dataparser import discover_dataparsers

    from nvsmask3d.datasets.scannetpp.dataparser import ScanNetppDataParserConfig

    monkeypatch.setenv("NERFSTUDIO_DATAPARSER_CONFIGS",
                       "nvsmask3d-scannetpp=nvsmask3d.datasets.scannetpp.dataparser:scannetpp_dataparser")
    configs, descriptions = discover_dataparsers()
    assert isinstance(configs["nvsmask3d-scannetpp"], ScanNetppDataParserConfig)
    assert "ScanNet++" in descriptions["nvsmask3d-scannetpp"]
    cfg = tyro.cli(ScanNetppDataParserConfig, args=[
        "--data", str(tmp_path), "--sequence", "0d2ee665be", "--device", "iphone", "--pose-source", "nerfstudio",
        "--dslr-depth", "gaussians", "--frame-stride", "10", "--eval-interval", "8"])
    assert (cfg.device, cfg.pose_source, cfg.dslr_depth, cfg.frame_stride, cfg.eval_interval) == (
        "iphone", "nerfstudio", "gaussians", 10, 8)
    assert cfg.sequence == "0d2ee665be" and cfg.data == tmp_path
