"""Visibility with depth from a camera of its own (ScanNet: 1296x968 colour, 640x480 depth, two intrinsics): the
depth is read at the depth camera's pixel of the point, and a point outside the depth image is not visible."""

from __future__ import annotations

import torch

from nvsmask3d.nvs.visibility import visibility_scores, visible_points

W, H, WD, HD = 1296, 968, 640, 480
K_COLOUR = torch.tensor([[1170.0, 0.0, 648.0], [0.0, 1170.0, 484.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
# Not the colour camera scaled to 640x480 (that would put the principal point at (320, 240)).
K_DEPTH = torch.tensor([[578.0, 0.0, 300.0], [0.0, 578.0, 250.0], [0.0, 0.0, 1.0]], dtype=torch.float64)

# Camera at the origin, OpenGL axes (looks down -z); every point 2 m in front of it.
# P (0, 0): colour pixel (648, 484); depth camera pixel (300, 250), inside the occluder block -> hidden;
#   with the colour camera scaled it would read pixel (320, 240), depth 2 -> visible.
# Q: x = 0.1384 -> depth camera u = 300 + 578 * 0.0692 = 340.0, depth 2 -> visible both ways.
# R: x = -1.06 -> colour u = 648 - 1170 * 0.53 = 27.9 (inside), depth camera u = 300 - 306.3 < 0 -> not visible;
#   scaled, u = 13.8 -> visible.
POINTS = torch.tensor([[0.0, 0.0, -2.0], [0.1384, 0.0, -2.0], [-1.06, 0.0, -2.0]], dtype=torch.float64)


def _depth() -> torch.Tensor:
    depth = torch.full((1, HD, WD), 2.0)
    depth[0, 245:255, 295:305] = 0.5  # an occluder in front of P, in the depth camera's pixels
    return depth


def _pose() -> torch.Tensor:
    c2w = torch.zeros(1, 3, 4, dtype=torch.float64)
    c2w[0, :3, :3] = torch.eye(3, dtype=torch.float64)
    return c2w


def test_depth_is_read_in_the_depth_cameras_geometry():
    got = visible_points(POINTS, _pose(), K_COLOUR[None], (W, H), _depth(), 0.05, depth_K=K_DEPTH[None])
    assert got.tolist() == [[False, True, False]]
    scaled = visible_points(POINTS, _pose(), K_COLOUR[None], (W, H), _depth(), 0.05)
    assert scaled.tolist() == [[True, True, True]]  # what assuming one camera at two resolutions would give


def test_scores_use_the_depth_camera_and_do_not_depend_on_chunking():
    masks = torch.tensor([[True, True, True], [True, False, False], [False, True, True]])
    for point_chunk in (1, 2, None):
        scores = visibility_scores(POINTS, masks, _pose(), K_COLOUR[None], (W, H), _depth(), 0.05,
                                   point_chunk=point_chunk, depth_K=K_DEPTH[None])
        assert scores.tolist() == [[1], [0], [1]]
