"""Object-centred cameras: geometric median (batched Weiszfeld), look-at, pose interpolation, projection.

Plain tensor functions: no nerfstudio import, the device follows the inputs (CPU and GPU alike). The method is
described in docs/method.md#cameras.

Conventions:
    Poses are nerfstudio camera-to-world matrices with OpenGL camera axes (x right, y up, the camera looks
    down −z), given as [..., 3, 4] or [..., 4, 4]; functions that build poses return [..., 3, 4].
    Pixel coordinates are continuous, u right and v down (docs/method.md#conventions): pixel (i, j) covers
    [j, j + 1) × [i, i + 1) and its centre is (j + 0.5, i + 0.5), as in gsplat and nerfstudio, so a projected
    point (u, v) lies in pixel (floor(v), floor(u)). A point at OpenCV camera coordinates (x, y, z) lands on
    u = fx·x/z + cx, v = fy·y/z + cy, where the OpenCV camera axes are the OpenGL ones with y and z flipped, so
    z > 0 is in front of the camera.

Look-at (docs/method.md#cameras): f = normalise(c − eye), r = normalise(f × up), u' = r × f and
R = [r | u' | −f] as columns. The paper writes r = u × f, which with these axes gives det R = −1 (a mirror);
f × up gives a proper rotation.

Degenerate look-at cases (both flagged in ``LookAt.degenerate``, both still return proper rotations,
deterministically):
    * eye at the target (‖c − eye‖ ≤ ``eps``): there is no viewing direction. The reference camera's rotation
      is returned unchanged when ``ref_rotations`` is given; otherwise the rotation whose +y is the up vector
      and whose viewing direction is the world axis least parallel to it, made orthogonal.
    * forward parallel to up (‖f × up‖ ≤ ``eps``, e.g. looking straight along the camera's own +y): up is
      replaced by sign(f·up) times the reference camera's +z axis, which is where a camera's +y ends up
      when it pitches by ±90° without rolling. Without ``ref_rotations``, the world axis least parallel to f.
"""

from __future__ import annotations

from typing import List, NamedTuple, Optional, Sequence, Tuple, Union

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.data.proposal_index import ProposalIndex

# Weiszfeld settings from the authors' code (docs/method.md#cameras).
WEISZFELD_MAX_ITERS = 1000
WEISZFELD_REL_TOL = 1e-5  # stop when the step < REL_TOL · mean(per-axis std of the instance's points)
WEISZFELD_MIN_DIST = 1e-10  # points this close to the estimate get no weight (1/d blows up)

# Rough bytes per padded (instance, point) slot of one block: the float64 block (24) and its padding mask (1),
# set-up indices (~32), per-iteration difference (24), distance/weight (8) and masks (2), plus allocator slack.
_BYTES_PER_PAIR = 200
# Drop converged instances from a block once they make up this fraction of its rows.
_COMPACT_FRACTION = 0.25


# ----------------------------------------------------------------------------------------------------------
# Geometric median
# ----------------------------------------------------------------------------------------------------------


