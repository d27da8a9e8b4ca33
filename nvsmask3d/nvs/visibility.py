"""Camera pose visibility scores and top-k view selection (paper, "Camera pose visibility score").

For M class-agnostic proposals (boolean masks over the N scene points) and C candidate cameras, the score S[m, c]
is the number of the proposal's points that camera c sees unoccluded: a point p is visible from camera c iff

    0 <= u < W,  0 <= v < H,  z > 0,  d(u, v) > 0  and  |z - d(u, v)| <= delta,

where (u, v, z) is p projected with :func:`nvsmask3d.nvs.cameras.project_points` and d is the camera's depth map
(sensor depth, or depth rendered from the trained Gaussians for captures without depth). A depth value of 0 means
"no measurement" and makes the point invisible. The top-k cameras per proposal are then the reference views.

Plain tensor functions: no nerfstudio import, the device follows the inputs (CPU and GPU alike).

Conventions:
    * Poses: [C, 3, 4] (or [C, 4, 4]) camera-to-world, OpenGL camera axes (nerfstudio's), K: [C, 3, 3] at the RGB
      resolution ``image_size = (W, H)``.
    * Pixels: the continuous convention of gsplat / nerfstudio: pixel j covers [j, j + 1), so a projected point
      reads the depth pixel (floor(u·sx), floor(v·sy)).
    * Depth maps of another resolution (Wd, Hd) than the RGB: the camera matrix is scaled to the depth resolution,
      sx = Wd / W on fx, skew and cx, sy = Hd / H on fy and cy (equivalently u_d = sx·u, v_d = sy·v). The image
      bounds are those of the RGB image (:func:`nvsmask3d.data.intrinsics.scale_intrinsics`; the authors' code does
      not rescale, ``docs/method.md#visibility``).
    * Depth from a camera of its own (``depth_K``: ScanNet's depth sensor, same pose, other intrinsics): the depth
      pixel of an image point is (u_d, v_d, 1) = K_d K⁻¹ (u, v, 1), exact for two pinhole cameras with one centre
      and axes; the point must then lie inside both images.
    * Scores are exact integer counts ([M, C] int64) and do not depend on the chunking or the device: the
      projection runs in float64 by default and the counting is a float32 product of 0/1 matrices over point
      chunks of fewer than 2**24 points, which is exact.

Memory: the work is chunked over points and cameras so that about ``max_elements`` (camera, point) pairs are alive
at once (roughly 150 bytes per pair in float64), plus the proposal masks of one point chunk as float32
([M, point_chunk]). The default (``max_elements=0``) depends on the device: 2**20 pairs on CPU (about 150 MB; measured
twice as fast as 2**22 there, the temporaries stay in the allocator's cache) and 2**24 on GPU (about 2.5 GB).

Typical use::

    meta = SceneMetadata.of(outputs.metadata)
    cfg = views_config(settings).visibility                          # δ and k resolved: nvsmask3d.nvs.views
    depth = sensor_depth(meta, len(c2w))                                              # nvsmask3d.data.depth
    scores = visibility_scores(points, masks, c2w, K, (W, H), depth, cfg.delta)      # [M, C]
    views, valid = top_k_views(scores, cfg.top_k, frame_indices)                       # [M, k] each
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable, List, Literal, Optional, Tuple, Union

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.console import progress_bar
from nvsmask3d.data.depth import RawDepth, depth_to_metres
from nvsmask3d.data.intrinsics import scale_intrinsics
from nvsmask3d.data.proposal_index import ProposalIndex, ProposalMasks, as_index
from nvsmask3d.nvs.cameras import project_points
from nvsmask3d.nvs.top_k import TopKViews, top_k_views  # noqa: F401 (the visibility's public names)

# A float32 sum of 0/1 values is exact while the count stays below 2**24.
_EXACT_FLOAT32_COUNT = 1 << 24
AUTO = 0  # max_elements: the device's default budget
DEFAULT_MAX_ELEMENTS = {"cpu": 1 << 20, "cuda": 1 << 24}
DEFAULT_MAX_ELEMENTS_OTHER = 1 << 22

ScoreMethod = Literal["sparse", "dense"]
"""How :func:`visibility_scores` counts: over the (proposal, point) pairs ('sparse': total mask size × cameras, the
default) or as a product of dense [M, U] masks with the visibility ('dense': proposals × points × cameras; kept as
the reference the sparse count is tested against)."""

ViewScore = Literal["points", "pixels"]
"""What a view's visibility score counts: the visible points (the paper) or the distinct pixels they hit
(OpenMask3D)."""



# ----------------------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------------------


RENDER_DEPTH_CHUNK = 8
"""Cameras rendered per call when the depth is rendered from the Gaussians (bounds the renderer's memory)."""


@dataclass
class VisibilityConfig:
    """How reference views are chosen for every proposal. No defaults for δ and k: they are the dataset's (its
    profile in :mod:`nvsmask3d.datasets`), resolved with the command's options into a
    :class:`~nvsmask3d.settings.run.RunSettings` (:func:`nvsmask3d.nvs.views.views_config`)."""

    delta: float
    """Depth tolerance in the scene's units: a point is visible iff |z - depth(u, v)| <= delta."""
    top_k: int
    """Number of reference views per proposal. Views with score 0 are never chosen, so a proposal may get fewer."""
    max_elements: int = AUTO
    """Memory budget: (camera, point) pairs processed at once (about 150 bytes each at peak); 0: by device
    (2**20 on CPU, 2**24 on GPU)."""
    score: ViewScore = "points"
    """What a camera's score counts: 'points', the proposal's visible points (the paper), or 'pixels', the distinct
    pixels those points project to (OpenMask3D)."""


# ----------------------------------------------------------------------------------------------------------
# Depth maps
# ----------------------------------------------------------------------------------------------------------


RenderDepthFn = Callable[[Tensor, Tensor, int, int], Tensor]


def render_depth_maps(
    render_depth: RenderDepthFn,
    c2w: Float[Tensor, "c 3 4"],
    K: Float[Tensor, "c 3 3"],
    image_size: Tuple[int, int],
    chunk: int = 8,
    size: Optional[Tuple[int, int]] = None,
    device: Optional[Union[str, torch.device]] = None,
) -> Float[Tensor, "c hd wd"]:
    """Depth maps rendered by the model at every camera, in place of sensor depth (captures without depth).

    Args:
        render_depth: ``render_depth(c2w_chunk [c, 3, 4], K_chunk [c, 3, 3], W, H) -> [c, H, W]`` depth along the
            optical axis in metres; it should return 0 (or a non-finite value) where nothing was rendered.
        c2w: [C, 3, 4] camera-to-world (OpenGL axes).
        K: [C, 3, 3] camera matrices at ``image_size``.
        image_size: (W, H) of the RGB images.
        chunk: cameras per call.
        size: (Wd, Hd) to render at (K scaled like :func:`scale_intrinsics`); None: ``image_size``.
        device: where the result lives; None: the device of the first rendered chunk.

    Returns:
        [C, Hd, Wd] float32 depth in metres, 0 where invalid (non-finite or <= 0).
    """

    c = _check_cameras(c2w, K)
    assert chunk >= 1, chunk
    w, h = int(image_size[0]), int(image_size[1])
    wd, hd = (w, h) if size is None else (int(size[0]), int(size[1]))
    Kd = scale_intrinsics(K, (w, h), (wd, hd))
    out: Optional[Tensor] = None
    with torch.no_grad(), progress_bar("rendering depth", unit="cameras") as progress:
        task = progress.add_task("depth", total=c)
        for lo in range(0, c, chunk):
            hi = min(c, lo + chunk)
            d = render_depth(c2w[lo:hi], Kd[lo:hi], wd, hd)
            if tuple(d.shape) != (hi - lo, hd, wd):
                raise ValueError(
                    f"render_depth returned shape {tuple(d.shape)} for cameras {lo}..{hi - 1}, "
                    f"expected {(hi - lo, hd, wd)}"
                )
            d = d.detach().to(torch.float32)
            d = torch.where(torch.isfinite(d) & (d > 0), d, torch.zeros((), dtype=d.dtype, device=d.device))
            if out is None:
                out = torch.empty((c, hd, wd), dtype=torch.float32, device=d.device if device is None else device)
            out[lo:hi] = d.to(out.device)
            progress.advance(task, hi - lo)
    assert out is not None
    return out


# ----------------------------------------------------------------------------------------------------------
# Visibility
# ----------------------------------------------------------------------------------------------------------


def _check_cameras(c2w: Tensor, K: Tensor) -> int:
    """Shape checks and the NaN-pose check; returns C."""
    if c2w.ndim != 3 or tuple(c2w.shape[1:]) not in ((3, 4), (4, 4)):
        raise ValueError(f"c2w must be [C, 3, 4] or [C, 4, 4], got {tuple(c2w.shape)}")
    c = c2w.shape[0]
    if tuple(K.shape) != (c, 3, 3):
        raise ValueError(f"K must be [C, 3, 3] with C = {c} (from c2w), got {tuple(K.shape)}")
    for what, values in (("pose", c2w[:, :3, :]), ("intrinsics", K)):
        bad = (~torch.isfinite(values).reshape(c, -1).all(dim=1)).nonzero().flatten().tolist()
        if bad:
            more = f"; all such cameras: {bad[:20]}{' ...' if len(bad) > 20 else ''}" if len(bad) > 1 else ""
            raise ValueError(f"camera {bad[0]} has a non-finite (NaN/inf) {what}{more}")
    return c


DepthMaps = Union[Float[Tensor, "c hd wd"], RawDepth]
"""Depth in metres, or the files' 16-bit values (:class:`~nvsmask3d.data.depth.RawDepth`: half the memory),
converted chunk by chunk where they are read (the same float32 metres)."""


def _depth_chunk(depth: DepthMaps, c0: int, c1: int, device: torch.device) -> Tensor:
    """float32 (or the given float) metres of cameras c0..c1 on ``device``."""
    if isinstance(depth, RawDepth):
        return depth_to_metres(depth.values[c0:c1].to(device), depth.unit_scale)
    return depth[c0:c1].to(device)


def _check_depth(depth: DepthMaps, c: int) -> Tuple[int, int]:
    if len(depth.shape) != 3 or depth.shape[0] != c:
        raise ValueError(f"depth must be [C, Hd, Wd] with C = {c} cameras, got {tuple(depth.shape)}")
    if isinstance(depth, RawDepth):
        return int(depth.shape[2]), int(depth.shape[1])
    if not depth.dtype.is_floating_point:
        raise ValueError(f"depth must be floating point metres (0 = invalid), got {depth.dtype}")
    return int(depth.shape[2]), int(depth.shape[1])


def _visible_chunk(
    points: Tensor,  # [n, 3] compute dtype, compute device
    c2w: Tensor,  # [c, 3|4, 4] compute dtype
    K: Tensor,  # [c, 3, 3] compute dtype
    w: int,
    h: int,
    depth: Tensor,  # [c, hd, wd] compute device
    delta: float,
    depth_K: Optional[Tensor] = None,  # [c, 3, 3] compute dtype: the depth camera; None: K scaled
    pixels: Optional[List[Tensor]] = None,
) -> Tensor:
    """visible [c, n] bool for one chunk (no checks). With ``pixels`` (a list), the [c, n] long linear index
    floor(v)·W + floor(u) of every point's image pixel (meaningful where visible) is appended to it."""
    c = c2w.shape[0]
    hd, wd = depth.shape[1], depth.shape[2]
    uv, z = project_points(points, c2w, K)  # [c, n, 2], [c, n]
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (z > 0)  # NaN compares False
    zero = torch.zeros((), dtype=u.dtype, device=u.device)
    if pixels is not None:
        pu = torch.where(inside, u, zero).floor().to(torch.long).clamp_(0, w - 1)
        pv = torch.where(inside, v, zero).floor().to(torch.long).clamp_(0, h - 1)
        pixels.append(pv.mul_(w).add_(pu))
    if depth_K is not None:  # the depth camera's pixel of the same ray: K_d K⁻¹ (u, v, 1)
        A = depth_K @ torch.linalg.inv(K)  # [c, 3, 3], affine (last row 0, 0, 1)
        u, v = (A[:, 0, 0:1] * u + A[:, 0, 1:2] * v + A[:, 0, 2:3],
                A[:, 1, 0:1] * u + A[:, 1, 1:2] * v + A[:, 1, 2:3])
        inside &= (u >= 0) & (u < wd) & (v >= 0) & (v < hd)
    elif (wd, hd) != (w, h):  # depth pixel coordinates: K scaled by (Wd/W, Hd/H)
        u = u * (wd / w)
        v = v * (hd / h)
    ui = torch.where(inside, u, zero).floor_().to(torch.long).clamp_(0, wd - 1)
    vi = torch.where(inside, v, zero).floor_().to(torch.long).clamp_(0, hd - 1)
    flat = vi.mul_(wd).add_(ui).add_(torch.arange(c, device=ui.device)[:, None] * (hd * wd))
    d = depth.reshape(-1)[flat].to(z.dtype)  # [c, n]
    return inside & (d > 0) & ((z - d).abs() <= delta)


def visible_points(
    points: Float[Tensor, "n 3"],
    c2w: Float[Tensor, "c 3 4"],
    K: Float[Tensor, "c 3 3"],
    image_size: Tuple[int, int],
    depth: DepthMaps,
    delta: float,
    *,
    max_elements: Optional[int] = AUTO,
    compute_dtype: torch.dtype = torch.float64,
    depth_K: Optional[Float[Tensor, "c 3 3"]] = None,
) -> Bool[Tensor, "c n"]:
    """Per-camera, per-point visibility: inside the image, z > 0, valid depth and |z − depth| <= delta.

    The building block of :func:`visibility_scores`, also used for one proposal's points by the prompts.

    Args:
        points: [N, 3] world points.
        c2w: [C, 3, 4] or [C, 4, 4] camera-to-world (OpenGL axes).
        K: [C, 3, 3] camera matrices at ``image_size``.
        image_size: (W, H) of the RGB images.
        depth: [C, Hd, Wd] depth in metres (0 = invalid), any resolution (K is scaled to it). May live on
            another device than the points (chunks are moved).
        delta: depth tolerance in metres.
        max_elements: (camera, point) pairs per chunk; 0: the device's default; None: everything at once.
        compute_dtype: dtype of the projection (float64 keeps results device-independent).
        depth_K: [C, 3, 3] the depth camera at the depth resolution when it is not K scaled (see the module
            docstring); None: K scaled to the depth resolution.

    Returns:
        [C, N] bool on the points' device.

    Raises:
        ValueError: bad shapes, or a camera with a non-finite pose (named by index).
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be [N, 3], got {tuple(points.shape)}")
    c = _check_cameras(c2w, K)
    _check_depth(depth, c)
    n = points.shape[0]
    dev = points.device
    pts = points.to(compute_dtype)
    c2w_ = c2w.to(device=dev, dtype=compute_dtype)
    K_ = K.to(device=dev, dtype=compute_dtype)
    Kd = None if depth_K is None else depth_K.to(device=dev, dtype=compute_dtype)
    w, h = int(image_size[0]), int(image_size[1])
    out = torch.zeros((c, n), dtype=torch.bool, device=dev)
    if n == 0 or c == 0:
        return out
    pc, cc = _chunk_sizes(n, c, 1, _budget(max_elements, dev), None, None)
    for c0 in range(0, c, cc):
        c1 = min(c, c0 + cc)
        d = _depth_chunk(depth, c0, c1, dev)
        for p0 in range(0, n, pc):
            p1 = min(n, p0 + pc)
            out[c0:c1, p0:p1] = _visible_chunk(pts[p0:p1], c2w_[c0:c1], K_[c0:c1], w, h, d, delta,
                                               None if Kd is None else Kd[c0:c1])
    return out


def default_max_elements(device: Union[str, torch.device]) -> int:
    """The default chunk budget in (camera, point) pairs for a device (2**20 on CPU, 2**24 on CUDA)."""
    return DEFAULT_MAX_ELEMENTS.get(torch.device(device).type, DEFAULT_MAX_ELEMENTS_OTHER)


def _budget(max_elements: Optional[int], device: torch.device) -> Optional[int]:
    if max_elements is None:
        return None
    if max_elements < 0:
        raise ValueError(f"max_elements must be >= 0 (0: the device's default) or None, got {max_elements}")
    return default_max_elements(device) if max_elements == AUTO else int(max_elements)


def _chunk_sizes(
    n: int, c: int, m: int, max_elements: Optional[int], point_chunk: Optional[int], camera_chunk: Optional[int]
) -> Tuple[int, int]:
    """(points per chunk, cameras per chunk) for ~max_elements pairs and an [m, points] float mask block."""
    if max_elements is None:
        pc = n if point_chunk is None else point_chunk
        cc = c if camera_chunk is None else camera_chunk
    else:
        assert max_elements >= 1, max_elements
        pc = point_chunk if point_chunk is not None else max(1, min(n, max_elements // max(1, min(m, c))))
        cc = camera_chunk if camera_chunk is not None else max(1, min(c, max_elements // pc))
    pc = max(1, min(pc, n, _EXACT_FLOAT32_COUNT - 1))
    cc = max(1, min(cc, c))
    return pc, cc


def visibility_scores(
    points: Float[Tensor, "n 3"],
    masks: ProposalMasks,
    c2w: Float[Tensor, "c 3 4"],
    K: Float[Tensor, "c 3 3"],
    image_size: Tuple[int, int],
    depth: DepthMaps,
    delta: float,
    max_elements: Optional[int] = AUTO,
    *,
    point_chunk: Optional[int] = None,
    camera_chunk: Optional[int] = None,
    compute_dtype: torch.dtype = torch.float64,
    progress: bool = False,
    depth_K: Optional[Float[Tensor, "c 3 3"]] = None,
    score: ViewScore = "points",
    method: ScoreMethod = "sparse",
) -> Int[Tensor, "m c"]:
    """Camera pose visibility scores: S[m, c] = number of proposal m's points visible from camera c (``score``
    'points', the paper), or the number of distinct image pixels (floor(u), floor(v)) those visible points fall in
    (``score`` 'pixels', OpenMask3D's count: points that share a pixel count once).

    Only the union of the masks' points is projected; for every chunk of it and of the cameras the visibility
    [c, p] is built once and counted for all proposals at once. ``method`` 'sparse' (the default) gathers the
    visibility of a camera chunk over the union, [U, c], and multiplies it by the masks as a sparse [M, U] matrix
    (CSR; float32 counts, exact): the cost is the total mask size times the cameras, linear in the scene.
    'dense' counts ``S[:, c] += masks[:, p] @ visible.T``, proposals × points × cameras; both give the same integers.
    For 'pixels' every visible (proposal, camera, pixel) triple of a chunk becomes one linear key, the keys of a
    camera chunk are made unique over all point chunks (cameras are then the outer loop) and counted per (proposal,
    camera).

    Args:
        points: [N, 3] world points (the scene cloud; row i = point i of every mask).
        masks: [M, N] bool proposals, or their index lists (:class:`~nvsmask3d.data.proposal_index.ProposalIndex`).
        c2w: [C, 3, 4] or [C, 4, 4] camera-to-world (OpenGL axes).
        K: [C, 3, 3] camera matrices at ``image_size``.
        image_size: (W, H) of the RGB images.
        depth: [C, Hd, Wd] depth in metres (0 = invalid), any resolution (K is scaled to it); may live on another
            device than the points (e.g. CPU while computing on GPU; chunks are moved); or the files' 16-bit values
            (:class:`~nvsmask3d.data.depth.RawDepth`), converted chunk by chunk to the same metres.
        delta: depth tolerance in metres.
        max_elements: memory budget in (camera, point) pairs per chunk; 0: the device's default (2**20 on CPU,
            2**24 on GPU); None: one chunk.
        point_chunk: points per chunk (overrides the budget; for tests and tuning).
        camera_chunk: cameras per chunk (overrides the budget).
        compute_dtype: dtype of the projection (float64: results independent of device and chunking).
        progress: show a progress bar over the chunks.
        depth_K: [C, 3, 3] the depth camera at the depth resolution (ScanNet's depth sensor); None: K scaled.
        score: 'points' or 'pixels' (see above).
        method: 'sparse' or 'dense' (see above).

    Returns:
        [M, C] int64 scores on the points' device. A proposal without points gets a zero row.

    Raises:
        ValueError: masks of the wrong shape or dtype (the message gives the shapes), bad camera or depth shapes,
            a camera with a non-finite pose (named by index), negative delta.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be [N, 3], got {tuple(points.shape)}")
    n = points.shape[0]
    if isinstance(masks, ProposalIndex):
        if masks.num_points != n:
            raise ValueError(f"the proposals' index lists are over {masks.num_points} points, the scene has {n}")
    else:
        if masks.ndim != 2 or masks.shape[1] != n:
            raise ValueError(f"masks must be [M, N] with N = {n} points, got masks {tuple(masks.shape)} for points "
                             f"{tuple(points.shape)}")
        if masks.dtype != torch.bool:
            raise ValueError(f"masks must be bool, got {masks.dtype}")
    if method not in ("sparse", "dense"):
        raise ValueError(f"method must be 'sparse' or 'dense', got {method!r}")
    if not (delta >= 0):
        raise ValueError(f"delta must be >= 0, got {delta}")
    if score not in ("points", "pixels"):
        raise ValueError(f"score must be 'points' or 'pixels', got {score!r}")
    c = _check_cameras(c2w, K)
    _check_depth(depth, c)
    m = masks.num_proposals if isinstance(masks, ProposalIndex) else masks.shape[0]
    dev = points.device
    scores = torch.zeros((m, c), dtype=torch.long, device=dev)
    if m == 0 or c == 0 or n == 0:
        return scores
    if method == "sparse":
        return _sparse_scores(points, as_index(masks.to(dev)), c2w, K, image_size, depth, delta, scores,
                              _budget(max_elements, dev), point_chunk, camera_chunk, compute_dtype, progress,
                              depth_K, score)
    masks = (masks.to_dense() if isinstance(masks, ProposalIndex) else masks).to(dev)
    union = masks.any(dim=0).nonzero().flatten()  # [U]
    nu = int(union.numel())
    if nu == 0:
        return scores
    pts = points[union].to(compute_dtype)
    c2w_ = c2w.to(device=dev, dtype=compute_dtype)
    K_ = K.to(device=dev, dtype=compute_dtype)
    Kd = None if depth_K is None else depth_K.to(device=dev, dtype=compute_dtype)
    w, h = int(image_size[0]), int(image_size[1])
    pc, cc = _chunk_sizes(nu, c, m, _budget(max_elements, dev), point_chunk, camera_chunk)
    if depth.device == dev and score == "points":  # points outer: each point chunk's mask block is built once
        chunks = [(p0, c0) for p0 in range(0, nu, pc) for c0 in range(0, c, cc)]
    else:  # cameras outer: each depth chunk crosses devices once
        chunks = [(p0, c0) for c0 in range(0, c, cc) for p0 in range(0, nu, pc)]

    def run(advance: Callable[[], None]) -> None:
        block_at, depth_at = -1, -1
        block = d = torch.empty(0)
        keys: List[Tensor] = []  # 'pixels': the unique (proposal, camera, pixel) keys of the camera chunk so far
        for i, (p0, c0) in enumerate(chunks):
            p1, c1 = min(nu, p0 + pc), min(c, c0 + cc)
            if block_at != p0:  # the point chunk's proposal columns as a 0/1 float matrix [M, p]
                block, block_at = masks[:, union[p0:p1]].to(torch.float32), p0
            if depth_at != c0:
                d, depth_at = _depth_chunk(depth, c0, c1, dev), c0
            pixels: Optional[List[Tensor]] = [] if score == "pixels" else None
            vis = _visible_chunk(pts[p0:p1], c2w_[c0:c1], K_[c0:c1], w, h, d, delta,
                                 None if Kd is None else Kd[c0:c1], pixels)  # [c, p]
            if pixels is None:
                counts = block @ vis.to(torch.float32).T  # [M, c], exact integers
                scores[:, c0:c1] += counts.to(torch.long)
            else:
                keys.append(_pixel_keys(block > 0, vis, pixels[0], w * h))
                if i + 1 == len(chunks) or chunks[i + 1][1] != c0:  # the camera chunk is complete
                    cell = torch.div(torch.unique(torch.cat(keys)), w * h, rounding_mode="floor")  # m·cc' + c
                    span = c1 - c0
                    scores[:, c0:c1] += torch.bincount(cell, minlength=m * span).view(m, span)
                    keys = []
            advance()

    _run_chunks(run, len(chunks), progress)
    return scores


def _sparse_scores(
    points: Tensor, index: ProposalIndex, c2w: Tensor, K: Tensor, image_size: Tuple[int, int], depth: Tensor,
    delta: float, scores: Tensor, budget: Optional[int], point_chunk: Optional[int], camera_chunk: Optional[int],
    compute_dtype: torch.dtype, progress: bool, depth_K: Optional[Tensor], score: ViewScore,
) -> Tensor:
    """:func:`visibility_scores` over the (proposal, point) pairs (``method`` 'sparse'); fills ``scores`` [M, C].

    'points': the visibility of a camera chunk over the whole union, [U, c] 0/1, is multiplied by the masks as a
    sparse [M, U] matrix (CSR): nnz · c multiply-adds, exact in float32 while every proposal has fewer than 2**24
    points (float64 beyond). 'pixels': every visible pair's (proposal, camera, pixel) key, made unique per camera
    chunk."""
    dev = points.device
    m, c = scores.shape
    if index.nnz == 0:
        return scores
    union, pos = index.union_positions()  # [U], and every pair's place in it
    nu = int(union.numel())
    pts = points[union].to(compute_dtype)
    c2w_ = c2w.to(device=dev, dtype=compute_dtype)
    K_ = K.to(device=dev, dtype=compute_dtype)
    Kd = None if depth_K is None else depth_K.to(device=dev, dtype=compute_dtype)
    w, h = int(image_size[0]), int(image_size[1])
    pc, cc = _chunk_sizes(nu, c, 1, budget, point_chunk, camera_chunk)
    chunks = [(c0, p0) for c0 in range(0, c, cc) for p0 in range(0, nu, pc)]  # cameras outer: depth moves once
    if score == "points":
        exact = torch.float32 if int(index.sizes.max()) < _EXACT_FLOAT32_COUNT else torch.float64
        with warnings.catch_warnings():  # torch calls its sparse CSR tensors beta; the product is all we use
            warnings.simplefilter("ignore", UserWarning)
            # indices ascend within a proposal and the union is sorted, so ``pos`` ascends within each row too
            csr = torch.sparse_csr_tensor(index.indptr, pos, torch.ones(index.nnz, dtype=exact, device=dev),
                                          size=(m, nu), check_invariants=False)
    else:
        order = torch.argsort(pos, stable=True)  # the pairs by point: each point chunk's pairs are one slice
        pair_pos, pair_row = pos[order], index.row_of[order]
        starts = torch.searchsorted(pair_pos, torch.arange(0, nu + pc, pc, device=dev).clamp_(max=nu)).tolist()
        pair_budget = max(1, (budget or index.nnz * c) // max(1, min(cc, c)))  # pairs at once per camera chunk

    def run(advance: Callable[[], None]) -> None:
        depth_at = -1
        d = vis_t = torch.empty(0)
        keys: List[Tensor] = []  # 'pixels': the unique (proposal, camera, pixel) keys of the camera chunk so far
        for i, (c0, p0) in enumerate(chunks):
            c1, p1 = min(c, c0 + cc), min(nu, p0 + pc)
            span = c1 - c0
            last_of_cameras = i + 1 == len(chunks) or chunks[i + 1][0] != c0
            if depth_at != c0:
                d, depth_at = _depth_chunk(depth, c0, c1, dev), c0
                if score == "points":
                    vis_t = torch.zeros((nu, span), dtype=exact, device=dev)
            pixels: Optional[List[Tensor]] = [] if score == "pixels" else None
            vis = _visible_chunk(pts[p0:p1], c2w_[c0:c1], K_[c0:c1], w, h, d, delta,
                                 None if Kd is None else Kd[c0:c1], pixels)  # [span, p]
            if pixels is None:
                vis_t[p0:p1] = vis.T
                if last_of_cameras:
                    scores[:, c0:c1] += torch.sparse.mm(csr, vis_t).to(torch.long)
            else:
                vis_p, pix_p = vis.T.contiguous(), pixels[0].T.contiguous()  # [p, span]
                a, b = starts[p0 // pc], starts[p0 // pc + 1]
                for q0 in range(a, b, pair_budget):  # the chunk's pairs, a bounded number at a time
                    at, row = pair_pos[q0:min(b, q0 + pair_budget)] - p0, pair_row[q0:min(b, q0 + pair_budget)]
                    qi, ci = torch.nonzero(vis_p[at], as_tuple=True)
                    keys.append(torch.unique((row[qi] * span + ci) * (w * h) + pix_p[at[qi], ci]))
                if last_of_cameras:
                    if keys:
                        cell = torch.div(torch.unique(torch.cat(keys)), w * h, rounding_mode="floor")  # m·span + c
                        scores[:, c0:c1] += torch.bincount(cell, minlength=m * span).view(m, span)
                    keys = []
            advance()

    _run_chunks(run, len(chunks), progress)
    return scores


def _run_chunks(run: Callable[[Callable[[], None]], None], count: int, progress: bool) -> None:
    """``run(advance)`` over ``count`` chunks, with a progress bar when asked (and there is more than one)."""
    if not progress:
        run(lambda: None)
        return
    with progress_bar("visibility scores", unit="chunks", disable=count < 2) as bar:
        task = bar.add_task("visibility", total=count)
        run(lambda: bar.advance(task))


def _pixel_keys(member: Tensor, vis: Tensor, pixel: Tensor, hw: int) -> Tensor:
    """The unique keys (m·c' + c)·hw + pixel of every visible (proposal, camera, pixel) of one chunk.

    Args:
        member: [M, p] bool, the chunk's points of every proposal.
        vis: [c', p] bool visibility of the chunk's points in its cameras.
        pixel: [c', p] long image pixel of every point (floor(v)·W + floor(u)).
        hw: W·H.
    """
    cams = vis.shape[0]
    owner_p, owner_m = torch.nonzero(member.T, as_tuple=True)  # sorted by point: each point's proposals
    per_point = torch.bincount(owner_p, minlength=member.shape[1])  # [p]
    start = torch.cumsum(per_point, 0) - per_point
    vc, vp = torch.nonzero(vis, as_tuple=True)  # the visible (camera, point) pairs
    reps = per_point[vp]
    pair = torch.repeat_interleave(torch.arange(vp.numel(), device=vp.device), reps)  # one row per (pair, proposal)
    first = torch.cumsum(reps, 0) - reps
    offset = torch.arange(pair.numel(), device=vp.device) - first[pair]
    prop = owner_m[start[vp[pair]] + offset]
    key = (prop * cams + vc[pair]) * hw + pixel[vc[pair], vp[pair]]
    return torch.unique(key)


__all__: List[str] = [
    "ScoreMethod",
    "TopKViews",
    "VisibilityConfig",
    "default_max_elements",
    "render_depth_maps",
    "top_k_views",
    "visibility_scores",
    "visible_points",
]
