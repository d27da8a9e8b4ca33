"""Full-scene renders only where the occlusion test reads them: each interpolated view's window around its object
(:mod:`nvsmask3d.nvs.views`, ``ViewsConfig.window_renders``)."""

from __future__ import annotations

from typing import Dict

import torch
from jaxtyping import Float, Int
from torch import Tensor

from nvsmask3d.nvs.prompts import view_maps

#: Windows start on gsplat's 16-pixel tile grid where they can, so their pixels see the tiles of the full frame.
WINDOW_ALIGN = 16


def object_windows(object_alpha: Float[Tensor, "v h w 1"], threshold: float, align: int = WINDOW_ALIGN
                   ) -> Int[Tensor, "v 4"]:
    """(x0, y0, x1, y1) pixel windows (half-open, inside the image) holding every pixel whose object alpha is above
    ``threshold``, grown outwards to multiples of ``align``; (0, 0, 0, 0) where a view has no such pixel. On CPU."""
    a = view_maps(object_alpha, "object_alpha")
    V, H, W = a.shape
    inside = a > threshold
    cols = inside.any(dim=1).to(torch.uint8)  # [v, W]
    rows = inside.any(dim=2).to(torch.uint8)  # [v, H]
    has = inside.flatten(1).any(dim=1)
    # argmax returns the first maximum: the first and (on the flipped axis) the last covered column / row
    x_first, x_last = cols.argmax(dim=1), W - 1 - cols.flip(1).argmax(dim=1)
    y_first, y_last = rows.argmax(dim=1), H - 1 - rows.flip(1).argmax(dim=1)
    x0 = torch.div(x_first, align, rounding_mode="floor") * align
    y0 = torch.div(y_first, align, rounding_mode="floor") * align
    x1 = torch.clamp(torch.div(x_last + align, align, rounding_mode="floor") * align, max=W)
    y1 = torch.clamp(torch.div(y_last + align, align, rounding_mode="floor") * align, max=H)
    windows = torch.stack([x0, y0, x1, y1], dim=1)
    return torch.where(has[:, None], windows, torch.zeros_like(windows)).cpu()


def render_scene_windows(
    render,  # a RenderFn (nvsmask3d.nvs.views)
    c2w: Float[Tensor, "v 3 4"], K: Float[Tensor, "v 3 3"], W: int, H: int, windows: Int[Tensor, "v 4"], chunk: int,
) -> Dict[str, Tensor]:
    """Full-scene depth and alpha [v, H, W, 1] rendered only inside each view's window (0 elsewhere).

    Views are rendered ``chunk`` at a time at the chunk's largest window size (largest windows first, so a chunk's
    windows are alike); a window is a camera whose principal point is moved by the window's corner, shifted left /
    up where the chunk's size would run past the image."""
    V = c2w.shape[0]
    ww, hh = windows[:, 2] - windows[:, 0], windows[:, 3] - windows[:, 1]
    live = torch.nonzero((ww > 0) & (hh > 0)).flatten()
    order = live[torch.argsort(ww[live] * hh[live], descending=True, stable=True)]
    out: Dict[str, Tensor] = {}
    for i in range(0, order.numel(), chunk):
        idx = order[i : i + chunk]
        w, h = int(ww[idx].max()), int(hh[idx].max())
        x0 = torch.clamp(windows[idx, 0], max=W - w)
        y0 = torch.clamp(windows[idx, 1], max=H - h)
        dev_idx = idx.to(c2w.device)
        Kw = K[dev_idx].clone()
        Kw[:, 0, 2] -= x0.to(Kw)
        Kw[:, 1, 2] -= y0.to(Kw)
        part = render(c2w[dev_idx], Kw, w, h, None, depth_only=True)
        if not out:
            out = {k: part[k].new_zeros((V, H, W, 1)) for k in ("depth", "alpha")}
        for j, (v, xs, ys) in enumerate(zip(idx.tolist(), x0.tolist(), y0.tolist())):
            for k in out:
                out[k][v, ys : ys + h, xs : xs + w] = part[k][j]
    if not out:  # no view shows its object: nothing to render
        out = {k: torch.zeros((V, H, W, 1), device=c2w.device) for k in ("depth", "alpha")}
    return out
