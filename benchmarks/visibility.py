"""Benchmark: camera pose visibility scores and top-k views at Replica size.

A synthetic room (6 x 3 x 5 m, with a pillar that occludes part of it): 1M points on its surfaces, 200 cameras at
1200x680 (Replica's intrinsics) inside it with exact ray-cast depth maps, 100 proposals of 2k-50k points
(spatial patches: the nearest points to a random surface point), held as index lists. Times ``visibility_scores``
(float64 projection, the default, and float32; the sparse count over (proposal, point) pairs, the default, and the
dense product with ``--methods sparse dense``) and ``top_k_views`` on CPU, and on GPU when CUDA is available. Prints
a rich table with the process's peak memory.

    python benchmarks/visibility.py [--points 1000000] [--cameras 200] [--proposals 100] [--repeats 1]
                                    [--max-elements 4194304] [--devices cpu cuda] [--methods sparse dense] [--with-io]

Linear in the scene: the sparse count costs the total mask size times the cameras, so 20 times the proposals
costs far less than 20 times the time (``--proposals 100`` against ``--proposals 2000``).

``--with-io`` also writes the depth maps as 16-bit PNGs to a temporary folder and times ``load_depth_maps``.
"""

from __future__ import annotations

import argparse
import math
import resource
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import torch
from rich.table import Table

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.depth import load_depth_maps
from nvsmask3d.data.proposal_index import ProposalIndex
from nvsmask3d.datasets.registry import get_profile
from nvsmask3d.nvs.visibility import AUTO, default_max_elements, top_k_views, visibility_scores

ROOM_HALF = torch.tensor([3.0, 1.5, 2.5])
PILLAR_LO = torch.tensor([0.9, -1.5, 0.8])
PILLAR_HI = torch.tensor([1.5, 1.5, 1.4])


def _surface_points(n: int, g: torch.Generator) -> torch.Tensor:
    """n points uniform over the room's six walls and the pillar's four sides (area-weighted)."""
    boxes = [(-ROOM_HALF, ROOM_HALF, range(3)), (PILLAR_LO, PILLAR_HI, (0, 2))]
    faces = []  # (lo, hi, axis, value)
    for lo, hi, axes in boxes:
        for k in axes:
            for val in (lo[k], hi[k]):
                faces.append((lo, hi, k, float(val)))
    areas = torch.tensor(
        [float(torch.prod(torch.stack([hi[i] - lo[i] for i in range(3) if i != k]))) for lo, hi, k, _ in faces]
    )
    face = torch.multinomial(areas / areas.sum(), n, replacement=True, generator=g)
    lo = torch.stack([f[0] for f in faces])[face]
    hi = torch.stack([f[1] for f in faces])[face]
    pts = lo + (hi - lo) * torch.rand(n, 3, generator=g)
    axis = torch.tensor([f[2] for f in faces])[face]
    val = torch.tensor([f[3] for f in faces])[face]
    pts[torch.arange(n), axis] = val
    return pts


def _cameras(c: int, width: int, height: int, g: torch.Generator):
    """OpenGL camera-to-world poses inside the room (not in the pillar), looking around; Replica intrinsics."""
    eye = (torch.rand(c, 3, generator=g) * 2 - 1) * torch.tensor([2.2, 0.6, 1.8])
    eye[:, 0] = eye[:, 0].clamp(max=0.6)  # stay clear of the pillar
    yaw = torch.rand(c, generator=g) * 2 * math.pi
    pitch = (torch.rand(c, generator=g) - 0.5) * 0.6
    f = torch.stack([torch.sin(yaw) * torch.cos(pitch), torch.sin(pitch), torch.cos(yaw) * torch.cos(pitch)], 1)
    up = torch.tensor([0.0, 1.0, 0.0]).expand(c, 3)
    r = torch.linalg.cross(f, up)
    r = r / r.norm(dim=1, keepdim=True)
    u = torch.linalg.cross(r, f)
    c2w = torch.zeros(c, 3, 4)
    c2w[:, :, 0], c2w[:, :, 1], c2w[:, :, 2], c2w[:, :, 3] = r, u, -f, eye
    fx = 600.0 * width / 1200
    fy = 600.0 * height / 680
    K = torch.tensor([[fx, 0.0, width / 2 - 0.5], [0.0, fy, height / 2 - 0.5], [0.0, 0.0, 1.0]]).expand(c, 3, 3)
    return c2w, K.clone()


