"""The one pixel convention: pixel j covers [j, j + 1); scale_intrinsics and the integer-centre conversion."""

from __future__ import annotations

import numpy as np
import torch

from nvsmask3d.data.intrinsics import integer_centre_to_continuous, scale_intrinsics

K_TEST = np.array([[20.0, 0.5, 16.0], [0.0, 21.0, 12.0], [0.0, 0.0, 1.0]])  # for 32x24 images, with a skew
W_TEST, H_TEST = 32, 24


def test_scale_intrinsics_keeps_pixel_centres():
    K_half = scale_intrinsics(K_TEST, (W_TEST, H_TEST), (W_TEST // 2, H_TEST // 2))
    p = np.array([0.3, -0.2, 2.0])
    u_full = K_TEST @ p / p[2]
    u_half = K_half @ p / p[2]
    # continuous convention: full-res pixel j covers [j, j + 1), half-res pixel j covers [2j, 2j + 2) of the full
    # image, so a point at full-res u is at u / 2 (the centre 2j + 1 of a half-res pixel maps to its centre j + 0.5)
    np.testing.assert_allclose(u_half[:2], u_full[:2] / 2, atol=1e-12)
    assert K_half.tolist() == [[10.0, 0.25, 8.0], [0.0, 10.5, 6.0], [0.0, 0.0, 1.0]]
    assert K_TEST[0, 2] == 16.0  # the input is not modified


def test_scale_intrinsics_batched_tensors():
    K = torch.from_numpy(np.stack([K_TEST, 2 * K_TEST])).float()
    K[:, 2, 2] = 1.0
    out = scale_intrinsics(K, (32, 24), (256, 192))  # x8 in both directions
    assert isinstance(out, torch.Tensor) and out.shape == (2, 3, 3)
    assert out[0].tolist() == [[160.0, 4.0, 128.0], [0.0, 168.0, 96.0], [0.0, 0.0, 1.0]]
    assert out[1, 0, 2].item() == 256.0 and K[1, 0, 2].item() == 32.0


def test_integer_centre_to_continuous_replica():
    # Replica: fx = fy = 600, cx 599.5, cy 339.5 for 1200x680: the image centre in integer-centre coordinates.
    # Continuous: the image spans [0, 1200) x [0, 680), centre (600, 340).
    K = integer_centre_to_continuous([[600.0, 0.0, 599.5], [0.0, 600.0, 339.5], [0.0, 0.0, 1.0]])
    assert K.tolist() == [[600.0, 0.0, 600.0], [0.0, 600.0, 340.0], [0.0, 0.0, 1.0]]
