"""Depth kept as the files' 16-bit values (RawDepth) converts to exactly the float32 metres of load_depth_maps, so
the visibility test on converted chunks gives identical scores."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nvsmask3d.data.depth import RawDepth, depth_to_metres, load_depth_maps, load_raw_depth_maps
from nvsmask3d.nvs.visibility import visibility_scores, visible_points

W, H, C = 40, 30, 6


def write_maps(folder: Path, seed: int = 0):
    import cv2

    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 65536, (C, H, W), dtype=np.uint16)
    raw[:, :3] = 0  # no measurement
    raw[0, 5:9, 5:9] = 65535
    paths = []
    for i in range(C):
        path = folder / f"depth_{i:03d}.png"
        assert cv2.imwrite(str(path), raw[i])
        paths.append(path)
    return raw, paths


@pytest.mark.parametrize("unit_scale", [1 / 6553.5, 0.001, 1 / 5000.0, 0.1])
def test_raw_depth_round_trip_is_bit_identical_to_the_float_maps(tmp_path: Path, unit_scale: float) -> None:
    raw, paths = write_maps(tmp_path)
    metres = load_depth_maps(paths, unit_scale)
    stored = load_raw_depth_maps(paths, unit_scale)
    assert isinstance(stored, RawDepth) and stored.values.dtype == torch.uint16 and stored.shape == (C, H, W)
    assert np.array_equal(stored.values.numpy(), raw)
    assert stored.values.element_size() * 2 == metres.element_size()  # half the memory
    for got in (stored.metres(), depth_to_metres(stored.values, unit_scale),
                torch.cat([stored.metres(slice(c, c + 4)) for c in range(0, C, 4)])):
        assert got.dtype == torch.float32
        assert torch.equal(got.view(torch.int32), metres.view(torch.int32))  # bit for bit
    index = torch.tensor([4, 1, 1])
    assert torch.equal(stored.metres(index), metres[index])
    assert bool((stored.metres()[:, :3] == 0).all())


def test_visibility_on_converted_chunks_equals_the_float_maps(tmp_path: Path) -> None:
    """Points put exactly at the stored depth, and at ± delta of it (the boundary of |z − d| <= delta): the scores
    and the per-point visibility are the float maps' ones, camera chunk by camera chunk."""
    unit_scale, delta = 1 / 6553.5, 0.05
    raw, paths = write_maps(tmp_path, seed=3)
    metres = load_depth_maps(paths, unit_scale)
    stored = load_raw_depth_maps(paths, unit_scale)
    fx = 30.0
    K = torch.tensor([[fx, 0, W / 2], [0, fx, H / 2], [0, 0, 1]], dtype=torch.float64).expand(C, 3, 3).clone()
    c2w = torch.zeros(C, 3, 4, dtype=torch.float64)
    c2w[:, :3, :3] = torch.eye(3, dtype=torch.float64)  # all cameras at the origin, looking down -z
    rng = np.random.default_rng(1)
    cam = rng.integers(0, C, 3000)
    i, j = rng.integers(0, H, 3000), rng.integers(0, W, 3000)
    d = metres[cam, i, j].double()
    z = d + torch.from_numpy(rng.choice([-delta, 0.0, delta, 1e-9, -1e-9], 3000))
    u, v = torch.from_numpy(j + 0.5), torch.from_numpy(i + 0.5)
    pts = torch.stack([(u - W / 2) * z / fx, -(v - H / 2) * z / fx, -z], dim=1)
    masks = torch.from_numpy(rng.random((7, 3000)) < 0.5)
    ref = visibility_scores(pts, masks, c2w, K, (W, H), metres, delta)
    chunks = [visibility_scores(pts, masks, c2w[c:c + 2], K[c:c + 2], (W, H), stored.metres(slice(c, c + 2)), delta)
              for c in range(0, C, 2)]
    assert torch.equal(torch.cat(chunks, dim=1), ref)
    assert int(ref.sum()) > 0
    vis = visible_points(pts, c2w, K, (W, H), metres, delta)
    assert torch.equal(visible_points(pts, c2w, K, (W, H), stored.metres(), delta), vis)
    assert 0 < int(vis.sum()) < vis.numel()


def test_raw_depth_refuses_other_dtypes() -> None:
    with pytest.raises(ValueError, match="uint16"):
        RawDepth(torch.zeros(1, 2, 2), 0.001)
    with pytest.raises(ValueError, match="uint16"):
        depth_to_metres(torch.zeros(2, dtype=torch.int32), 0.001)
    with pytest.raises(ValueError, match="positive"):
        RawDepth(torch.zeros(1, 2, 2, dtype=torch.uint16), 0.0)
