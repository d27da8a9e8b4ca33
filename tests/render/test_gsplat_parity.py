"""rasterization_torch against gsplat's CUDA rasterization on the same GPU (skipped without CUDA)."""

from __future__ import annotations

import pytest
import torch

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA for gsplat's kernels"),
]

W, H = 256, 192


@pytest.mark.parametrize("scene_kind,seed", [("cloud", 0), ("cloud", 1), ("room", 2)])
def test_images_and_gradients_match_gsplat(scene_kind, seed):
    from nvsmask3d.testing.gsplat_parity_check import compare_with_gsplat
    from nvsmask3d.testing.synthetic_scenes import box_room_scene, random_cloud_scene

    make = random_cloud_scene if scene_kind == "cloud" else box_room_scene
    scene = make(3000, W, H, n_cams=2, sh_degree=3, seed=seed, device="cuda")
    bg = torch.tensor([[0.1490, 0.1647, 0.2157], [1.0, 1.0, 1.0]], device="cuda")
    r = compare_with_gsplat(scene, W, H, sh_degree=3, backgrounds=bg, seed=seed)
    assert r["radii_mismatch"] <= 1e-3, r
    # Images agree to 1e-3 everywhere except isolated pixels where one Gaussian's float32 alpha sits within
    # rounding of the 1/255 cut-off and the two kernels decide differently; such a flip moves a pixel by at most
    # about (1/255) * |colour difference| (measured: 1.3e-3 and 1.6e-3 on two of four scenes, <= 5e-6 elsewhere).
    assert r["rgb_frac_over_1e-3"] <= 1e-4 and r["alpha_frac_over_1e-3"] <= 1e-4, r
    assert r["rgb_max_abs"] <= 8e-3 and r["alpha_max_abs"] <= 5e-3, r
    for name in ("means", "quats", "scales", "opacities", "colors", "means2d"):
        assert r[f"grad_{name}"] <= 1e-2, (name, r)


def test_get_rasterizer_auto_is_gsplat():
    import gsplat

    from nvsmask3d.render import get_rasterizer

    assert get_rasterizer("auto") is gsplat.rasterization
    assert get_rasterizer("gsplat") is gsplat.rasterization


@pytest.mark.parametrize("seed", [0, 1])
def test_depth_only_mode_is_the_depth_channel(seed):
    """gsplat's 'ED' render (the occlusion renders) equals the depth channel and alpha of 'RGB+ED', bit for bit."""
    import gsplat

    from nvsmask3d.testing.synthetic_scenes import random_cloud_scene

    scene = random_cloud_scene(20000, W, H, n_cams=3, sh_degree=3, seed=seed, device="cuda")
    both, alpha_both, _ = gsplat.rasterization(**scene, width=W, height=H, sh_degree=3, render_mode="RGB+ED")
    depth, alpha, _ = gsplat.rasterization(**scene, width=W, height=H, sh_degree=3, render_mode="ED")
    assert torch.equal(both[..., -1:], depth) and torch.equal(alpha_both, alpha)
