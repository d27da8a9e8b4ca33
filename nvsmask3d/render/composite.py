"""Sparse front-to-back alpha compositing of projected Gaussians, in plain torch.

Layout. Pixels are grouped in *cells* of ``S`` consecutive pixels of one row, and every Gaussian covers only the
cells of its footprint (:mod:`nvsmask3d.render.footprints`). An *entry* is one (cell, Gaussian) pair; its S pixels
are evaluated densely as one row of an [E, S] tensor. Gaussians are ranked by depth first, so a stable sort of the
entries by cell id gives (cell, depth) order, and a per-pixel transmittance is a segmented cumulative sum of
log(1 - alpha) down the columns of that tensor.

Depth slabs. The depth-sorted Gaussians are processed in slabs of consecutive ranks whose (upper-bounded) pixel
evaluations fit a budget, which bounds memory. Each pixel carries its running log transmittance from slab to slab,
and cells whose pixels have all stopped are skipped in later slabs: like gsplat's early exit, the work follows the
visible depth complexity rather than the total. Only entries that contribute are kept; they are merged in
(cell, depth) order and the compositing is an autograd Function with a hand-written backward over them (processed
in chunks of whole cells), so autograd does not store a dozen [E, S] intermediates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Tuple

import torch
from torch import Tensor

from nvsmask3d.render.footprints import (
    ALPHA_MAX,
    ALPHA_MIN,
    LOG_T_MIN,
    PIX_MARGIN,
    CameraSplats,
    plan_camera,
    plan_slab,
)


def _expand(counts: Tensor) -> Tuple[Tensor, Tensor]:
    """For counts [M], the owner index and the 0-based position within the owner of each of sum(counts) items."""
    total = int(counts.sum()) if counts.numel() else 0
    owner = torch.repeat_interleave(torch.arange(counts.numel(), device=counts.device), counts)
    starts = torch.cumsum(counts, 0) - counts
    local = torch.arange(total, device=counts.device) - starts.index_select(0, owner)
    return owner, local


def _runs(cell: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
    """Runs of equal ids in a sorted [K] id vector: (run index per item [K], run starts [R], run ends [R])."""
    K = cell.numel()
    first = torch.ones(K, dtype=torch.bool, device=cell.device)
    if K > 1:
        torch.ne(cell[1:], cell[:-1], out=first[1:])
    run = torch.cumsum(first, 0) - 1
    starts = torch.nonzero(first).squeeze(1)
    ends = torch.cat([starts[1:] - 1, starts.new_full((min(K, 1),), K - 1)])
    return run, starts, ends


@dataclass
class Entries:
    """Contributing (cell, Gaussian) entries in (cell, depth) order.

    Per-pixel arrays are laid out [S, K] (pixel-in-cell major) so that scans run along contiguous memory.
    """

    rank: Tensor  # [K] int64 index into the CameraSplats arrays
    cell: Tensor  # [K] int64 cell id, row * n_cells_x + cell_x
    px0: Tensor  # [K] x of the first pixel centre of the cell (k * S + 0.5)
    py: Tensor  # [K] y of the pixel centres (row + 0.5)
    alpha: Tensor  # [S, K] alpha per pixel (input dtype)
    trans: Tensor  # [S, K] transmittance before this Gaussian where it contributes, else 0 (input dtype)

    def take(self, idx: Tensor) -> "Entries":
        """The entries at positions idx [K'] (in that order)."""
        return Entries(
            self.rank.index_select(0, idx),
            self.cell.index_select(0, idx),
            self.px0.index_select(0, idx),
            self.py.index_select(0, idx),
            self.alpha.index_select(1, idx),
            self.trans.index_select(1, idx),
        )

    def slice(self, k0: int, k1: int) -> "Entries":
        """Entries k0:k1 (per-pixel arrays made contiguous)."""
        return Entries(
            self.rank[k0:k1],
            self.cell[k0:k1],
            self.px0[k0:k1],
            self.py[k0:k1],
            self.alpha[:, k0:k1].contiguous(),
            self.trans[:, k0:k1].contiguous(),
        )

    @staticmethod
    def cat(parts: List["Entries"]) -> "Entries":
        """Concatenate, then restore (cell, depth) order with a stable sort (parts are in depth order)."""
        merged = Entries(
            torch.cat([p.rank for p in parts]),
            torch.cat([p.cell for p in parts]),
            torch.cat([p.px0 for p in parts]),
            torch.cat([p.py for p in parts]),
            torch.cat([p.alpha for p in parts], 1),
            torch.cat([p.trans for p in parts], 1),
        )
        if len(parts) == 1:
            return merged
        _, perm = torch.sort(merged.cell, stable=True)
        return merged.take(perm)


def enumerate_slab(
    splats: CameraSplats,
    means2d: Tensor,  # [N, 2]
    conics: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    g0: int,
    g1: int,
    width: int,
    cell: int,
    log_t: Tensor,  # [n_cells, S] float64, updated in place
    done: Tensor,  # [n_cells] bool, updated in place
) -> Tuple[Entries, int]:
    """Evaluate the Gaussians of depth ranks [g0, g1) at their pixels and keep the entries that contribute.

    This is the no-grad pass. Every enumerated pixel is tested with gsplat's rules (sigma >= 0,
    alpha = min(0.999, o exp(-sigma)) >= 1/255, stop before the transmittance reaches <= 1e-4). ``log_t`` holds each
    pixel's running sum of log(1 - alpha) over all passing Gaussians so far (including the one that stopped it,
    so once it is <= ln 1e-4 nothing more is taken); cells whose pixels have all stopped are marked in ``done`` and
    skipped.

    Args:
        splats: One camera's footprints.
        means2d: [N, 2] the camera's projected centres (values only are used).
        conics: [N, 3] the camera's conics.
        opacities: [N] compositing opacities.
        g0: First depth rank of the slab.
        g1: One past the last rank.
        width: Image width.
        cell: Cell width S.
        log_t: [n_cells, S] running log transmittance per pixel.
        done: [n_cells] cells whose pixels have all stopped.

    Returns:
        The contributing entries of the slab and the number of entries evaluated.
    """
    dev = means2d.device
    dtype = means2d.dtype
    S = cell
    n_cx = (width + S - 1) // S
    with torch.no_grad():
        # --- (Gaussian, row) segments -----------------------------------------------------------------------
        ranks = torch.arange(g0, g1, device=dev)
        lo = splats.row_lo[g0:g1]
        n_rows = torch.where(splats.cells_per_row[g0:g1] > 0, splats.row_hi[g0:g1] - lo + 1, 0)
        seg_owner, seg_local = _expand(n_rows)
        seg_rank = ranks.index_select(0, seg_owner)
        seg_row = lo.index_select(0, seg_owner) + seg_local
        # Columns of the row's chord of the ellipse: a dx^2 + 2 b dx dy + c dy^2 <= level, dx = mx - px.
        a = splats.ca.index_select(0, seg_rank)
        b = splats.cb.index_select(0, seg_rank)
        c = splats.cc.index_select(0, seg_rank)
        mx = splats.mx.index_select(0, seg_rank)
        dy = splats.my.index_select(0, seg_rank) - (seg_row.double() + 0.5)
        disc = dy * dy * (b * b - a * c) + a * splats.level.index_select(0, seg_rank)
        sq = torch.sqrt(disc.clamp(min=0.0))
        dx_lo = (-b * dy - sq) / a
        dx_hi = (-b * dy + sq) / a
        big = float(width + 1)
        x_lo = torch.ceil((mx - dx_hi - PIX_MARGIN - 0.5).clamp(-big, big)).long()
        x_hi = torch.floor((mx - dx_lo + PIX_MARGIN - 0.5).clamp(-big, big)).long()
        x_lo = torch.maximum(x_lo, splats.col_lo.index_select(0, seg_rank))
        x_hi = torch.minimum(x_hi, splats.col_hi.index_select(0, seg_rank))
        k_lo = torch.div(x_lo, S, rounding_mode="floor")
        k_hi = torch.div(x_hi, S, rounding_mode="floor")
        n_k = torch.where((disc >= 0) & (x_hi >= x_lo), k_hi - k_lo + 1, 0)
        del a, b, c, mx, dy, disc, sq, dx_lo, dx_hi, x_lo, x_hi, k_hi

        # --- (cell, Gaussian) entries in (cell, depth) order, minus the cells that are done -----------------
        ent_seg, ent_local = _expand(n_k)
        ent_k = k_lo.index_select(0, ent_seg) + ent_local
        ent_row = seg_row.index_select(0, ent_seg)
        ent_rank = seg_rank.index_select(0, ent_seg)
        cell_id = ent_row * n_cx + ent_k
        del ent_seg, ent_local, seg_owner, seg_local, seg_rank, seg_row, k_lo, n_k
        live = torch.nonzero(~done.index_select(0, cell_id)).squeeze(1)
        n_evaluated = live.numel()
        # Entries were generated in rank (depth) order, so a stable sort by cell keeps depth order per cell.
        cell_id, perm = torch.sort(cell_id.index_select(0, live), stable=True)
        perm = live.index_select(0, perm)
        ent_k = ent_k.index_select(0, perm)
        ent_row = ent_row.index_select(0, perm)
        ent_rank = ent_rank.index_select(0, perm)
        del perm, live

        # --- per-pixel alpha, as the CUDA kernel computes it --------------------------------------------------
        g = splats.gid.index_select(0, ent_rank)
        m2d = means2d.index_select(0, g)
        con = conics.index_select(0, g)
        o = opacities.index_select(0, g)
        px0 = (ent_k * S).to(dtype) + 0.5
        py = ent_row.to(dtype) + 0.5
        jj = torch.arange(S, device=dev, dtype=dtype)[:, None]
        dx = torch.add(px0[None, :], jj)  # [S, E] pixel centres, exact
        torch.sub(m2d[None, :, 0], dx, out=dx)  # dx = mean_x - px
        dyv = m2d[:, 1] - py  # [E]
        sigma = dx * (0.5 * con[None, :, 0])
        sigma.add_((con[:, 1] * dyv)[None, :]).mul_(dx)
        sigma.add_((0.5 * con[:, 2] * dyv * dyv)[None, :])
        del dx
        valid = sigma >= 0
        alpha = sigma.neg_().exp_().mul_(o[None, :]).clamp_(max=ALPHA_MAX)
        valid &= alpha >= ALPHA_MIN

        # --- transmittance: segmented cumsum of log(1 - alpha) along each pixel's entries --------------------
        # float64 accumulation: a float32 running sum over the whole slab would cancel catastrophically.
        # (Explicit conversions: mixed-dtype elementwise ops take a slow path on CPU.)
        log1m = torch.rsub(alpha, 1.0).log_().masked_fill_(~valid, 0.0).double()
        csum = torch.cumsum(log1m, 1)
        run, starts, ends = _runs(cell_id)
        run_cell = cell_id.index_select(0, starts)
        # Per run: subtract the running sum before the run, add the pixel's carried log transmittance.
        offset = log_t.index_select(0, run_cell).t().neg()  # [S, R]
        has_prev = starts > 0
        offset[:, has_prev] += csum[:, starts[has_prev] - 1]
        csum.sub_(offset.index_select(1, run))  # inclusive log transmittance of each pixel
        del offset
        new_log_t = csum.index_select(1, ends).t()  # [R, S]
        log_t.index_copy_(0, run_cell, new_log_t)
        done.index_copy_(0, run_cell, (new_log_t <= LOG_T_MIN).all(1))
        included = torch.gt(csum, LOG_T_MIN).logical_and_(valid)
        del valid
        # (a uint8 max is much faster than Tensor.any on CPU)
        keep = torch.nonzero(included.view(torch.uint8).amax(0)).squeeze(1)
        # Exclusive log transmittance, -inf where the pixel does not take this entry, so exp gives T or 0.
        csum.sub_(log1m).masked_fill_(~included, float("-inf"))
        del log1m, included
        trans = csum.index_select(1, keep).to(dtype).exp_()
        del csum
        entries = Entries(
            rank=ent_rank.index_select(0, keep),
            cell=cell_id.index_select(0, keep),
            px0=px0.index_select(0, keep),
            py=py.index_select(0, keep),
            alpha=alpha.index_select(1, keep),
            trans=trans,
        )
    return entries, n_evaluated


def cell_chunks(cell: Tensor, max_entries: int) -> List[Tuple[int, int]]:
    """Split sorted entries [K] into slices of whole cells with at most ``max_entries`` each (one cell may exceed).

    Args:
        cell: [K] sorted cell ids.
        max_entries: Entries per slice.

    Returns:
        Half-open (k0, k1) slices covering [0, K).
    """
    K = cell.numel()
    if max_entries >= K:
        return [(0, K)] if K else []
    _, starts, _ = _runs(cell)
    starts = starts.cpu()
    chunks = []
    k0 = 0
    while k0 < K:
        if K - k0 <= max_entries:
            k1 = K
        else:
            # the last cell start within reach ends the slice
            k1 = int(starts[int(torch.searchsorted(starts, k0 + max_entries, right=True)) - 1])
            if k1 <= k0:  # the cell starting at k0 alone is longer than max_entries: keep it whole
                j = int(torch.searchsorted(starts, k0, right=True))
                k1 = int(starts[j]) if j < starts.numel() else K
        chunks.append((k0, k1))
        k0 = k1
    return chunks


def _chunk_backward(
    ent: Entries,
    m2d: Tensor,  # [K, 2]
    con: Tensor,  # [K, 3]
    opac: Tensor,  # [K]
    colors: Tensor,  # [K, D]
    alpha_acc: Tensor,  # [n_cells, S]
    g_acc: Tensor,  # [n_cells, S, D]
    g_alpha: Tensor,  # [n_cells, S]
    want_abs: bool,
) -> Tuple[Tensor, Tensor, Tensor, Tensor, Optional[Tensor]]:
    """Gradients of accumulated colours and alpha w.r.t. the 2D parameters of entries covering whole cells.

    Per pixel, with T_i the transmittance before entry i and w_i = alpha_i T_i:
    dL/dalpha_i = T_i (c_i . dL/dC) - (sum_{j>i} w_j (c_j . dL/dC) - T_final dL/dA) / (1 - alpha_i),
    then through alpha = o exp(-sigma) (no gradient where the 0.999 clamp is active, as in gsplat) and
    sigma = 0.5 (a dx^2 + c dy^2) + b dx dy.

    Returns:
        Gradients for m2d [K, 2], con [K, 3], opac [K], colors [K, D], and the per-pixel absolute means2d
        gradient sums [K, 2] when ``want_abs``.
    """
    K, D = colors.shape
    S = ent.alpha.shape[0]
    alpha, trans, cell = ent.alpha, ent.trans, ent.cell
    w = alpha * trans  # [S, K]
    cG = torch.zeros_like(w)  # [S, K] colour . dL/dC at each entry's pixels
    g_colors = torch.empty_like(colors)
    cells, inverse = torch.unique_consecutive(cell, return_inverse=True)
    g_acc_t = g_acc.index_select(0, cells).permute(2, 1, 0).contiguous()  # [D, S, R] (pixel sized)
    for d in range(D):
        gd = g_acc_t[d].index_select(1, inverse)  # [S, K]
        cG.addcmul_(gd, colors[None, :, d])
        g_colors[:, d] = gd.mul_(w).sum(0)  # sum over the entry's pixels of w dL/dC
    del g_acc_t
    run, _, ends = _runs(cell)
    q = torch.cumsum((w * cG).double(), 1)  # [S, K]
    t_final = 1.0 - alpha_acc.index_select(0, cells).t().double()  # [S, R]
    run_term = q.index_select(1, ends).sub_(t_final.mul_(g_alpha.index_select(0, cells).t().double()))
    behind = run_term.index_select(1, run).sub_(q).to(w.dtype)  # [S, K] what lies behind, minus the T_final term
    del q, run_term, t_final
    g_a = trans * cG
    g_a.sub_(behind.div_(torch.rsub(alpha, 1.0)))
    keep_grad = (trans > 0) & (alpha < ALPHA_MAX)
    g_sigma = g_a.mul_(alpha).neg_().mul_(keep_grad)  # [S, K]
    dx = torch.add(ent.px0[None, :], torch.arange(S, device=w.device, dtype=w.dtype)[:, None])
    torch.sub(m2d[None, :, 0], dx, out=dx)
    dy = m2d[:, 1] - ent.py
    s0 = g_sigma.sum(0)
    gdx = g_sigma * dx
    s1 = gdx.sum(0)
    s2 = gdx.mul_(dx).sum(0)
    a, b, c = con[:, 0], con[:, 1], con[:, 2]
    g_m2d = torch.stack([a * s1 + b * dy * s0, b * s1 + c * dy * s0], dim=1)
    g_con = torch.stack([0.5 * s2, dy * s1, 0.5 * dy * dy * s0], dim=1)
    g_opac = -s0 / opac
    g_abs = None
    if want_abs:
        gx = (g_sigma * (a[None, :] * dx + (b * dy)[None, :])).abs_().sum(0)
        gy = (g_sigma * (b[None, :] * dx + (c * dy)[None, :])).abs_().sum(0)
        g_abs = torch.stack([gx, gy], 1)
    return g_m2d, g_con, g_opac, g_colors, g_abs


@dataclass
class RasterConfig:
    """Static settings of one rasterization call, plus statistics it fills in."""

    width: int
    height: int
    tile_size: int
    cell: int
    max_pairs: int
    absgrad: Optional[Tensor] = None  # [C, N, 2] buffer the backward pass adds absolute means2d gradients to
    n_slabs: int = 0
    n_evaluated: int = 0  # (cell, Gaussian) entries evaluated, times S = pixel evaluations
    n_entries: int = 0  # entries that contribute


def _to_cells(img: Tensor, n_cx: int, S: int) -> Tensor:
    """[H, W, D] image -> [H * n_cx, S, D] cells (zero padded on the right)."""
    H, W, D = img.shape
    if n_cx * S > W:
        img = torch.nn.functional.pad(img, (0, 0, 0, n_cx * S - W))
    return img.reshape(H * n_cx, S, D)


def _from_cells(x: Tensor, H: int, n_cx: int, S: int, width: int) -> Tensor:
    """[H * n_cx, S, D] cells -> [H, width, D]."""
    return x.reshape(H, n_cx * S, x.shape[-1])[:, :width]


# Where few entries survive the early exit, the next slab may enumerate up to this many times the budget.
_MAX_SLAB_GROWTH = 32


class _RasterizeFn(torch.autograd.Function):
    """All cameras in one autograd node: forward composites, backward walks the same contributing entries."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, radii, depths, cfg: RasterConfig):
        # means2d [C, N, 2], conics [C, N, 3], opacities [C, N], colors [C, N, D], radii [C, N], depths [C, N]
        C, N, D = colors.shape
        W, H, S = cfg.width, cfg.height, cfg.cell
        n_cx = (W + S - 1) // S
        n_cells = H * n_cx
        dev, dtype = colors.device, colors.dtype
        out = torch.zeros(C, H, W, D, dtype=dtype, device=dev)
        out_alpha = torch.zeros(C, H, W, 1, dtype=dtype, device=dev)
        ones = torch.ones(1, 1, dtype=dtype, device=dev)
        max_entries = max(1, cfg.max_pairs // S)
        saved = []
        for c in range(C):
            splats = plan_camera(means2d[c], conics[c], opacities[c], radii[c], depths[c], W, H, cfg.tile_size, S)
            n_rows = (splats.row_hi - splats.row_lo + 1).clamp(min=0)
            cum_cost = torch.cumsum(n_rows * splats.cells_per_row * S, 0).cpu()
            log_t = torch.zeros(n_cells, S, dtype=torch.float64, device=dev)
            done = torch.zeros(n_cells, dtype=torch.bool, device=dev)
            parts = []
            g0, G, budget = 0, splats.gid.numel(), cfg.max_pairs
            while g0 < G:
                g1 = plan_slab(splats, cum_cost, g0, budget)
                part, n_eval = enumerate_slab(splats, means2d[c], conics[c], opacities[c], g0, g1, W, S, log_t, done)
                parts.append(part)
                cfg.n_slabs += 1
                cfg.n_evaluated += n_eval
                # Grow the next slab where the early exit skipped most of this one.
                bound = int(cum_cost[g1 - 1]) - (int(cum_cost[g0 - 1]) if g0 > 0 else 0)
                live = max(n_eval * S, 1) / max(bound, 1)
                budget = int(cfg.max_pairs / max(live, 1.0 / _MAX_SLAB_GROWTH))
                g0 = g1
            ent = Entries.cat(parts) if parts else None
            del parts, log_t, done
            acc = torch.zeros(n_cells, S * (D + 1), dtype=dtype, device=dev)
            chunks = [] if ent is None else cell_chunks(ent.cell, max_entries)
            for k0, k1 in chunks:
                part = ent.slice(k0, k1)
                g = splats.gid.index_select(0, part.rank)
                K = g.numel()
                wt = (part.alpha * part.trans).t().contiguous()  # [K, S]
                # colours plus a channel of ones (which accumulates alpha), one row per entry: [K, S * (D + 1)]
                col = torch.cat([colors[c].index_select(0, g), ones.expand(K, 1)], 1)
                acc.index_add_(0, part.cell, (wt[:, :, None] * col[:, None, :]).view(K, S * (D + 1)))
            acc = acc.view(n_cells, S, D + 1)
            out[c] = _from_cells(acc[..., :D], H, n_cx, S, W)
            out_alpha[c] = _from_cells(acc[..., D:], H, n_cx, S, W)
            if ent is not None:
                saved.append((c, ent, splats.gid.index_select(0, ent.rank), acc[..., D].contiguous(), chunks))
                cfg.n_entries += ent.rank.numel()
        ctx.cfg = cfg
        ctx.cameras = saved
        ctx.save_for_backward(means2d, conics, opacities, colors)
        return out, out_alpha

    @staticmethod
    def backward(ctx, g_out, g_out_alpha):
        means2d, conics, opacities, colors = ctx.saved_tensors
        cfg: RasterConfig = ctx.cfg
        C, N, D = colors.shape
        S = cfg.cell
        n_cx = (cfg.width + S - 1) // S
        g_m2d = torch.zeros_like(means2d)
        g_con = torch.zeros_like(conics)
        g_opac = torch.zeros_like(opacities)
        g_col = torch.zeros(C, N, D, dtype=colors.dtype, device=colors.device)
        if g_out is None:
            g_out = torch.zeros(C, cfg.height, cfg.width, D, dtype=colors.dtype, device=colors.device)
        if g_out_alpha is None:
            g_out_alpha = torch.zeros(C, cfg.height, cfg.width, 1, dtype=colors.dtype, device=colors.device)
        for c, ent, gids, alpha_acc, chunks in ctx.cameras:
            g_cells = _to_cells(g_out[c], n_cx, S)  # [n_cells, S, D]
            ga_cells = _to_cells(g_out_alpha[c], n_cx, S)[..., 0]  # [n_cells, S]
            for k0, k1 in chunks:
                part = ent.slice(k0, k1)
                g = gids[k0:k1]
                dm, dcon, dop, dcol, dabs = _chunk_backward(
                    part,
                    means2d[c].index_select(0, g),
                    conics[c].index_select(0, g),
                    opacities[c].index_select(0, g),
                    colors[c].index_select(0, g),
                    alpha_acc,
                    g_cells,
                    ga_cells,
                    cfg.absgrad is not None,
                )
                g_m2d[c].index_add_(0, g, dm)
                g_con[c].index_add_(0, g, dcon)
                g_opac[c].index_add_(0, g, dop)
                g_col[c].index_add_(0, g, dcol)
                if dabs is not None:
                    cfg.absgrad[c].index_add_(0, g, dabs.to(cfg.absgrad.dtype))
        return g_m2d, g_con, g_opac, g_col, None, None, None


def rasterize_to_pixels(
    means2d: Tensor,  # [C, N, 2]
    conics: Tensor,  # [C, N, 3]
    opacities: Tensor,  # [C, N]
    colors: Tensor,  # [C, N, D]
    radii: Tensor,  # [C, N]
    depths: Tensor,  # [C, N]
    cfg: RasterConfig,
) -> Tuple[Tensor, Tensor]:
    """Composite projected Gaussians front to back into every camera's image (no background).

    Args:
        means2d: [C, N, 2] projected centres.
        conics: [C, N, 3] inverse 2D covariances.
        opacities: [C, N] compositing opacities.
        colors: [C, N, D] colours to composite.
        radii: [C, N] gsplat radii (0 = culled); not differentiated.
        depths: [C, N] compositing order; not differentiated (give depth as a colour channel to render it).
        cfg: Image size, tile size, cell width, pair budget and the optional absgrad buffer.

    Returns:
        colors [C, H, W, D] (accumulated, without background) and alphas [C, H, W, 1].
    """
    C, N, D = colors.shape
    assert means2d.shape == (C, N, 2) and conics.shape == (C, N, 3), (means2d.shape, conics.shape)
    assert opacities.shape == (C, N) and radii.shape == (C, N) and depths.shape == (C, N)
    return _RasterizeFn.apply(means2d, conics, opacities, colors, radii.detach(), depths.detach(), cfg)