def geometric_median(
    points: Union[Float[Tensor, "n 3"], Float[Tensor, "m p 3"], Sequence[Float[Tensor, "_ 3"]]],
    mask: Optional[Union[Bool[Tensor, "m n"], Bool[Tensor, "m p"], ProposalIndex]] = None,
    *,
    max_iters: int = WEISZFELD_MAX_ITERS,
    rel_tol: float = WEISZFELD_REL_TOL,
    max_chunk_bytes: Optional[int] = 2**30,
) -> Float[Tensor, "m 3"]:
    """Geometric medians of M point sets at once, by Weiszfeld's algorithm.

    Every instance starts at its mean and takes the step x ← Σ wᵢ pᵢ / Σ wᵢ with wᵢ = 1/‖pᵢ − x‖, points
    closer than 1e-10 excluded; an instance stops (is frozen) once its step is below ``rel_tol`` times the
    mean of its per-axis (population) standard deviations, or after ``max_iters`` iterations. Instances
    iterate together in padded blocks of similar size (no Python loop over instances or points); converged
    instances are frozen and dropped from their block. Computed in float64, returned in the points' dtype.

    Input forms:
        * ``points`` [N, 3] and ``mask`` [M, N] bool: M instances as masks over one point cloud, or ``mask`` their
          index lists (:class:`~nvsmask3d.data.proposal_index.ProposalIndex`, production).
        * ``points`` [N, 3] and no mask: one instance made of all points (returns [1, 3]).
        * ``points`` [M, P, 3] and ``mask`` [M, P] bool (or None: all valid): a padded batch.
        * ``points`` a sequence of M tensors [Nᵢ, 3].

    Args:
        points: the point coordinates (see the input forms).
        mask: which points belong to which instance (see the input forms).
        max_iters: iteration cap.
        rel_tol: relative step tolerance.
        max_chunk_bytes: memory budget for one block of instances, at about 200 bytes per padded
            (instance, point) pair; an instance larger than the budget gets a block of its own. None: no
            limit. Besides the blocks, the mask's (instance, point) index pairs (16 bytes per pair) and a
            float64 copy of the cloud (24 bytes per point) are held throughout.

    Returns:
        [M, 3] geometric medians, in the points' dtype (float32 for non-float input) and device.

    Raises:
        ValueError: an instance has no points; the message names the instance index(es). Callers that
            expect empty masks should drop them first.
    """
    assert max_iters >= 0, max_iters
    groups = _PointGroups(points, mask)
    counts = groups.counts
    empty = torch.nonzero(counts == 0).flatten().tolist()
    if empty:
        raise ValueError(
            f"geometric_median: instance {empty[0]} has an empty mask (no points)"
            + (f"; all empty instances: {empty}" if len(empty) > 1 else "")
            + ". Drop empty instances before calling."
        )
    max_pairs = None if max_chunk_bytes is None else max(1, max_chunk_bytes // _BYTES_PER_PAIR)
    out = torch.empty((groups.num_instances, 3), dtype=torch.float64, device=groups.device)
    for idx in _size_buckets(counts, max_pairs=max_pairs):
        pts, pad = groups.padded_block(idx)
        out[idx] = _weiszfeld_padded(pts, pad, counts[idx], max_iters=max_iters, rel_tol=rel_tol)
    return out.to(groups.out_dtype)


class _PointGroups:
    """The input forms of :func:`geometric_median` as per-instance counts plus padded float64 blocks."""

    def __init__(self, points, mask):
        if isinstance(points, (list, tuple)):
            assert mask is None, "a sequence of point sets takes no mask"
            assert len(points) > 0, "no point sets given"
            for i, p in enumerate(points):
                assert isinstance(p, Tensor) and p.ndim == 2 and p.shape[1] == 3, (i, getattr(p, "shape", None))
            self.device = points[0].device
            dtype = points[0].dtype
            self.sets = list(points)
            self.counts = torch.tensor([p.shape[0] for p in points], dtype=torch.long, device=self.device)
        else:
            assert isinstance(points, Tensor), type(points)
            assert points.shape[-1] == 3 and points.ndim in (2, 3), tuple(points.shape)
            self.device = points.device
            dtype = points.dtype
            if isinstance(mask, ProposalIndex):  # index lists over the cloud: the pairs as they are
                assert points.ndim == 2 and mask.num_points == points.shape[0], (mask.num_points, tuple(points.shape))
                assert mask.device == points.device, (mask.device, points.device)
                self.sets = None
                self.counts = mask.sizes
                self.starts = mask.indptr[:-1]
                self.source = mask.indices
                self.points = torch.cat([points.to(torch.float64), points.new_zeros((1, 3), dtype=torch.float64)])
                self.num_instances = int(self.counts.shape[0])
                self.out_dtype = dtype if dtype.is_floating_point else torch.float32
                return
            if points.ndim == 2 and mask is None:
                mask = torch.ones((1, points.shape[0]), dtype=torch.bool, device=points.device)
            elif points.ndim == 3 and mask is None:
                mask = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
            if points.ndim == 3:  # padded [M, P, 3] with mask [M, P]
                assert mask.shape == points.shape[:2], (tuple(mask.shape), tuple(points.shape))
            else:  # shared cloud [N, 3] with masks [M, N]
                assert mask.ndim == 2 and mask.shape[1] == points.shape[0], (tuple(mask.shape), tuple(points.shape))
            assert mask.dtype == torch.bool, mask.dtype
            assert mask.device == points.device, (mask.device, points.device)
            self.sets = None
            # One nonzero gives both the pairs and the counts (a bool row sum costs more than the nonzero).
            inst, col = torch.nonzero(mask, as_tuple=True)  # row-major: sorted by instance
            self.counts = torch.bincount(inst, minlength=mask.shape[0])
            self.starts = torch.cumsum(self.counts, 0) - self.counts
            if points.ndim == 3:  # index the flattened [M·P, 3] batch
                col = inst * points.shape[1] + col
                points = points.reshape(-1, 3)
            self.source = col  # [T] row of ``self.points`` of each pair
            # float64 cloud plus a zero sentinel row that padding slots gather from.
            self.points = torch.cat([points.to(torch.float64), points.new_zeros((1, 3), dtype=torch.float64)])
        self.num_instances = int(self.counts.shape[0])
        self.out_dtype = dtype if dtype.is_floating_point else torch.float32

    def padded_block(self, idx: Int[Tensor, " b"]) -> Tuple[Float[Tensor, "b p 3"], Bool[Tensor, "b p"]]:
        """Points of instances ``idx`` as a zero-padded float64 block and its padding mask."""
        cnt = self.counts[idx]
        b, width, total = int(idx.shape[0]), int(cnt.max()), int(cnt.sum())
        row_start = torch.cumsum(cnt, 0) - cnt
        # Position of every pair inside its instance, and its slot in the flattened block.
        col = torch.arange(total, device=self.device) - torch.repeat_interleave(row_start, cnt, output_size=total)
        slot = torch.repeat_interleave(torch.arange(b, device=self.device) * width, cnt, output_size=total) + col
        pad = torch.ones(b * width, dtype=torch.bool, device=self.device).index_fill_(0, slot, False)
        if self.sets is not None:
            coords = torch.cat([self.sets[i].to(torch.float64) for i in idx.tolist()])
            pts = torch.zeros((b * width, 3), dtype=torch.float64, device=self.device).index_copy_(0, slot, coords)
        else:
            # One gather straight into the padded layout; padding slots read the zero sentinel row.
            src = torch.repeat_interleave(self.starts[idx], cnt, output_size=total) + col
            rows = torch.full((b * width,), self.points.shape[0] - 1, dtype=torch.long, device=self.device)
            rows.index_copy_(0, slot, torch.index_select(self.source, 0, src))
            pts = torch.index_select(self.points, 0, rows)
        return pts.view(b, width, 3), pad.view(b, width)


def _size_buckets(
    counts: Int[Tensor, " m"],
    *,
    max_pairs: Optional[int] = None,
    ratio: float = 0.8,
    min_pairs: int = 1 << 16,
) -> List[Int[Tensor, " b"]]:
    """Instance indices grouped into blocks of similar size, largest first.

    A block's smallest count is ≥ ``ratio`` times its largest (≤ 25 % padding), except that blocks keep
    growing while they hold fewer than ``min_pairs`` padded pairs (there the per-block overhead outweighs the
    padding); a block never exceeds ``max_pairs`` padded pairs unless a single instance does.
    """
    order = torch.argsort(counts, descending=True, stable=True)
    cs = counts[order].tolist()
    blocks, start = [], 0
    for i in range(1, len(cs) + 1):  # host ints, once per call: set-up, not the iteration
        if i == len(cs):
            blocks.append(order[start:i])
            break
        rows, width = i - start, cs[start]
        too_mixed = cs[i] < ratio * width and rows * width >= min_pairs
        too_big = max_pairs is not None and (rows + 1) * width > max_pairs
        if too_mixed or too_big:
            blocks.append(order[start:i])
            start = i
    return blocks


def _weiszfeld_padded(
    pts: Float[Tensor, "b p 3"],
    pad: Bool[Tensor, "b p"],
    cnt: Int[Tensor, " b"],
    *,
    max_iters: int,
    rel_tol: float,
) -> Float[Tensor, "b 3"]:
    """Weiszfeld for a padded block (padding: zero coordinates, ``pad`` True, never weighted)."""
    n = cnt.to(pts.dtype)[:, None]
    mean = pts.sum(dim=1) / n  # padding coordinates are zero
    var = (pts - mean[:, None]).square_().masked_fill_(pad[..., None], 0.0).sum(dim=1) / n
    tol = rel_tol * var.sqrt().mean(dim=1)  # [b]

    x_out = mean.clone()
    ids = torch.arange(pts.shape[0], device=pts.device)  # rows still iterating
    x = mean
    done = torch.zeros(pts.shape[0], dtype=torch.bool, device=pts.device)
    for _ in range(max_iters):
        d = torch.linalg.vector_norm(pts - x[:, None], dim=-1)  # [b, p]
        skip = (d <= WEISZFELD_MIN_DIST) | pad
        w = d.reciprocal_().masked_fill_(skip, 0.0)
        num = torch.bmm(w[:, None], pts)[:, 0]  # [b, 3] Σ w p
        den = w.sum(dim=1, keepdim=True)  # [b, 1] Σ w
        # Σw = 0: every point sits on the estimate, which is then the median itself.
        has_w = den[:, 0] > 0
        x_new = torch.where(has_w[:, None], num / torch.where(has_w[:, None], den, 1.0), x)
        step = torch.linalg.vector_norm(x_new - x, dim=1)
        x = torch.where(done[:, None], x, x_new)  # converged rows stay frozen
        done = done | (step < tol[ids]) | ~has_w
        n_done = int(done.sum())
        if n_done == done.shape[0]:
            break
        # Drop converged rows once they are a sizeable share of the block (rows are sorted by size, so the
        # first remaining row is the widest: trim the padding with it).
        if n_done > _COMPACT_FRACTION * done.shape[0]:
            x_out[ids[done]] = x[done]
            keep = torch.nonzero(~done).flatten()
            width = int(cnt[ids[keep]].max())
            pts, pad = pts[keep, :width], pad[keep, :width]
            ids, x, done = ids[keep], x[keep], done[keep]
    x_out[ids] = x
    return x_out


# ----------------------------------------------------------------------------------------------------------
# Look-at and aiming
# ----------------------------------------------------------------------------------------------------------


class LookAt(NamedTuple):
    """Result of :func:`look_at`."""

    rotations: Float[Tensor, "b 3 3"]
    """Camera-to-world rotations [r | u' | −f] (OpenGL axes), det +1."""
    degenerate: Bool[Tensor, " b"]
    """Rows where the eye was at the target or the forward direction was parallel to up."""


def look_at(
    eyes: Float[Tensor, "b 3"],
    targets: Float[Tensor, "b 3"],
    ups: Float[Tensor, "b 3"],
    ref_rotations: Optional[Float[Tensor, "b 3 3"]] = None,
    *,
    eps: float = 1e-8,
) -> LookAt:
    """OpenGL camera-to-world rotations that look from ``eyes`` at ``targets`` with no roll about ``ups``.

    f = normalise(target − eye), r = normalise(f × up), u' = r × f, R = [r | u' | −f] (columns), so the
    camera's −z points at the target and its +y lies in the plane of f and up, on up's side. Computed in
    float64, returned in the eyes' dtype. The degenerate cases (see the module docstring) use
    ``ref_rotations`` (the cameras being aimed, typically) when given.

    Args:
        eyes: [B, 3] camera centres.
        targets: [B, 3] points to look at.
        ups: [B, 3] up directions (need not be unit length; typically the reference cameras' +y axes).
        ref_rotations: [B, 3, 3] optional reference camera-to-world rotations for the degenerate cases.
        eps: distance (scene units) below which the eye counts as at the target, and ‖f × up‖/‖up‖ below
            which the forward direction counts as parallel to up.

    Returns:
        ``LookAt(rotations [B, 3, 3], degenerate [B] bool)``.
    """
    assert eyes.ndim == 2 and eyes.shape[1] == 3, tuple(eyes.shape)
    assert targets.shape == eyes.shape, (tuple(targets.shape), tuple(eyes.shape))
    assert ups.shape == eyes.shape, (tuple(ups.shape), tuple(eyes.shape))
    if ref_rotations is not None:
        assert ref_rotations.shape == (eyes.shape[0], 3, 3), tuple(ref_rotations.shape)
    out_dtype = eyes.dtype if eyes.dtype.is_floating_point else torch.float32
    f64 = torch.float64
    eyes, targets, ups = eyes.to(f64), targets.to(f64), ups.to(f64)
    ref = ref_rotations.to(f64) if ref_rotations is not None else None

    up = _normalise(ups)
    fwd = targets - eyes
    dist = fwd.norm(dim=1)
    at_target = dist <= eps
    f = fwd / torch.where(at_target, 1.0, dist)[:, None]
    # Eye at the target: without a reference, look along the world axis least parallel to up.
    if bool(at_target.any()):
        f = torch.where(at_target[:, None], _least_parallel_perpendicular(up), f)

    side = torch.cross(f, up, dim=1)
    parallel = (side.norm(dim=1) <= eps) & ~at_target
    if bool(parallel.any()):
        if ref is not None:
            # A camera pitching ±90° about its x axis without rolling ends with +y = ±(old +z).
            sign = torch.where((f * up).sum(dim=1) >= 0, 1.0, -1.0).to(f64)
            fallback = sign[:, None] * ref[:, :, 2]
            # The reference +z could itself be parallel to f (up not the reference +y): then any perpendicular.
            bad = torch.cross(f, fallback, dim=1).norm(dim=1) <= eps
            fallback = torch.where(bad[:, None], _least_parallel_perpendicular(f), fallback)
        else:
            fallback = _least_parallel_perpendicular(f)
        side = torch.where(parallel[:, None], torch.cross(f, fallback, dim=1), side)
    r = _normalise(side)
    u = torch.cross(r, f, dim=1)  # unit: r ⟂ f, both unit
    R = torch.stack([r, u, -f], dim=2)
    if ref is not None:
        R = torch.where(at_target[:, None, None], ref, R)
    return LookAt(R.to(out_dtype), at_target | parallel)


def aim_cameras(
    c2w: Union[Float[Tensor, "b 3 4"], Float[Tensor, "b 4 4"]],
    targets: Float[Tensor, "b 3"],
) -> Float[Tensor, "b 3 4"]:
    """Turn each camera to face its target, keeping its position and its own +y axis as up (no roll).

    Degenerate rows (camera at its target; target straight along the camera's ±y) are handled as in
    :func:`look_at` with the camera's own rotation as reference. Inputs are not modified.

    Args:
        c2w: [B, 3, 4] or [B, 4, 4] camera-to-world poses (OpenGL axes).
        targets: [B, 3] world points to face.

    Returns:
        [B, 3, 4] new camera-to-world poses in c2w's dtype.
    """
    assert c2w.ndim == 3 and c2w.shape[1:] in ((3, 4), (4, 4)), tuple(c2w.shape)
    assert targets.shape == (c2w.shape[0], 3), tuple(targets.shape)
    rot, eye = c2w[:, :3, :3], c2w[:, :3, 3]
    R = look_at(eye, targets.to(c2w.dtype), rot[:, :, 1], ref_rotations=rot).rotations
    return torch.cat([R, eye[:, :, None]], dim=2)


# ----------------------------------------------------------------------------------------------------------
# Interpolation
# ----------------------------------------------------------------------------------------------------------


class InterpolatedPoses(NamedTuple):
    """Result of :func:`interpolate_poses_batched`; P = Σ over instances of N_interp·(valid refs − 1)."""

    poses: Float[Tensor, "p 3 4"]
    """Camera-to-world poses, instance-major, then segment, then n."""
    instance: Int[Tensor, " p"]
    """Instance of each pose."""
    segment: Int[Tensor, " p"]
    """Segment among the instance's valid references: i means between its i-th and (i+1)-th valid one."""
    ref_index: Int[Tensor, " p"]
    """Column in ``ref_c2w`` of the segment's start pose a (take its intrinsics from there)."""
    t: Float[Tensor, " p"]
    """Interpolation factor n/(N_interp + 1)."""
    degenerate: Bool[Tensor, " p"]
    """Look-at was degenerate (eye at the target, or forward ∥ up_a); see :func:`look_at`."""


def interpolate_poses(
    ref_c2w: Union[Float[Tensor, "k 3 4"], Float[Tensor, "k 4 4"]],
    target: Float[Tensor, "3"],
    n_interp: int,
) -> Tuple[Float[Tensor, "l 3 4"], Int[Tensor, " l"], Float[Tensor, " l"]]:
    """Object-centred poses between consecutive reference poses (the paper's camera interpolation).

    Between each consecutive pair (a, b): eye_n = (1 − t_n)·eye_a + t_n·eye_b with t_n = n/(N_interp + 1),
    n = 1..N_interp (endpoints excluded), rotation = look_at(eye_n, target, up_a) where up_a is the +y axis of
    the original reference pose a (never a re-aimed one, so every segment has a stable roll of its own).
    Degenerate look-ats fall back to pose a's rotation / axes (see :func:`look_at`).

    Args:
        ref_c2w: [k, 3, 4] or [k, 4, 4] reference camera-to-world poses, already in time order.
        target: [3] the object centre.
        n_interp: N_interp ≥ 0, poses per segment.

    Returns:
        poses [λ, 3, 4], segment [λ] (long: the index of pose a in ``ref_c2w``), t [λ] (ref_c2w's dtype),
        with λ = N_interp·(k − 1), segment-major; empty when k ≤ 1 or N_interp = 0.
    """
    assert ref_c2w.ndim == 3 and ref_c2w.shape[1:] in ((3, 4), (4, 4)), tuple(ref_c2w.shape)
    assert target.shape == (3,), tuple(target.shape)
    valid = torch.ones(ref_c2w.shape[0], dtype=torch.bool, device=ref_c2w.device)
    res = interpolate_poses_batched(ref_c2w[None], valid[None], target[None], n_interp)
    return res.poses, res.segment, res.t


def interpolate_poses_batched(
    ref_c2w: Union[Float[Tensor, "m k 3 4"], Float[Tensor, "m k 4 4"]],
    valid: Bool[Tensor, "m k"],
    targets: Float[Tensor, "m 3"],
    n_interp: int,
) -> InterpolatedPoses:
    """:func:`interpolate_poses` for M instances at once (the production entry point).

    Each instance interpolates only between consecutive *valid* references (zero-score views are never
    endpoints), in column order; instances with fewer than two valid references get no poses.

    Args:
        ref_c2w: [M, k, 3, 4] or [M, k, 4, 4] reference poses per instance, columns in time order.
        valid: [M, k] which references are real.
        targets: [M, 3] object centres.
        n_interp: N_interp ≥ 0, poses per segment.

    Returns:
        :class:`InterpolatedPoses` with flat tensors of length P = Σ_m N_interp·max(valid_m − 1, 0).
    """
    assert ref_c2w.ndim == 4 and ref_c2w.shape[2:] in ((3, 4), (4, 4)), tuple(ref_c2w.shape)
    m, k = ref_c2w.shape[:2]
    assert valid.shape == (m, k) and valid.dtype == torch.bool, (tuple(valid.shape), valid.dtype)
    assert targets.shape == (m, 3), tuple(targets.shape)
    assert int(n_interp) == n_interp and n_interp >= 0, n_interp
    n_interp = int(n_interp)
    device, dtype = ref_c2w.device, ref_c2w.dtype
    f64 = torch.float64

    # Valid references first, in column order (stable sort), then pairs (i, i+1) below the valid count.
    order = torch.sort((~valid).to(torch.int8), dim=1, stable=True).indices  # [m, k]
    n_valid = valid.sum(dim=1)  # [m]
    i = torch.arange(max(k - 1, 0), device=device)
    pair = i[None, :] < (n_valid[:, None] - 1)  # [m, k-1]
    inst, seg = torch.nonzero(pair, as_tuple=True)  # instance-major, then segment
    col_a = order[inst, seg]
    col_b = order[inst, seg + 1]
    pose_a = ref_c2w[inst, col_a, :3, :4].to(f64)  # [s, 3, 4]
    pose_b = ref_c2w[inst, col_b, :3, :4].to(f64)

    t = torch.arange(1, n_interp + 1, device=device, dtype=f64) / (n_interp + 1)  # [n]
    s = inst.shape[0]
    eye_a, eye_b = pose_a[:, :, 3], pose_b[:, :, 3]
    eyes = (1.0 - t)[None, :, None] * eye_a[:, None] + t[None, :, None] * eye_b[:, None]  # [s, n, 3]
    rot_a = pose_a[:, :, :3][:, None].expand(s, n_interp, 3, 3).reshape(-1, 3, 3)
    eyes = eyes.reshape(-1, 3)
    tgt = targets.to(f64)[inst][:, None].expand(s, n_interp, 3).reshape(-1, 3)
    R, degenerate = look_at(eyes, tgt, rot_a[:, :, 1], ref_rotations=rot_a)

    def rep(x: Tensor) -> Tensor:
        return x[:, None].expand(s, n_interp).reshape(-1)

    poses = torch.cat([R, eyes[:, :, None]], dim=2).to(dtype)
    return InterpolatedPoses(
        poses=poses,
        instance=rep(inst),
        segment=rep(seg),
        ref_index=rep(col_a),
        t=t[None].expand(s, n_interp).reshape(-1).to(dtype),
        degenerate=degenerate,
    )


# ----------------------------------------------------------------------------------------------------------
# Projection
# ----------------------------------------------------------------------------------------------------------


def project_points(
    points: Union[Float[Tensor, "n 3"], Float[Tensor, "c n 3"]],
    c2w: Union[Float[Tensor, "c 3 4"], Float[Tensor, "c 4 4"]],
    K: Float[Tensor, "c 3 3"],
) -> Tuple[Float[Tensor, "c n 2"], Float[Tensor, "c n"]]:
    """Project world points into C cameras: OpenGL camera-to-world poses, continuous pixel coordinates.

    Args:
        points: [N, 3] world points shared by all cameras, or [C, N, 3] per camera.
        c2w: [C, 3, 4] or [C, 4, 4] camera-to-world poses (OpenGL axes).
        K: [C, 3, 3] camera matrices (fx, fy, cx, cy and skew are used; the last row is taken as [0, 0, 1]).

    Returns:
        uv [C, N, 2] pixel coordinates (u = fx·x/z + s·y/z + cx, v = fy·y/z + cy, OpenCV camera axes; only
        meaningful where z > 0), and z [C, N], the depth along the viewing direction (positive in front).
        Computed in the promoted dtype of the inputs.
    """
    assert c2w.ndim == 3 and c2w.shape[1:] in ((3, 4), (4, 4)), tuple(c2w.shape)
    c = c2w.shape[0]
    assert K.shape == (c, 3, 3), tuple(K.shape)
    assert points.shape[-1] == 3 and points.ndim in (2, 3), tuple(points.shape)
    if points.ndim == 3:
        assert points.shape[0] == c, (tuple(points.shape), c)
    dtype = torch.promote_types(torch.promote_types(points.dtype, c2w.dtype), K.dtype)
    if not dtype.is_floating_point:
        dtype = torch.float32
    points, c2w, K = points.to(dtype), c2w.to(dtype), K.to(dtype)
    # OpenCV camera axes in world coordinates: OpenGL's x, −y, −z. p_cv = (p − eye) · axes.
    flip = torch.tensor([1.0, -1.0, -1.0], dtype=dtype, device=c2w.device)
    axes = c2w[:, :3, :3] * flip  # [c, 3, 3], columns scaled
    eye = c2w[:, :3, 3]  # [c, 3]
    p_cv = torch.matmul(points, axes) - torch.matmul(eye[:, None, :], axes)  # [c, n, 3]
    z = p_cv[..., 2]
    # Keep the division finite at z = 0; such points are behind/at the camera plane and meaningless anyway.
    z_safe = torch.where(z.abs() > torch.finfo(dtype).tiny, z, torch.finfo(dtype).tiny)
    xy = p_cv[..., :2] / z_safe[..., None]
    uv = torch.matmul(xy, K[:, :2, :2].transpose(1, 2)) + K[:, None, :2, 2]
    return uv, z


def _normalise(v: Float[Tensor, "b 3"]) -> Float[Tensor, "b 3"]:
    n = v.norm(dim=-1, keepdim=True)
    return v / torch.where(n > 0, n, 1.0)


def _least_parallel_perpendicular(v: Float[Tensor, "b 3"]) -> Float[Tensor, "b 3"]:
    """Unit vectors ⟂ v: the world axis least parallel to v (first one on ties), made orthogonal to v."""
    v = _normalise(v)
    axis = torch.nn.functional.one_hot(v.abs().argmin(dim=1), 3).to(v.dtype)
    p = axis - (axis * v).sum(dim=1, keepdim=True) * v
    return _normalise(p)
