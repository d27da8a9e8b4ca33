"""Parity of the torch rasterizer with gsplat's CUDA kernels on random scenes (needs CUDA and gsplat).

    python benchmarks/gsplat_parity.py [--seeds 5] [--n 3000] [--width 256 --height 192]

Prints, per scene, the max abs image errors (RGB, alpha, expected depth where alpha > 0.5), the fraction of
radii that differ, and per-parameter gradient relative errors ||g_torch - g_gsplat|| / ||g_gsplat||.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from nvsmask3d.console import CONSOLE  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="random scenes per scene kind")
    parser.add_argument("--n", type=int, default=3000, help="Gaussians per scene")
    parser.add_argument("--width", type=int, default=256)
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--cameras", type=int, default=2)
    parser.add_argument("--sh-degree", type=int, default=3)
    args = parser.parse_args()
    if not torch.cuda.is_available():
        CONSOLE.print("[red]gsplat_parity needs a CUDA device (gsplat's rasterization has no CPU path).[/red]")
        sys.exit(2)

    from rich.table import Table

    from nvsmask3d.testing.gsplat_parity_check import PARAMS, compare_with_gsplat
    from nvsmask3d.testing.synthetic_scenes import box_room_scene, random_cloud_scene

    image_cols = ["rgb_max_abs", "rgb_frac_over_1e-3", "alpha_max_abs", "alpha_frac_over_1e-3", "depth_max_abs",
                  "radii_mismatch"]
    grad_cols = [f"grad_{k}" for k in (*PARAMS, "means2d")]
    title = (f"torch rasterizer vs gsplat: {args.n} Gaussians, {args.cameras} cams, {args.width}x{args.height}, "
             f"SH {args.sh_degree}, {torch.cuda.get_device_name()}")
    tables = []
    for name, cols in (("image errors (max abs, fraction of values off by > 1e-3)", image_cols),
                       ("gradient relative errors ||g_torch - g_gsplat|| / ||g_gsplat||", grad_cols)):
        table = Table(title=f"{title}\n{name}")
        table.add_column("scene", no_wrap=True)
        for c in cols:
            table.add_column(c.replace("grad_", ""), justify="right", no_wrap=True)
        tables.append((table, cols))
    worst = {c: 0.0 for c in image_cols + grad_cols}
    bg = torch.tensor([[0.1490, 0.1647, 0.2157], [1.0, 1.0, 1.0]], device="cuda")
    bg = bg.repeat((args.cameras + 1) // 2, 1)[: args.cameras]
    for kind, make in (("cloud", random_cloud_scene), ("room", box_room_scene)):
        for seed in range(args.seeds):
            scene = make(args.n, args.width, args.height, n_cams=args.cameras, sh_degree=args.sh_degree,
                         seed=seed, device="cuda")
            r = compare_with_gsplat(scene, args.width, args.height, args.sh_degree, backgrounds=bg, seed=seed)
            for table, cols in tables:
                table.add_row(f"{kind} {seed}", *(f"{r[c]:.2e}" for c in cols))
            for c in worst:
                worst[c] = max(worst[c], r[c])
    for table, cols in tables:
        table.add_row("[bold]worst[/bold]", *(f"[bold]{worst[c]:.2e}[/bold]" for c in cols))
        CONSOLE.print(table)

if __name__ == "__main__":
    main()
