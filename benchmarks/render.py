"""Rasterizer benchmark: the torch twin on CPU (time and peak memory) and, with CUDA, against gsplat.

    python benchmarks/render.py               # CPU cases, plus GPU cases when CUDA is available
    python benchmarks/render.py --runs 3 --skip-large

Each case runs in its own subprocess so that its peak RSS (``ru_maxrss``) is its own. Scenes are Gaussians on
the walls of a box room seen from inside (``nvsmask3d.testing.synthetic_scenes.box_room_scene``), SH degree 3.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from nvsmask3d.console import CONSOLE  # noqa: E402

CASES = {
    "50k@320x240": dict(n=50_000, width=320, height=240),
    "300k@640x480": dict(n=300_000, width=640, height=480),
}
PARAMS = ("means", "quats", "scales", "opacities", "colors")


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _timed(fn, device: str, runs: int, warmup: int = 1):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def worker(case: str, backend: str, device: str, runs: int) -> dict:
    """Run one case and return its numbers (called in a subprocess)."""
    from nvsmask3d.render import rasterization_torch
    from nvsmask3d.testing.synthetic_scenes import box_room_scene

    cfg = CASES[case]
    scene = box_room_scene(cfg["n"], cfg["width"], cfg["height"], sh_degree=3, seed=0, device=device)
    if backend == "gsplat":
        from gsplat import rasterization as fn
    else:
        fn = rasterization_torch
    params = {k: v.clone().requires_grad_(k in PARAMS) for k, v in scene.items()}
    kw = dict(width=cfg["width"], height=cfg["height"], sh_degree=3, packed=False)
    info = {}

    def forward():
        with torch.no_grad():
            colors, alphas, meta = fn(**params, **kw)
        info["visible"] = int((meta["radii"] > 0).sum())
        info["slabs"] = meta.get("n_slabs", "-")
        info["mean_alpha"] = float(alphas.mean())
        return colors

    def forward_backward():
        colors, alphas, _ = fn(**params, **kw)
        (colors.sum() + alphas.sum()).backward()
        for k in PARAMS:
            params[k].grad = None

    rss0 = _rss_mb()
    fwd_med, fwd_min = _timed(forward, device, runs)
    rss_fwd = _rss_mb()
    fb_med, fb_min = _timed(forward_backward, device, runs)
    rss_fb = _rss_mb()
    return dict(
        case=case,
        backend=backend,
        device=device,
        threads=torch.get_num_threads(),
        fwd_med=fwd_med,
        fwd_min=fwd_min,
        fb_med=fb_med,
        fb_min=fb_min,
        rss_base_mb=rss0,
        rss_fwd_mb=rss_fwd,
        rss_fb_mb=rss_fb,
        gpu_peak_mb=torch.cuda.max_memory_allocated() / 2**20 if device == "cuda" else None,
        **info,
    )


def run_case(case: str, backend: str, device: str, runs: int) -> dict:
    cmd = [sys.executable, __file__, "--worker", case, backend, device, "--runs", str(runs)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=os.environ.copy())
    if proc.returncode != 0:
        CONSOLE.print(f"[red]{case} {backend} {device} failed[/red]\n{proc.stderr[-3000:]}")
        return dict(case=case, backend=backend, device=device, error=proc.stderr.strip().splitlines()[-1:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5, help="timed runs per measurement (after one warm-up)")
    parser.add_argument("--skip-large", action="store_true", help="skip the 300k @ 640x480 case")
    parser.add_argument(
        "--device", choices=["all", "cpu", "cuda"], default="all", help="which cases to run (cuda: gsplat and ours)"
    )
    parser.add_argument("--worker", nargs=3, metavar=("CASE", "BACKEND", "DEVICE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        case, backend, device = args.worker
        print(json.dumps(worker(case, backend, device, args.runs)))
        return

    from rich.table import Table

    cases = [c for c in CASES if not (args.skip_large and c.startswith("300k"))]
    plan = [(c, "torch", "cpu") for c in cases] if args.device in ("all", "cpu") else []
    if torch.cuda.is_available() and args.device in ("all", "cuda"):
        for c in cases:
            plan += [(c, "gsplat", "cuda"), (c, "torch", "cuda")]
    rows = []
    for case, backend, device in plan:
        CONSOLE.log(f"running {case} {backend} on {device} ...")
        rows.append(run_case(case, backend, device, args.runs))

    device_name = torch.cuda.get_device_name() if torch.cuda.is_available() else "no CUDA"
    table = Table(
        title=f"Gaussian rasterization, SH 3, box room: median (min) seconds of {args.runs} runs after a warm-up, "
        f"peak RSS; {os.cpu_count()} CPU cores, {device_name}"
    )
    for col in ("case", "backend", "thr", "visible", "slabs", "fwd s", "fwd+bwd s", "RSS base/fwd/f+b MB", "GPU MB"):
        table.add_column(col, justify="right", no_wrap=True)
    for r in rows:
        label = f"{r['backend']} {r['device']}"
        if "error" in r:
            table.add_row(r["case"], label, *(["error"] + [""] * 6))
            continue
        table.add_row(
            r["case"],
            label,
            str(r["threads"]),
            str(r["visible"]),
            str(r["slabs"]),
            f"{r['fwd_med']:.4f} ({r['fwd_min']:.4f})",
            f"{r['fb_med']:.4f} ({r['fb_min']:.4f})",
            f"{r['rss_base_mb']:.0f}/{r['rss_fwd_mb']:.0f}/{r['rss_fb_mb']:.0f}",
            "-" if r["gpu_peak_mb"] is None else f"{r['gpu_peak_mb']:.0f}",
        )
    CONSOLE.print(table)
    CONSOLE.print(f"load average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
