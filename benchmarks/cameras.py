"""Benchmark: object centres (batched Weiszfeld) and camera interpolation at production size.

100 instances as masks over a 1M-point cloud (2k–50k points each), top-k 15 reference poses per instance,
N_interp 1. Runs on CPU, and on GPU when CUDA is available. Prints a rich table.

    python benchmarks/cameras.py [--points 1000000] [--instances 100] [--top-k 15] [--n-interp 1] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import torch
from rich.table import Table

from nvsmask3d.console import CONSOLE
from nvsmask3d.datasets.registry import get_profile
from nvsmask3d.nvs.cameras import aim_cameras, geometric_median, interpolate_poses_batched


def make_scene(n_points: int, n_instances: int, top_k: int, seed: int = 0):
    """A room-sized cloud, masks [M, N] (each instance: the 2k–50k points nearest a random centre, so masks
    overlap as proposals do), and reference poses per instance."""
    gen = torch.Generator().manual_seed(seed)
    room = torch.tensor([8.0, 6.0, 3.0])
    # Clumpy cloud: points around 2000 random surface patches, in random order.
    patches = torch.rand(2000, 3, generator=gen) * room
    which = torch.randint(0, 2000, (n_points,), generator=gen)
    points = patches[which] + torch.randn(n_points, 3, generator=gen) * 0.15
    sizes = torch.randint(2_000, 50_001, (n_instances,), generator=gen).clamp(max=n_points)
    masks = torch.zeros(n_instances, n_points, dtype=torch.bool)
    centres = points[torch.randint(0, n_points, (n_instances,), generator=gen)]
    for i in range(n_instances):  # set-up only, not timed
        d = (points - centres[i]).square().sum(1)
        masks[i, torch.topk(d, int(sizes[i]), largest=False).indices] = True

    # Reference cameras around each instance, looking roughly at it, in time order.
    ang = torch.rand(n_instances, top_k, generator=gen).sort(dim=1).values * 2 * torch.pi
    eyes = centres[:, None] + torch.stack(
        [2 * torch.cos(ang), 2 * torch.sin(ang), 1.0 + 0.2 * torch.rand(n_instances, top_k, generator=gen)], dim=-1
    )
    eye3 = torch.eye(3).expand(n_instances * top_k, 3, 3)
    rough = aim_cameras(torch.cat([eye3, eyes.reshape(-1, 3, 1)], dim=2), centres.repeat_interleave(top_k, 0))
    ref_c2w = rough.reshape(n_instances, top_k, 3, 4)
    valid = torch.ones(n_instances, top_k, dtype=torch.bool)
    return points, masks, ref_c2w, valid, sizes


def timed(fn, device: torch.device, repeats: int) -> tuple[float, float]:
    """Median wall time and median process CPU time (all threads) of ``repeats`` calls after a warm-up, s.

    On a shared machine the wall time swings with other processes' load; the CPU time is steadier."""
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return sorted(walls)[len(walls) // 2], sorted(cpus)[len(cpus) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--instances", type=int, default=100)
    replica = get_profile("replica").defaults  # the paper's Replica settings, from the dataset's profile
    parser.add_argument("--top-k", type=int, default=replica.top_k)
    parser.add_argument("--n-interp", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)

    points, masks, ref_c2w, valid, sizes = make_scene(args.points, args.instances, args.top_k)
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])

    table = Table(
        title=(
            f"cameras: {args.instances} instances over {args.points:,} points "
            f"({int(sizes.min()):,}–{int(sizes.max()):,}, {int(sizes.sum()):,} pairs), "
            f"top-k {args.top_k}, N_interp {args.n_interp}, torch threads {torch.get_num_threads()}"
        )
    )
    for col in ("device", "stage", "wall (ms)", "cpu time (ms)", "wall per instance (ms)", "output"):
        table.add_column(col, justify="right" if col != "stage" else "left")

    ref_medians = None
    for device in devices:
        pts, msk = points.to(device), masks.to(device)
        refs, val = ref_c2w.to(device), valid.to(device)
        medians = geometric_median(pts, msk)
        if ref_medians is None:
            ref_medians = medians.cpu()
        err = float((medians.cpu() - ref_medians).norm(dim=1).max())
        name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
        res = interpolate_poses_batched(refs, val, medians, args.n_interp)
        rows = [
            ("geometric median (float64 Weiszfeld)", lambda: geometric_median(pts, msk), f"[{args.instances}, 3]"),
            (
                "interpolate_poses_batched",
                lambda: interpolate_poses_batched(refs, val, medians, args.n_interp),
                f"{res.poses.shape[0]} poses",
            ),
            (
                "aim_cameras (top-k references)",
                lambda: aim_cameras(refs.reshape(-1, 3, 4), medians.repeat_interleave(args.top_k, 0)),
                f"{args.instances * args.top_k} poses",
            ),
        ]
        total_wall = total_cpu = 0.0
        for stage, fn, out in rows:
            wall, cpu = timed(fn, device, args.repeats)
            if not stage.startswith("aim_cameras"):  # extra row, not part of median + interpolation
                total_wall, total_cpu = total_wall + wall, total_cpu + cpu
            table.add_row(name, stage, f"{1e3 * wall:.1f}", f"{1e3 * cpu:.1f}", f"{1e3 * wall / args.instances:.2f}", out)
        table.add_row(
            name,
            "[bold]median + interpolation[/bold]",
            f"[bold]{1e3 * total_wall:.1f}[/bold]",
            f"{1e3 * total_cpu:.1f}",
            f"{1e3 * total_wall / args.instances:.2f}",
            f"max |Δ median| vs cpu {err:.1e}",
        )
    CONSOLE.print(table)


if __name__ == "__main__":
    main()