def _ray_cast_depth(
    c2w: torch.Tensor, K: torch.Tensor, width: int, height: int, chunk: int = 8, return_points: bool = False,
):
    """Exact depth (along the optical axis) of the room + pillar at every pixel centre (continuous pixels), on the
    poses' device; with ``return_points`` also the world hit point of every pixel ([c, H, W, 3])."""
    c, dev = c2w.shape[0], c2w.device
    out = torch.empty(c, height, width, device=dev)
    hits = torch.empty(c, height, width, 3, device=dev) if return_points else None
    vv, uu = torch.meshgrid(
        torch.arange(height, device=dev) + 0.5, torch.arange(width, device=dev) + 0.5, indexing="ij"
    )
    room, lo_p, hi_p = ROOM_HALF.to(dev), PILLAR_LO.to(dev), PILLAR_HI.to(dev)
    for lo in range(0, c, chunk):
        hi = min(c, lo + chunk)
        k = K[lo:hi]
        x = (uu[None] - k[:, 0, 2, None, None]) / k[:, 0, 0, None, None]
        y = (vv[None] - k[:, 1, 2, None, None]) / k[:, 1, 1, None, None]
        axes = c2w[lo:hi, :, :3] * torch.tensor([1.0, -1.0, -1.0], device=dev)  # OpenCV camera axes (columns)
        d = (
            x[..., None] * axes[:, None, None, :, 0]
            + y[..., None] * axes[:, None, None, :, 1]
            + axes[:, None, None, :, 2]
        )  # [c, H, W, 3] world direction with unit camera-z
        e = c2w[lo:hi, None, None, :, 3]
        inv = 1.0 / d
        t1, t2 = (-room - e) * inv, (room - e) * inv
        t_room = torch.maximum(t1, t2).amin(-1)
        p1, p2 = (lo_p - e) * inv, (hi_p - e) * inv
        t_in = torch.minimum(p1, p2).amax(-1)
        t_out = torch.maximum(p1, p2).amin(-1)
        hit = (t_in <= t_out) & (t_in > 0)
        out[lo:hi] = torch.where(hit, torch.minimum(t_in, t_room), t_room)
        if hits is not None:
            hits[lo:hi] = e + out[lo:hi, ..., None] * d
    return (out, hits) if return_points else out


def _proposals(points: torch.Tensor, m: int, lo: int, hi: int, g: torch.Generator) -> ProposalIndex:
    """m proposals as index lists: each the n nearest points (n uniform in [lo, hi]) to a random point."""
    n = points.shape[0]
    sizes = torch.randint(lo, hi + 1, (m,), generator=g)
    centres = points[torch.randint(0, n, (m,), generator=g)]
    lists = []
    for lo_m in range(0, m, 64):  # set-up only, not timed; 64 centres at a time keeps the process small
        d = torch.cdist(centres[lo_m : lo_m + 64], points)  # [64, N]
        nearest = torch.topk(d, min(n, hi), dim=1, largest=False).indices  # ascending distance
        lists.extend(nearest[i, : int(sizes[lo_m + i])] for i in range(nearest.shape[0]))
    return ProposalIndex.from_lists(lists, n)


