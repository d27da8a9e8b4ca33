"""Pixel footprints of projected Gaussians: which pixels each one can reach, and how the depth order is cut.

The image is cut into *cells*: ``S`` consecutive pixels of one row (``S`` divides the tile size, so a cell never
straddles a tile). For each Gaussian the compositor (:mod:`nvsmask3d.render.composite`) enumerates only the cells
that can hold a pixel with alpha >= 1/255, i.e. the rows and columns of the ellipse
{d^T conic d <= 2 ln(255 o)}, clipped to the union of the tiles its radius touches (gsplat's tile rule: every pixel
of a touched tile evaluates the Gaussian) and to the image. :func:`plan_camera` selects a camera's visible
Gaussians, ranks them by depth and bounds those rows and columns; :func:`plan_slab` cuts the depth ranks into
slabs whose (upper-bounded) pixel evaluations fit a budget. Pixel centres are at (j + 0.5, i + 0.5)
(docs/method.md#conventions), as in gsplat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.999  # gsplat 1.4.0 clamps alpha to 0.999 in both its forward and backward kernels
T_MIN = 1e-4  # a pixel stops before the Gaussian that would bring its transmittance to <= 1e-4
LOG_T_MIN = math.log(T_MIN)
# Margins (pixels, and relative on the ellipse level) that make the enumerated pixel set a safe superset of the
# pixels whose float alpha passes the threshold; the exact test is applied per pixel afterwards.
PIX_MARGIN = 0.01
LEVEL_MARGIN = 1e-4


@dataclass
class CameraSplats:
    """Visible Gaussians of one camera in depth order, with their pixel footprints (all detached)."""

    gid: Tensor  # [G] int64 Gaussian index into the camera's [N] arrays, ascending depth (stable)
    mx: Tensor  # [G] float64 centre x
    my: Tensor  # [G] float64 centre y
    ca: Tensor  # [G] float64 conic xx
    cb: Tensor  # [G] float64 conic xy
    cc: Tensor  # [G] float64 conic yy
    level: Tensor  # [G] float64 ellipse level 2 ln(255 o) (with margin)
    row_lo: Tensor  # [G] int64 first row that can get alpha >= 1/255 (inclusive, clipped)
    row_hi: Tensor  # [G] int64 last such row (inclusive, clipped); row_hi < row_lo when empty
    col_lo: Tensor  # [G] int64 first column of the touched tiles (inclusive, clipped to the image)
    col_hi: Tensor  # [G] int64 last column of the touched tiles (inclusive)
    cells_per_row: Tensor  # [G] int64 upper bound of cells per row (from the ellipse's bounding box)


def plan_camera(
    means2d: Tensor,  # [N, 2]
    conics: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    radii: Tensor,  # [N]
    depths: Tensor,  # [N]
    width: int,
    height: int,
    tile_size: int,
    cell: int,
) -> CameraSplats:
    """Select one camera's visible Gaussians, sort them by depth and bound their pixel footprints.

    Args:
        means2d: [N, 2] projected centres.
        conics: [N, 3] inverse 2D covariances (xx, xy, yy).
        opacities: [N] opacities used for compositing.
        radii: [N] gsplat radii; 0 means culled.
        depths: [N] camera z, the compositing order.
        width: Image width.
        height: Image height.
        tile_size: gsplat's tile size, which decides the tile rule.
        cell: Cell width S in pixels (divides tile_size).

    Returns:
        A :class:`CameraSplats` (on the inputs' device).
    """
    N = means2d.shape[0]
    assert means2d.shape == (N, 2) and conics.shape == (N, 3), (means2d.shape, conics.shape)
    assert opacities.shape == (N,) and radii.shape == (N,) and depths.shape == (N,)
    assert tile_size % cell == 0, (tile_size, cell)
    with torch.no_grad():
        # Opacity below 1/255 can never reach the alpha threshold.
        keep = (radii > 0) & (opacities >= ALPHA_MIN)
        idx = torch.nonzero(keep).squeeze(1)
        order = torch.argsort(depths.index_select(0, idx), stable=True)
        gid = idx.index_select(0, order)

        m2d = means2d.index_select(0, gid)
        rad = radii.index_select(0, gid).to(means2d.dtype)
        # Tile rectangle exactly as gsplat's isect_tiles computes it (in the input dtype).
        tile_w = math.ceil(width / tile_size)
        tile_h = math.ceil(height / tile_size)
        tr = rad / tile_size
        tx = m2d[:, 0] / tile_size
        ty = m2d[:, 1] / tile_size
        tx0 = torch.floor(tx - tr).clamp(0, tile_w).long()
        tx1 = torch.ceil(tx + tr).clamp(0, tile_w).long()
        ty0 = torch.floor(ty - tr).clamp(0, tile_h).long()
        ty1 = torch.ceil(ty + tr).clamp(0, tile_h).long()
        col_lo = tx0 * tile_size
        col_hi = torch.clamp(tx1 * tile_size, max=width) - 1
        rect_row_lo = ty0 * tile_size
        rect_row_hi = torch.clamp(ty1 * tile_size, max=height) - 1

        mx = m2d[:, 0].double()
        my = m2d[:, 1].double()
        con = conics.index_select(0, gid).double()
        ca, cb, cc = con[:, 0], con[:, 1], con[:, 2]
        level = 2.0 * torch.log(255.0 * opacities.index_select(0, gid).double())
        level = level * (1.0 + LEVEL_MARGIN) + LEVEL_MARGIN
        det = ca * cc - cb * cb
        good = det > 0
        det = torch.where(good, det, torch.ones_like(det))
        # Half extents of the ellipse d^T conic d <= level are sqrt(level * cov_xx), sqrt(level * cov_yy);
        # a degenerate conic (rounding) falls back to the whole tile rectangle.
        inf = torch.full_like(det, float("inf"))
        hx = torch.where(good, torch.sqrt(level * cc / det), inf) + PIX_MARGIN
        hy = torch.where(good, torch.sqrt(level * ca / det), inf) + PIX_MARGIN
        # Pixel centres sit at integer + 0.5.
        big = float(max(width, height) + 1)
        row_lo = torch.ceil((my - hy - 0.5).clamp(-big, big)).long()
        row_hi = torch.floor((my + hy - 0.5).clamp(-big, big)).long()
        row_lo = torch.maximum(row_lo, rect_row_lo)
        row_hi = torch.minimum(row_hi, rect_row_hi)
        box_lo = torch.maximum(torch.ceil((mx - hx - 0.5).clamp(-big, big)).long(), col_lo)
        box_hi = torch.minimum(torch.floor((mx + hx - 0.5).clamp(-big, big)).long(), col_hi)
        cells_per_row = torch.where(
            box_hi >= box_lo, torch.div(box_hi, cell, rounding_mode="floor") - box_lo // cell + 1, 0
        )
        cells_per_row = torch.where(row_hi >= row_lo, cells_per_row, 0)
    return CameraSplats(gid, mx, my, ca, cb, cc, level, row_lo, row_hi, col_lo, col_hi, cells_per_row)


def plan_slab(splats: CameraSplats, cum_cost: Tensor, g0: int, budget: int) -> int:
    """End rank g1 > g0 of the next depth slab: the largest one whose pair bound stays within ``budget``.

    Args:
        splats: One camera's footprints.
        cum_cost: [G] (CPU, int64) cumulative upper bound of pixel evaluations over the ranks.
        g0: First rank of the slab.
        budget: Pixel evaluations allowed.

    Returns:
        One past the last rank of the slab (at least g0 + 1).
    """
    before = int(cum_cost[g0 - 1]) if g0 > 0 else 0
    g1 = int(torch.searchsorted(cum_cost, before + budget, right=True))
    return min(max(g1, g0 + 1), cum_cost.numel())

