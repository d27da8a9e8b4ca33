"""Frustum specs: viser's OpenCV camera frame and scaled world, vertical field of view, order and colours."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch


def _random_c2w(seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    q = q * torch.sign(torch.det(q))
    return torch.cat([q, torch.randn(3, 1, generator=g, dtype=torch.float64)], dim=1)


def test_viser_pose_is_the_opencv_camera_at_ten_times_the_position() -> None:
    import viser.transforms as vtf

    from nvsmask3d.viewer.frustums import c2w_to_viser, viser_to_c2w

    for seed in range(5):
        c2w = _random_c2w(seed)
        wxyz, position = c2w_to_viser(c2w)
        R_cv = vtf.SO3(wxyz).as_matrix()
        R_gl = c2w[:, :3].numpy()
        # Same x axis; OpenCV's y (down) and z (forward) are OpenGL's −y and −z.
        np.testing.assert_allclose(R_cv[:, 0], R_gl[:, 0], atol=1e-12)
        np.testing.assert_allclose(R_cv[:, 1], -R_gl[:, 1], atol=1e-12)
        np.testing.assert_allclose(R_cv[:, 2], -R_gl[:, 2], atol=1e-12)
        np.testing.assert_allclose(position, 10.0 * c2w[:, 3].numpy(), atol=1e-12)
        np.testing.assert_allclose(viser_to_c2w(wxyz, position), c2w.numpy(), atol=1e-12)


def test_proposal_frustums_lists_reference_then_interpolated_cameras() -> None:
    from nvsmask3d.nvs.cameras import interpolate_poses_batched
    from nvsmask3d.nvs.views import ObjectViews, SceneCameras
    from nvsmask3d.nvs.visibility import TopKViews
    from nvsmask3d.viewer.frustums import FrustumStyle, median_position, proposal_frustums

    W, H, C = 1200, 680, 4
    c2w = torch.stack([_random_c2w(s) for s in range(C)]).float()
    K = torch.tensor([[600.0, 0.0, 599.5], [0.0, 500.0, 339.5], [0.0, 0.0, 1.0]]).repeat(C, 1, 1)
    scene = SceneCameras(points=torch.zeros(5, 3), c2w=c2w, K=K, image_size=(W, H), depth=torch.zeros(C, 2, 2))
    # Proposal 0: cameras 3 and 1 (in that frame order); proposal 1: camera 2 only.
    top = TopKViews(torch.tensor([[3, 1, -1], [2, -1, -1]]), torch.tensor([[True, True, False], [True, False, False]]))
    medians = torch.tensor([[0.5, -1.0, 2.0], [0.0, 0.0, 0.0]])
    interp = interpolate_poses_batched(c2w[top.views.clamp_min(0)], top.valid, medians, 2)
    views = ObjectViews(torch.zeros(2, C, dtype=torch.long), top, medians, interp, K[interp.ref_index])
    style = FrustumStyle(reference_color=(1, 2, 3), interpolated_color=(4, 5, 6))

    specs = proposal_frustums(scene, views, 0, style, prefix="/p")
    assert [(s.name, s.kind, s.index, s.camera) for s in specs] == [
        ("/p/reference_000", "reference", 0, 3),
        ("/p/reference_001", "reference", 1, 1),
        ("/p/interpolated_000", "interpolated", 0, 0),
        ("/p/interpolated_001", "interpolated", 1, 1),
    ]
    for s in specs:
        assert s.fov == pytest.approx(2 * math.atan(680 / (2 * 500.0)), abs=1e-12)
        assert s.aspect == pytest.approx(1200 / 680, abs=1e-12)
        assert s.color == ((1, 2, 3) if s.kind == "reference" else (4, 5, 6))
    np.testing.assert_allclose(specs[0].c2w, c2w[3].double().numpy(), atol=1e-12)
    np.testing.assert_allclose(specs[3].c2w, interp.poses[1].double().numpy(), atol=1e-12)
    np.testing.assert_allclose(median_position(views, 0), [5.0, -10.0, 20.0], atol=1e-6)
    # A single view: no interpolation.
    assert [s.kind for s in proposal_frustums(scene, views, 1, style)] == ["reference"]
