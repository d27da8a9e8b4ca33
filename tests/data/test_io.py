"""Tests for nvsmask3d.data.io: PLY points, depth PNGs, poses, intrinsics, numbered files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest


def _random_cloud(n=50, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    return xyz, rgb


def test_ply_roundtrip_is_bit_identical_and_keeps_order(tmp_path):
    from nvsmask3d.data.io import read_ply_points, write_ply_points

    xyz, rgb = _random_cloud()
    path = tmp_path / "cloud.ply"
    write_ply_points(path, xyz, rgb)
    xyz2, rgb2 = read_ply_points(path)
    assert xyz2.dtype == np.float32 and rgb2.dtype == np.uint8
    assert xyz2.shape == (50, 3) and rgb2.shape == (50, 3)
    assert xyz2.tobytes() == xyz.tobytes()
    assert rgb2.tobytes() == rgb.tobytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply"]  # no temp file left


def test_write_ply_leaves_nothing_on_failure(tmp_path, monkeypatch):
    import plyfile

    from nvsmask3d.data.io import write_ply_points

    def boom(self, stream):
        stream.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(plyfile.PlyData, "write", boom)
    xyz, rgb = _random_cloud()
    with pytest.raises(OSError):
        write_ply_points(tmp_path / "cloud.ply", xyz, rgb)
    assert list(tmp_path.iterdir()) == []


def _write_mesh(path: Path, xyz, rgb, faces, text=False, float_colours=False):
    from plyfile import PlyData, PlyElement

    fields = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    fields += [("red", "f4"), ("green", "f4"), ("blue", "f4")] if float_colours else [
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("alpha", "u1"),
    ]
    vertex = np.zeros(len(xyz), dtype=fields)
    for i, k in enumerate("xyz"):
        vertex[k] = xyz[:, i]
    for i, k in enumerate(("red", "green", "blue")):
        vertex[k] = rgb[:, i] / 255.0 if float_colours else rgb[:, i]
    face = np.empty(len(faces), dtype=[("vertex_indices", "i4", (len(faces[0]),))])
    face["vertex_indices"] = faces
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")], text=text).write(str(path))


@pytest.mark.parametrize("text", [False, True])
@pytest.mark.parametrize("face_size", [3, 4])
def test_read_mesh_vertices_in_file_order(tmp_path, text, face_size):
    from nvsmask3d.data.io import read_ply_points

    xyz, rgb = _random_cloud(20, seed=1)
    faces = np.arange(face_size * 5).reshape(5, face_size) % 20
    path = tmp_path / "scene_mesh.ply"
    _write_mesh(path, xyz.astype(np.float64), rgb, faces, text=text)
    xyz2, rgb2 = read_ply_points(path)
    np.testing.assert_array_equal(xyz2, xyz)  # float64 in the file: exactly the float32 values written
    np.testing.assert_array_equal(rgb2, rgb)


def test_read_float_colours(tmp_path):
    from nvsmask3d.data.io import read_ply_points

    xyz, rgb = _random_cloud(10, seed=2)
    path = tmp_path / "m.ply"
    _write_mesh(path, xyz, rgb, np.array([[0, 1, 2]]), float_colours=True)
    _, rgb2 = read_ply_points(path)
    np.testing.assert_array_equal(rgb2, rgb)


def test_read_ply_errors_name_the_path(tmp_path):
    from plyfile import PlyData, PlyElement

    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.io import read_ply_points

    missing = tmp_path / "nope.ply"
    with pytest.raises(UserInputError, match="nope.ply"):
        read_ply_points(missing)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a ply file\n")
    with pytest.raises(UserInputError, match="garbage.ply"):
        read_ply_points(garbage)
    no_vertex = tmp_path / "novertex.ply"
    PlyData([PlyElement.describe(np.zeros(3, dtype=[("a", "f4")]), "thing")]).write(str(no_vertex))
    with pytest.raises(UserInputError, match="novertex.ply.*vertex"):
        read_ply_points(no_vertex)


def test_depth_png_roundtrip_and_errors(tmp_path):
    import cv2

    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.images import image_size
    from nvsmask3d.data.io import read_depth_png

    depth = (np.arange(12 * 7).reshape(7, 12) * 700).astype(np.uint16)
    path = tmp_path / "d.png"
    cv2.imwrite(str(path), depth)
    out = read_depth_png(path)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, depth)
    assert image_size(path, "depth map") == (12, 7)

    colour = tmp_path / "c.png"
    cv2.imwrite(str(colour), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(UserInputError, match="c.png"):
        read_depth_png(colour)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x00\x01garbage")
    with pytest.raises(UserInputError, match="bad.png"):
        read_depth_png(bad)
    with pytest.raises(UserInputError, match="bad.png.*depth map"):
        image_size(bad, "depth map")


def test_pose_readers(tmp_path):
    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.io import read_pose_txt, read_trajectory_txt

    pose = np.arange(16, dtype=np.float64).reshape(4, 4)
    p = tmp_path / "0.txt"
    np.savetxt(p, pose)
    np.testing.assert_array_equal(read_pose_txt(p), pose)
    p34 = tmp_path / "1.txt"
    np.savetxt(p34, pose[:3])
    np.testing.assert_array_equal(read_pose_txt(p34), np.concatenate([pose[:3], [[0, 0, 0, 1]]]))
    pinf = tmp_path / "2.txt"
    pinf.write_text("inf inf inf inf\n" * 4)
    assert np.isinf(read_pose_txt(pinf)).all()
    bad = tmp_path / "3.txt"
    bad.write_text("1 2 3\n")
    with pytest.raises(UserInputError, match="3.txt.*4x4"):
        read_pose_txt(bad)
    words = tmp_path / "4.txt"
    words.write_text("a b c d\n")
    with pytest.raises(UserInputError, match="4.txt"):
        read_pose_txt(words)
    with pytest.raises(UserInputError, match="5.txt"):
        read_pose_txt(tmp_path / "5.txt")

    traj = np.stack([pose + i for i in range(3)])
    t = tmp_path / "traj.txt"
    np.savetxt(t, traj.reshape(3, 16))
    np.testing.assert_array_equal(read_trajectory_txt(t), traj)
    t_bad = tmp_path / "traj_bad.txt"
    np.savetxt(t_bad, np.zeros((3, 12)))
    with pytest.raises(UserInputError, match="traj_bad.txt.*16"):
        read_trajectory_txt(t_bad)


def test_intrinsics_readers(tmp_path):
    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.io import read_cam_params_json, read_intrinsics_txt

    K = np.array([[600.0, 0, 599.5], [0, 601.0, 339.5], [0, 0, 1]])
    p3 = tmp_path / "k3.txt"
    np.savetxt(p3, K)
    np.testing.assert_array_equal(read_intrinsics_txt(p3), K)
    K4 = np.eye(4)
    K4[:3, :3] = K
    p4 = tmp_path / "k4.txt"
    np.savetxt(p4, K4)
    np.testing.assert_array_equal(read_intrinsics_txt(p4), K)
    p2 = tmp_path / "k2.txt"
    np.savetxt(p2, np.eye(2))
    with pytest.raises(UserInputError, match="k2.txt"):
        read_intrinsics_txt(p2)

    cam = tmp_path / "cam_params.json"
    params_in = {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5, "scale": 6553.5}
    cam.write_text(json.dumps({"camera": params_in}))
    params = read_cam_params_json(cam)
    assert params == {"w": 1200.0, "h": 680.0, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5, "scale": 6553.5}
    cam_bad = tmp_path / "cam_bad.json"
    cam_bad.write_text(json.dumps({"camera": {"w": 1200}}))
    with pytest.raises(UserInputError, match="cam_bad.json"):
        read_cam_params_json(cam_bad)


def test_numbered_files_sort_numerically(tmp_path):
    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.io import numbered_files

    for i in [10, 9, 0, 100, 2, 1]:
        (tmp_path / f"{i}.jpg").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("x")
    found = numbered_files(tmp_path, r"(\d+)\.jpg")
    assert [n for n, _ in found] == [0, 1, 2, 9, 10, 100]
    assert [p.name for _, p in found] == ["0.jpg", "1.jpg", "2.jpg", "9.jpg", "10.jpg", "100.jpg"]
    (tmp_path / "01.jpg").write_bytes(b"")
    with pytest.raises(UserInputError, match="frame number 1"):
        numbered_files(tmp_path, r"(\d+)\.jpg")


def test_opencv_to_opengl_pose_conversion():
    from nvsmask3d.data.io import opencv_c2w_to_opengl

    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    c2w = np.eye(4)
    c2w[:3, :3] = R
    c2w[:3, 3] = [1.0, -2.0, 0.5]
    gl = opencv_c2w_to_opengl(c2w)
    np.testing.assert_allclose(gl[:3, 0], R[:, 0], atol=1e-12)
    np.testing.assert_allclose(gl[:3, 1], -R[:, 1], atol=1e-12)
    np.testing.assert_allclose(gl[:3, 2], -R[:, 2], atol=1e-12)
    np.testing.assert_array_equal(gl[:3, 3], c2w[:3, 3])  # camera centre unchanged
    np.testing.assert_allclose(opencv_c2w_to_opengl(gl), c2w, atol=1e-15)  # an involution
    assert np.isclose(np.linalg.det(gl[:3, :3]), 1.0)
    # batched [N, 3, 4]
    batch = np.stack([c2w[:3], c2w[:3]])
    np.testing.assert_allclose(opencv_c2w_to_opengl(batch), np.stack([gl[:3], gl[:3]]), atol=1e-15)