def _peak_rss_gib() -> float:
    """The process's peak resident memory so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def _sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--cameras", type=int, default=200)
    ap.add_argument("--width", type=int, default=1200)
    ap.add_argument("--height", type=int, default=680)
    ap.add_argument("--proposals", type=int, default=100)
    ap.add_argument("--min-size", type=int, default=2_000)
    ap.add_argument("--max-size", type=int, default=50_000)
    replica = get_profile("replica").defaults  # the paper's Replica settings, from the dataset's profile
    ap.add_argument("--delta", type=float, default=replica.depth_tolerance)
    ap.add_argument("--top-k", type=int, default=replica.top_k)
    ap.add_argument("--max-elements", type=int, nargs="+", default=[AUTO], help="chunk budgets (0: the default)")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per setting (the best is reported)")
    ap.add_argument("--devices", nargs="+", default=None, help="default: cpu, and cuda when available")
    ap.add_argument("--no-float32", action="store_true", help="skip the float32-projection rows")
    ap.add_argument("--with-io", action="store_true", help="also time load_depth_maps on 16-bit PNGs")
    ap.add_argument("--methods", nargs="+", default=["sparse"], choices=["sparse", "dense"],
                    help="how the scores are counted: over the (proposal, point) pairs, or the dense product")
    args = ap.parse_args()

    g = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    points = _surface_points(args.points, g)
    c2w, K = _cameras(args.cameras, args.width, args.height, g)
    depth = _ray_cast_depth(c2w, K, args.width, args.height)
    masks = _proposals(points, args.proposals, args.min_size, args.max_size, g)
    frames = torch.randperm(args.cameras, generator=g)
    union = int(masks.union().numel())
    CONSOLE.log(
        f"scene: {args.points} points ({union} in the union of {args.proposals} proposals of "
        f"{int(masks.sizes.min())}-{int(masks.sizes.max())} points, {masks.nnz:,} in all), {args.cameras} cameras "
        f"at {args.width}x{args.height}; set-up {time.perf_counter() - t0:.1f} s; torch threads "
        f"{torch.get_num_threads()}; peak memory {_peak_rss_gib():.2f} GiB"
    )

    table = Table(title="visibility_scores + top_k_views (synthetic Replica-sized scene)")
    columns = ("device", "method", "projection", "max_elements", "visibility (s)", "top-k (ms)", "Mpairs/s",
               "peak GPU (GiB)", "peak process (GiB)")
    for col in columns + ("vs first row",):
        table.add_column(col, justify="right")
    devices = args.devices or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    reference = None
    rows: List[Dict] = []

    if args.with_io:
        import cv2
        import numpy as np

        with tempfile.TemporaryDirectory() as tmp:
            paths = []
            for i in range(args.cameras):
                p = Path(tmp) / f"depth{i:06d}.png"
                cv2.imwrite(str(p), np.clip(depth[i].numpy() * 6553.5, 0, 65535).astype(np.uint16))
                paths.append(p)
            t = time.perf_counter()
            load_depth_maps(paths, 1 / 6553.5)
            CONSOLE.log(f"load_depth_maps: {args.cameras} PNGs at {args.width}x{args.height} in "
                        f"{time.perf_counter() - t:.2f} s")

    for name in devices:
        dev = torch.device(name)
        p, m, cw, k, d = points.to(dev), masks.to(dev), c2w.to(dev), K.to(dev), depth.to(dev)
        for method, dtype, budget in [(me, dt, b) for me in args.methods
                                      for dt in [torch.float64] + ([] if args.no_float32 else [torch.float32])
                                      for b in args.max_elements]:
            if dev.type == "cuda":
                visibility_scores(p, m, cw, k, (args.width, args.height), d, args.delta, budget,
                                  compute_dtype=dtype, method=method)  # warm-up
                torch.cuda.reset_peak_memory_stats(dev)
            best_v = best_k = float("inf")
            for _ in range(args.repeats):
                _sync(dev)
                t = time.perf_counter()
                scores = visibility_scores(p, m, cw, k, (args.width, args.height), d, args.delta, budget,
                                           compute_dtype=dtype, method=method)
                _sync(dev)
                best_v = min(best_v, time.perf_counter() - t)
                t = time.perf_counter()
                views, valid = top_k_views(scores, args.top_k, frames.to(dev))
                _sync(dev)
                best_k = min(best_k, time.perf_counter() - t)
            scores = scores.cpu()
            if reference is None:
                reference = scores
                CONSOLE.log(
                    f"proposals with no view: {int((~valid.any(1)).sum())}; mean valid views "
                    f"{valid.sum(1).float().mean().item():.1f}; mean score of the best view "
                    f"{scores.max(1).values.float().mean().item():.0f}"
                )
            same = bool(torch.equal(scores, reference))
            n_diff = int((scores != reference).sum())
            max_diff = int((scores - reference).abs().max())
            peak = torch.cuda.max_memory_allocated(dev) / 2**30 if dev.type == "cuda" else float("nan")
            rows.append(dict(dev=name, dtype=dtype, same=same))
            table.add_row(
                name,
                method,
                str(dtype).replace("torch.", ""),
                f"{budget or default_max_elements(dev):,}" + (" (default)" if budget == AUTO else ""),
                f"{best_v:.3f}",
                f"{best_k * 1e3:.2f}",
                f"{union * args.cameras / best_v / 1e6:.0f}",
                "-" if math.isnan(peak) else f"{peak:.2f}",
                f"{_peak_rss_gib():.2f}",
                "identical" if same else f"{n_diff} scores differ (max {max_diff})",
            )
    CONSOLE.print(table)
    same64 = all(r["same"] for r in rows if r["dtype"] == torch.float64)
    CONSOLE.print(
        "float64 projection: " + ("identical scores on every device and budget" if same64 else "[red]scores differ")
    )


if __name__ == "__main__":
    main()
