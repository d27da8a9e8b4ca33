"""Benchmark: every stage of the object-centric views on a Replica-sized scene, or on the demo scene.

Synthetic scene (default): the room of ``benchmarks/visibility.py`` (1M points on its surfaces, 200 cameras at
1200x680 with exact ray-cast depth, 100 proposals of 2k-50k points), one Gaussian per point (1 cm, opacity 0.8,
random colours) rendered by the model's rasterizer (gsplat on CUDA, the torch reference otherwise). Times, per
device: visibility scores + top-k, geometric medians, interpolated poses, and segmented-Gaussian prompt building
(renders of each object at every interpolated pose, masks, crops; with ``--drop-occluded-views`` also the
full-scene occlusion renders). Prints a rich table.

    python benchmarks/views.py [--devices cpu cuda] [--prompt-proposals 100] [--n-interp 1] [--top-k 15]
                               [--drop-occluded-views] [--group-views 64]

The prompts are also built group by group as the streamed evaluation builds them (``iter_view_prompts``, each
group's prompts freed before the next): its time and, on CUDA, the peak GPU memory of each way and the host
syncs of the streamed one (``torch.cuda.set_sync_debug_mode``).

On CPU, prompt building at 1200x680 with 1M Gaussians takes seconds per proposal: ``--prompt-proposals`` limits
how many proposals it is timed on (the table says how many).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))

from visibility import _cameras, _proposals, _ray_cast_depth, _surface_points  # noqa: E402

from nvsmask3d.console import CONSOLE  # noqa: E402
from nvsmask3d.datasets.registry import get_profile
from nvsmask3d.nvs.cameras import geometric_median, interpolate_poses_batched  # noqa: E402
from nvsmask3d.nvs.prompts import SEGMENTED_BACKGROUND, PromptConfig  # noqa: E402
from nvsmask3d.nvs.views import SceneCameras, ViewsConfig, build_view_prompts, iter_view_prompts  # noqa: E402
from nvsmask3d.nvs.visibility import VisibilityConfig, top_k_views, visibility_scores  # noqa: E402
from nvsmask3d.render import get_rasterizer  # noqa: E402
from nvsmask3d.render.projection import world_to_camera  # noqa: E402


class SplatRenderer:
    """The views stage's RenderFn over fixed Gaussians (one per point), like the model's render_poses."""

    def __init__(self, points: torch.Tensor, colors: torch.Tensor, scale: float = 0.01) -> None:
        n = points.shape[0]
        self.means = points
        self.quats = torch.zeros(n, 4, device=points.device)
        self.quats[:, 0] = 1
        self.scales = torch.full((n, 3), scale, device=points.device)
        self.opacities = torch.full((n,), 0.8, device=points.device)
        self.colors = colors
        self.raster = get_rasterizer("auto" if points.is_cuda else "torch")

    @torch.no_grad()
    def __call__(self, c2w, K, W, H, mask=None, /, *, depth_only=False):
        sel = slice(None) if mask is None else mask
        viewmats = world_to_camera(c2w)
        render, alpha, _ = self.raster(
            means=self.means[sel], quats=self.quats[sel], scales=self.scales[sel], opacities=self.opacities[sel],
            colors=self.colors[sel], viewmats=viewmats, Ks=K, width=W, height=H,
            render_mode="ED" if depth_only else "RGB+ED", packed=False,
        )
        out = {"depth": torch.where(alpha > 0, render[..., -1:], torch.zeros_like(alpha)), "alpha": alpha}
        if not depth_only:
            bg = torch.tensor(SEGMENTED_BACKGROUND, device=c2w.device)
            out["rgb"] = (render[..., :3] + (1 - alpha) * bg).clamp(0, 1)
        return out


def _time(fn, dev):
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    t0 = time.perf_counter()
    out = fn()
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--cameras", type=int, default=200)
    ap.add_argument("--width", type=int, default=1200)
    ap.add_argument("--height", type=int, default=680)
    ap.add_argument("--proposals", type=int, default=100)
    replica = get_profile("replica").defaults  # the paper's Replica settings, from the dataset's profile
    ap.add_argument("--top-k", type=int, default=replica.top_k)
    ap.add_argument("--delta", type=float, default=replica.depth_tolerance)
    ap.add_argument("--n-interp", type=int, default=1)
    ap.add_argument("--prompt-proposals", type=int, default=None, help="default: all on CUDA, 3 on CPU")
    ap.add_argument("--devices", nargs="+", default=None)
    ap.add_argument("--drop-occluded-views", action="store_true",
                    help="occlusion-aware masks and drops of interpolated views (full-scene depth renders)")
    ap.add_argument("--group-views", type=int, default=ViewsConfig.group_views,
                    help="interpolated views per group of proposals (the batched path)")
    args = ap.parse_args()
    g = torch.Generator().manual_seed(0)
    CONSOLE.print("building the synthetic scene ...")
    points = _surface_points(args.points, g)
    c2w, K = _cameras(args.cameras, args.width, args.height, g)
    depth = _ray_cast_depth(c2w, K, args.width, args.height)
    masks = _proposals(points, args.proposals, 2_000, 50_000, g)
    colors = torch.rand(args.points, 3, generator=g)
    images = (torch.rand(args.cameras, args.height, args.width, 3, generator=g) * 255).to(torch.uint8)
    devices = args.devices or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    table = Table(title=f"Object-centric views: {args.points:,} points, {args.cameras} cameras at "
                  f"{args.width}x{args.height}, {args.proposals} proposals, top-k {args.top_k}, "
                  f"N_interp {args.n_interp}"
                  + (", occluded views dropped" if args.drop_occluded_views else ""))
    for col in ("device", "stage", "time", "per proposal", "notes"):
        table.add_column(col)
    for name in devices:
        dev = torch.device(name)
        pts, m = points.to(dev), masks.to(dev)
        scene = SceneCameras(pts, c2w.to(dev), K.to(dev), (args.width, args.height), depth.to(dev))
        config = ViewsConfig(visibility=VisibilityConfig(delta=args.delta, top_k=args.top_k), n_interp=args.n_interp,
                             prompts=PromptConfig(kind="segmented-gaussian",
                                                  drop_occluded_views=args.drop_occluded_views),
                             group_views=args.group_views)
        scores, t_vis = _time(
            lambda: visibility_scores(pts, m, scene.c2w, scene.K, scene.image_size, scene.depth, args.delta), dev
        )
        top, t_top = _time(lambda: top_k_views(scores, args.top_k), dev)
        med, t_med = _time(lambda: geometric_median(pts, m), dev)
        ref = scene.c2w[top.views.clamp_min(0)]
        interp, t_int = _time(lambda: interpolate_poses_batched(ref, top.valid, med, args.n_interp), dev)
        M = args.proposals
        table.add_row(name, "visibility + top-k", f"{t_vis + t_top:.2f} s", f"{(t_vis + t_top) / M * 1e3:.1f} ms", "")
        table.add_row(name, "geometric median", f"{t_med:.3f} s", f"{t_med / M * 1e3:.2f} ms", "")
        table.add_row(name, "interpolation", f"{t_int * 1e3:.1f} ms", f"{t_int / M * 1e3:.3f} ms",
                      f"{interp.poses.shape[0]} poses")
        n_prompt = args.prompt_proposals or (M if dev.type == "cuda" else 3)
        from nvsmask3d.nvs.views import ObjectViews

        keep = torch.arange(n_prompt, device=dev)
        sub_rows = interp.instance < n_prompt
        sub_interp = type(interp)(*(t[sub_rows] for t in interp))
        views = ObjectViews(scores[keep], type(top)(top.views[keep], top.valid[keep]), med[keep], sub_interp,
                            scene.K[top.views.clamp_min(0)[sub_interp.instance, sub_interp.ref_index]])
        renderer = SplatRenderer(pts, colors.to(dev))
        args_ = (scene, m[keep], views, renderer, lambda c: images[c], config)
        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats(dev)
        batch, t_prompt = _time(lambda: build_view_prompts(*args_, progress=False), dev)
        n_prompts = len(batch)
        del batch
        table.add_row(name, "prompts (render + masks + crops)", f"{t_prompt:.2f} s",
                      f"{t_prompt / n_prompt * 1e3:.0f} ms", f"{n_prompt} proposals, {n_prompts} prompts")
        if dev.type == "cuda":
            table.add_row(name, "peak GPU memory, all prompts held",
                          f"{torch.cuda.max_memory_allocated(dev) / 2**30:.2f} GiB", "", "")
            torch.cuda.reset_peak_memory_stats(dev)

        def streamed():
            groups = 0
            for group in iter_view_prompts(*args_, progress=False):
                groups += 1
                del group
            return groups

        syncs = []
        if dev.type == "cuda":
            import warnings

            torch.cuda.set_sync_debug_mode("warn")
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                groups, t_stream = _time(streamed, dev)
            torch.cuda.set_sync_debug_mode("default")
            syncs = [w for w in caught if "synchroniz" in str(w.message)]
        else:
            groups, t_stream = _time(streamed, dev)
        table.add_row(name, "prompts, group by group (streamed)", f"{t_stream:.2f} s",
                      f"{t_stream / n_prompt * 1e3:.0f} ms",
                      f"{groups} groups" + (f", {len(syncs)} host syncs" if dev.type == "cuda" else ""))
        if dev.type == "cuda":
            table.add_row(name, "peak GPU memory, one group held",
                          f"{torch.cuda.max_memory_allocated(dev) / 2**30:.2f} GiB", "", "")
    CONSOLE.print(table)


if __name__ == "__main__":
    main()
