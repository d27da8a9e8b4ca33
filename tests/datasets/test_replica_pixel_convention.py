"""The one pixel convention on real data: Replica room0 frames (NICE-SLAM layout, integer-centre K on disk).

Pixel (i, j) covers [j, j + 1) x [i, i + 1). The Replica dataparser converts the release's K once (cx + 0.5,
cy + 0.5), fusion back-projects at pixel centres (j + 0.5, i + 0.5), and the nerfstudio cameras it hands out must
then put every back-projected point back on the centre of the pixel it came from.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

REAL_ROOM0 = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "replica-room0"
VOXEL = 0.01
FRAMES = (0, 10, 19)

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (REAL_ROOM0 / "traj.txt").is_file(), reason=f"no real Replica frames at {REAL_ROOM0}"),
]


@pytest.fixture(scope="module")
def room0(tmp_path_factory):
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    cfg = ReplicaDataParserConfig(data=REAL_ROOM0, cache_dir=tmp_path_factory.mktemp("room0"), voxel_size=VOXEL)
    return cfg.setup().get_dataparser_outputs("train")


def _camera(out, i: int):
    """(K [3, 3], OpenGL camera-to-world [4, 4]) of camera i, as nerfstudio gets them."""
    cams = out.cameras
    fx, fy, cx, cy = (float(getattr(cams, k)[i, 0]) for k in ("fx", "fy", "cx", "cy"))
    c2w = np.eye(4)
    c2w[:3] = cams.camera_to_worlds[i].double().numpy()
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), c2w


def _project(K, c2w_gl, xyz):
    """Continuous pixel coordinates u, v and depth z of world points in an OpenGL camera (looks down -z)."""
    w2c = np.linalg.inv(c2w_gl)
    cam = xyz @ w2c[:3, :3].T + w2c[:3, 3]
    z = -cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[:, 0] / z + K[0, 2]
        v = -K[1, 1] * cam[:, 1] / z + K[1, 2]
    return u, v, z


def _sensor_depth(out, i: int) -> np.ndarray:
    from nvsmask3d.data import io as dio
    from nvsmask3d.data.scene_metadata import SceneMetadata

    meta = SceneMetadata.of(out.metadata)
    return dio.read_depth_png(meta.depth_filenames[i]).astype(np.float64) * meta.depth_unit_scale_factor


def test_room0_intrinsics_are_converted_once(room0):
    # cam_params.json: fx = fy = 600, cx 599.5, cy 339.5 (integer pixel centres, 1200x680) -> 600.0, 340.0
    K, _ = _camera(room0, 0)
    assert K.tolist() == [[600.0, 0.0, 600.0], [0.0, 600.0, 340.0], [0.0, 0.0, 1.0]]


def test_room0_backprojected_points_land_on_their_own_pixel_centres(room0):
    from nvsmask3d.data.rgbd_fusion import backproject_depth

    for i in FRAMES:
        K, c2w_gl = _camera(room0, i)
        depth = _sensor_depth(room0, i)
        c2w_cv = c2w_gl @ np.diag([1.0, -1.0, -1.0, 1.0])  # fusion works in OpenCV axes
        xyz, pix = backproject_depth(depth, K, c2w_cv)
        assert len(xyz) > 0.9 * depth.size
        u, v, z = _project(K, c2w_gl, xyz)
        assert np.abs(u - (pix[:, 0] + 0.5)).max() < 0.05
        assert np.abs(v - (pix[:, 1] + 0.5)).max() < 0.05
        # (b) the re-projected z is the sensor depth of that pixel: a rigid transform and its inverse in float64
        # move a point of a few metres by ~1e-15 relative, far below 1e-6 m
        assert np.abs(z - depth[pix[:, 1], pix[:, 0]]).max() < 1e-6


def test_room0_depth_rendered_from_the_fused_cloud_matches_sensor_depth(room0):
    # A z-buffer of the fused cloud: each point lands on pixel (floor(v), floor(u)) and the nearest one wins.
    # Tolerance: a fused point is the mean of the back-projected points of one voxel of side s = 1 cm, so it lies
    # within the voxel's diagonal sqrt(3)·s = 1.73 cm of every surface point it averages, including the one this
    # pixel sees, and its depth differs from that point's by at most sqrt(3)·s. Only pixels whose nearest fused
    # point belongs to another surface (occlusion edges) may miss: they are ~1.5% of the pixels here.
    xyz = room0.metadata["points3D_xyz"].double().numpy()
    tol = math.sqrt(3.0) * VOXEL
    for i in FRAMES:
        K, c2w_gl = _camera(room0, i)
        depth = _sensor_depth(room0, i)
        h, w = depth.shape
        u, v, z = _project(K, c2w_gl, xyz)
        inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        rendered = np.full((h, w), np.inf)
        np.minimum.at(rendered, (np.floor(v[inside]).astype(int), np.floor(u[inside]).astype(int)), z[inside])
        both = np.isfinite(rendered) & (depth > 0)
        assert both.mean() > 0.25
        err = np.abs(rendered[both] - depth[both])
        assert np.mean(err <= tol) >= 0.97, np.mean(err <= tol)
        assert np.median(err) < 0.2 * VOXEL  # measured 1.2 mm on these frames
