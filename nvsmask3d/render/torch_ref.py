"""A plain-torch twin of ``gsplat.rasterization`` (gsplat 1.4.0, pinhole, classic or antialiased).

Same signature, same per-pixel rules, runs on CPU or GPU, differentiable in means, quats, scales, opacities and
colours. See :mod:`nvsmask3d.render.footprints` and :mod:`nvsmask3d.render.composite` for how pixels are enumerated
without a dense [pixels x Gaussians] tensor and how memory is bounded.
"""

from __future__ import annotations

import math
from typing import Dict, Optional, Tuple

import torch
from torch import Tensor

from nvsmask3d.render.composite import RasterConfig, rasterize_to_pixels
from nvsmask3d.render.projection import camera_centres, project_gaussians, spherical_harmonics

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
# Pixel evaluations per depth slab. On CPU small slabs keep the temporaries cache-resident (and below the size
# at which the allocator hands memory back to the OS); on a GPU larger slabs mean fewer kernel launches.
DEFAULT_MAX_PAIRS_CPU = 1 << 19
DEFAULT_MAX_PAIRS_CUDA = 1 << 23


def rasterization_torch(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, D] | [C, N, D] | [N, K, 3] | [C, N, K, 3]
    viewmats: Tensor,  # [C, 4, 4]
    Ks: Tensor,  # [C, 3, 3]
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    eps2d: float = 0.3,
    sh_degree: Optional[int] = None,
    packed: bool = True,
    tile_size: int = 16,
    backgrounds: Optional[Tensor] = None,  # [C, D]
    render_mode: str = "RGB",
    sparse_grad: bool = False,
    absgrad: bool = False,
    rasterize_mode: str = "classic",
    max_pairs_per_chunk: Optional[int] = None,
    cell_width: int = 8,
    **ignored,
) -> Tuple[Tensor, Tensor, Dict]:
    """Rasterize 3D Gaussians into a batch of pinhole cameras, matching ``gsplat.rasterization`` 1.4.0.

    Per-pixel rules (as gsplat's CUDA kernels): pixel centres at (x + 0.5, y + 0.5) (docs/method.md#conventions);
    a Gaussian is evaluated at every pixel of every tile (tile_size^2 pixels) that its radius box touches;
    sigma = 0.5 d^T conic d with d = mean2d - pixel; alpha = min(0.999, o exp(-sigma)); pixels with sigma < 0 or
    alpha < 1/255 are skipped; Gaussians are composited front to back by camera depth and a pixel stops before the
    Gaussian that would bring its transmittance to <= 1e-4; the background is added as T_final * bg. "ED" divides
    the accumulated depth by max(alpha, 1e-10).

    ``packed``, ``sparse_grad`` and ``channel_chunk`` change only how gsplat stores things; the results here are
    always returned in gsplat's unpacked layout ([C, N] per-camera arrays), with dense gradients. Distributed
    mode, fisheye/ortho cameras and precomputed covariances are not supported (they raise).

    Args:
        means: [N, 3] Gaussian centres.
        quats: [N, 4] wxyz quaternions (normalised inside).
        scales: [N, 3] activated scales.
        opacities: [N] activated opacities.
        colors: [N, D] or [C, N, D] colours when ``sh_degree`` is None, else [N, K, 3] or [C, N, K, 3] SH
            coefficients (colour = max(SH(dir) + 0.5, 0), dir from the camera centre to the Gaussian).
        viewmats: [C, 4, 4] world-to-camera matrices (OpenCV axes).
        Ks: [C, 3, 3] intrinsics.
        width: Image width.
        height: Image height.
        near_plane: Near culling depth.
        far_plane: Far culling depth.
        radius_clip: Gaussians whose pixel radius is <= this are skipped.
        eps2d: Blur added to the 2D covariance diagonal.
        sh_degree: SH degree (0-3) or None for direct colours.
        packed: Accepted for compatibility; ignored.
        tile_size: Tile size that decides which pixels evaluate a Gaussian.
        backgrounds: [C, D] background colours, or None for black.
        render_mode: "RGB", "D", "ED", "RGB+D" or "RGB+ED".
        sparse_grad: Accepted for compatibility; gradients are dense.
        absgrad: Also accumulate per-pixel absolute gradients of means2d into ``meta["means2d"].absgrad``.
        rasterize_mode: "classic" or "antialiased" (opacity times sqrt(det(cov) / det(cov + eps2d I))).
        max_pairs_per_chunk: Budget of (pixel, Gaussian) evaluations per depth slab and per compositing chunk;
            bounds memory. None picks
            2^19 on CPU and 2^23 on CUDA (peak temporaries are roughly 40 bytes per pair).
        cell_width: Pixels per row cell evaluated together (reduced to a divisor of ``tile_size``).
        **ignored: Other gsplat arguments; ``camera_model`` must be "pinhole" and ``covars`` None.

    Returns:
        render_colors [C, H, W, D'] (D' = D, 1 or D + 1 by render mode), render_alphas [C, H, W, 1] and a meta dict
        with ``means2d`` [C, N, 2] (in the autograd graph), ``radii`` [C, N] int32, ``depths`` [C, N],
        ``conics`` [C, N, 3], ``opacities`` [C, N], ``width``, ``height``, ``tile_size``, ``tile_width``,
        ``tile_height``, ``n_cameras`` and ``camera_ids`` = ``gaussian_ids`` = None.
    """
    N = means.shape[0]
    C = viewmats.shape[0]
    assert means.shape == (N, 3), means.shape
    assert quats.shape == (N, 4), quats.shape
    assert scales.shape == (N, 3), scales.shape
    assert opacities.shape == (N,), opacities.shape
    assert viewmats.shape == (C, 4, 4), viewmats.shape
    assert Ks.shape == (C, 3, 3), Ks.shape
    assert render_mode in RENDER_MODES, render_mode
    assert rasterize_mode in ("classic", "antialiased"), rasterize_mode
    camera_model = ignored.pop("camera_model", "pinhole")
    if camera_model != "pinhole":
        raise NotImplementedError(f"rasterization_torch supports the pinhole camera only, not {camera_model!r}")
    if ignored.pop("covars", None) is not None:
        raise NotImplementedError("rasterization_torch takes quats and scales, not precomputed covars")
    if ignored.pop("distributed", False):
        raise NotImplementedError("rasterization_torch does not support distributed mode")
    if sh_degree is None:
        assert (colors.dim() == 2 and colors.shape[0] == N) or (
            colors.dim() == 3 and colors.shape[:2] == (C, N)
        ), colors.shape
    else:
        assert (colors.dim() == 3 and colors.shape[0] == N and colors.shape[2] == 3) or (
            colors.dim() == 4 and colors.shape[:2] == (C, N) and colors.shape[3] == 3
        ), colors.shape
        assert (sh_degree + 1) ** 2 <= colors.shape[-2], colors.shape
    cell = math.gcd(int(cell_width), int(tile_size))

    proj = project_gaussians(
        means,
        quats,
        scales,
        viewmats,
        Ks,
        width,
        height,
        eps2d=eps2d,
        near_plane=near_plane,
        far_plane=far_plane,
        radius_clip=radius_clip,
        calc_compensations=rasterize_mode == "antialiased",
    )
    opac = opacities[None, :].expand(C, N)  # [C, N]
    if proj.compensations is not None:
        opac = opac * proj.compensations

    # Colours per camera and Gaussian, [C, N, D].
    if sh_degree is None:
        cols = colors if colors.dim() == 3 else colors[None].expand(C, -1, -1)
    else:
        # Only Gaussians that survived culling are ever composited: evaluate their SH alone.
        flat = torch.nonzero(proj.radii.reshape(-1) > 0).squeeze(1)  # [nnz] index into C * N
        cam_ids, gs_ids = flat // N, flat % N
        dirs = means.index_select(0, gs_ids) - camera_centres(viewmats).index_select(0, cam_ids)  # [nnz, 3]
        if colors.dim() == 3:
            coeffs = colors.index_select(0, gs_ids)  # [nnz, K, 3]
        else:
            coeffs = colors.reshape(C * N, *colors.shape[2:]).index_select(0, flat)
        rgb = torch.clamp_min(spherical_harmonics(sh_degree, dirs, coeffs) + 0.5, 0.0)  # [nnz, 3]
        cols = rgb.new_zeros(C * N, 3).index_copy(0, flat, rgb).reshape(C, N, 3)
    if backgrounds is not None:
        assert backgrounds.dim() == 2 and backgrounds.shape[0] == C, backgrounds.shape
    if render_mode in ("RGB+D", "RGB+ED"):
        cols = torch.cat([cols, proj.depths[..., None]], dim=-1)
        if backgrounds is not None:
            backgrounds = torch.cat([backgrounds, backgrounds.new_zeros(C, 1)], dim=-1)
    elif render_mode in ("D", "ED"):
        cols = proj.depths[..., None]
        if backgrounds is not None:
            backgrounds = backgrounds.new_zeros(C, 1)
    D = cols.shape[-1]
    if backgrounds is not None:
        assert backgrounds.shape == (C, D), (backgrounds.shape, D)

    means2d = proj.means2d
    if max_pairs_per_chunk is None:
        max_pairs_per_chunk = DEFAULT_MAX_PAIRS_CUDA if means.is_cuda else DEFAULT_MAX_PAIRS_CPU
    assert max_pairs_per_chunk > 0, max_pairs_per_chunk
    cfg = RasterConfig(width, height, tile_size, cell, max_pairs_per_chunk)
    if absgrad:
        cfg.absgrad = torch.zeros(C, N, 2, dtype=means2d.dtype, device=means2d.device)
        means2d.absgrad = cfg.absgrad
    render_colors, render_alphas = rasterize_to_pixels(
        means2d, proj.conics, opac, cols, proj.radii, proj.depths, cfg
    )  # [C, H, W, D], [C, H, W, 1]
    if backgrounds is not None:
        render_colors = render_colors + (1.0 - render_alphas) * backgrounds[:, None, None, :]
    if render_mode in ("ED", "RGB+ED"):
        render_colors = torch.cat(
            [render_colors[..., :-1], render_colors[..., -1:] / render_alphas.clamp(min=1e-10)], dim=-1
        )

    meta = {
        "camera_ids": None,
        "gaussian_ids": None,
        "radii": proj.radii,
        "means2d": means2d,
        "depths": proj.depths,
        "conics": proj.conics,
        "opacities": opac,
        "tile_width": math.ceil(width / float(tile_size)),
        "tile_height": math.ceil(height / float(tile_size)),
        "width": width,
        "height": height,
        "tile_size": tile_size,
        "n_cameras": C,
        "n_slabs": cfg.n_slabs,
        "n_evaluated_pairs": cfg.n_evaluated * cell,
        "n_contributing_entries": cfg.n_entries,
        "cell_width": cell,
    }
    return render_colors, render_alphas, meta
