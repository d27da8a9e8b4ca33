"""Side-by-side check of :func:`rasterization_torch` against gsplat's CUDA ``rasterization`` (needs CUDA)."""

from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor

from nvsmask3d.render.torch_ref import rasterization_torch

PARAMS = ("means", "quats", "scales", "opacities", "colors")


def relative_error(ours: Tensor, ref: Tensor) -> float:
    """||ours - ref|| / ||ref|| (0 when both are zero, inf when only ref is)."""
    num = float((ours.double() - ref.double()).norm())
    den = float(ref.double().norm())
    if den == 0.0:
        return 0.0 if num == 0.0 else float("inf")
    return num / den


def compare_with_gsplat(
    scene: Dict[str, Tensor],
    width: int,
    height: int,
    sh_degree: Optional[int] = 3,
    backgrounds: Optional[Tensor] = None,  # [C, 3]
    seed: int = 0,
) -> Dict[str, float]:
    """Render one scene with both rasterizers in "RGB+ED" mode and compare images and gradients.

    The loss is a fixed random weighting of RGB, alpha and (scaled) expected depth, so every output contributes
    to the gradients.

    Args:
        scene: Keyword arguments of ``rasterization`` (means, quats, scales, opacities, colors, viewmats, Ks)
            on a CUDA device.
        width: Image width.
        height: Image height.
        sh_degree: SH degree of ``colors`` (None for plain colours).
        backgrounds: Optional [C, 3] background colours.
        seed: Seed of the loss weights.

    Returns:
        ``rgb_max_abs``, ``alpha_max_abs``, ``rgb_frac_over_1e-3`` and ``alpha_frac_over_1e-3`` (fraction of
        values off by more than 1e-3), ``depth_max_abs`` (ED, where gsplat's alpha > 0.5), ``radii_mismatch``
        (fraction of [C, N] radii that differ), and ``grad_<name>`` relative gradient errors for the five
        parameters and ``means2d``.
    """
    from gsplat import rasterization

    assert scene["means"].is_cuda, "compare_with_gsplat needs the scene on a CUDA device"
    results = {}
    for name, fn in (("gsplat", rasterization), ("torch", rasterization_torch)):
        params = {k: v.detach().clone().requires_grad_(k in PARAMS) for k, v in scene.items()}
        colors, alphas, meta = fn(
            **params,
            width=width,
            height=height,
            sh_degree=sh_degree,
            backgrounds=backgrounds,
            render_mode="RGB+ED",
            packed=False,
        )
        meta["means2d"].retain_grad()
        gen = torch.Generator(device=colors.device).manual_seed(seed)
        w_rgb = torch.randn(colors[..., :3].shape, generator=gen, device=colors.device)
        w_a = torch.randn(alphas.shape, generator=gen, device=colors.device)
        w_d = torch.randn(alphas.shape, generator=gen, device=colors.device) * 0.1
        loss = (colors[..., :3] * w_rgb).sum() + (alphas * w_a).sum() + (colors[..., 3:] * w_d).sum()
        loss.backward()
        grads = {k: params[k].grad.detach().clone() for k in PARAMS}
        grads["means2d"] = meta["means2d"].grad.detach().clone()
        results[name] = (colors.detach(), alphas.detach(), meta["radii"].detach(), grads)
    (c_ref, a_ref, r_ref, g_ref), (c_our, a_our, r_our, g_our) = results["gsplat"], results["torch"]
    solid = a_ref > 0.5
    d_rgb = (c_our[..., :3] - c_ref[..., :3]).abs()
    d_alpha = (a_our - a_ref).abs()
    out = {
        "rgb_max_abs": float(d_rgb.max()),
        "alpha_max_abs": float(d_alpha.max()),
        # A pixel where one Gaussian's float32 alpha lands on the other side of 1/255 in the two kernels differs by
        # up to ~(1/255) |colour difference|; these isolated flips are counted apart from the bulk agreement.
        "rgb_frac_over_1e-3": float((d_rgb > 1e-3).float().mean()),
        "alpha_frac_over_1e-3": float((d_alpha > 1e-3).float().mean()),
        "depth_max_abs": float((c_our[..., 3:] - c_ref[..., 3:]).abs()[solid].max()) if solid.any() else 0.0,
        "radii_mismatch": float((r_our != r_ref).float().mean()),
    }
    for k in g_ref:
        out[f"grad_{k}"] = relative_error(g_our[k], g_ref[k])
    return out
