"""Benchmark: where the time of one nvsmask3d training step goes (CUDA), on replica_scale's synthetic scene.

Builds nerfstudio's Trainer for the scene (as ``ns-train nvsmask3d`` does) and times, after warm-up, at full SH
degree (step >= 3000):

- the parts of a step in isolation: the datamanager's ``next_train``; gsplat's own forward+backward with the
  model's parameters (the floor of a step); the L1+SSIM loss forward+backward; the optimizer step over the
  ~56 M parameters (as configured, and foreach vs fused Adam); ``zero_grad``;
- cumulative parts of ``train_iteration`` (next_train; + forward; + loss and metrics; + backward; + optimizer);
- the whole ``train_iteration`` and the trainer's own loop (writer, callbacks) over the same steps;
- host syncs per step (``torch.cuda.set_sync_debug_mode``) and the GPU's kernel time per step (torch profiler),
  whose difference from the wall time is the time the GPU waits for the host.

    python benchmarks/train_step.py [--out DIR] [--iters 100] [--json FILE] [--variants]

``--variants``: also time ``train_iteration`` with the old image loss (autograd through pytorch_msssim's stacked
SSIM), then the fused one eagerly, then compiled, and report the before/after of each and its host syncs per step.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from replica_scale import SCENE, build_synthetic_scene  # noqa: E402

from nvsmask3d.console import CONSOLE  # noqa: E402
from nvsmask3d.testing.cuda_syncs import cuda_syncs  # noqa: E402


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def timed(fn: Callable[[int], object], iters: int, start: int, warmup: int = 5) -> float:
    """ms per call of fn(step) over ``iters`` calls (synchronised at both ends, not in between)."""
    for i in range(warmup):
        fn(start + i)
    _sync()
    t = time.perf_counter()
    for i in range(iters):
        fn(start + warmup + i)
    _sync()
    return (time.perf_counter() - t) / iters * 1e3


def sync_origins(fn: Callable[[], object]) -> Optional[List[str]]:
    """``file:line`` of every host-device synchronisation torch reports during one call of fn (None without CUDA).
    gsplat 1.4.0's own (the intersection count of ``isect_tiles``, the ``torch.inverse`` of its SH directions) are
    under its package folder."""
    if not torch.cuda.is_available():
        return None
    return [f"{file}:{line}" for file, line in cuda_syncs(fn)]


def count_syncs(fn: Callable[[], object]) -> int:
    """Host-device synchronisations torch reports during one call of fn (-1 without CUDA)."""
    found = sync_origins(fn)
    return -1 if found is None else len(found)


def gpu_kernel_ms(fn: Callable[[int], object], start: int, steps: int = 10) -> Dict:
    """Summed GPU time per call and the top kernels (torch profiler).

    Each kernel is counted once. In ``key_averages()`` a kernel's time appears twice: in the row of the kernel
    itself (a device event, ``device_type`` CUDA) and in the ``self_device_time_total`` of the CPU op that launched
    it (a CPU op's "self" device time is the time of the kernels it launched directly). Summing every row, as this
    function did, counted most kernels twice; only the device rows (kernels, memcpys, memsets) are summed now."""
    from torch.autograd import DeviceType
    from torch.profiler import ProfilerActivity, profile

    cuda = torch.cuda.is_available()
    _sync()
    with profile(activities=[ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])) as prof:
        for i in range(steps):
            fn(start + i)
        _sync()
    rows = []
    total = 0.0
    for e in prof.key_averages():
        if getattr(e, "device_type", None) != DeviceType.CUDA:
            continue  # a CPU op: its device time is that of its kernels, which have rows of their own
        t = getattr(e, "self_device_time_total", None)
        if t is None:
            t = getattr(e, "self_cuda_time_total", 0.0)
        if t > 0:
            rows.append((e.key, t / steps / 1e3, e.count // steps))
            total += t
    rows.sort(key=lambda r: -r[1])
    return {"kernel_ms_per_step": total / steps / 1e3, "top": rows[:25],
            "table": prof.key_averages().table(sort_by="self_cuda_time_total" if cuda else "self_cpu_time_total",
                                               row_limit=30, max_name_column_width=60)}


def old_image_loss(model) -> Callable:
    """The image loss before the fused one: splatfacto's L1 + pytorch_msssim's SSIM (stacked filterings) through
    autograd (the model's own ``autograd_image_loss``), called as ``model.image_loss(pred, gt)``."""
    return model.autograd_image_loss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("/tmp/nvsmask3d_bench"))
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--width", type=int, default=1200)
    ap.add_argument("--height", type=int, default=680)
    ap.add_argument("--proposals", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--variants", action="store_true", help="time cumulative changes to the step")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--device", default=None, help="default: cuda when available (cpu: a smoke run, torch rasterizer)")
    args = ap.parse_args()
    dev = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    root = args.out / "data"
    build_synthetic_scene(root, args, dev)

    from nerfstudio.engine.callbacks import TrainingCallbackLocation

    from nvsmask3d.train_run import build_trainer_config

    config = build_trainer_config(root, SCENE, args.out / "runs", 100_000, device_type=dev.type, timestamp="step")
    torch.manual_seed(0)
    config.save_config()
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    pipe, model, dm = trainer.pipeline, trainer.pipeline.model, trainer.pipeline.datamanager
    pipe.train()
    S = 3000  # full SH degree from here on (sh_degree_interval 1000)
    for cb in trainer.callbacks:
        cb.run_callback_at_location(S, location=TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)
    model.step = S
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "CPU"
    res: Dict = {"device": name, "num_gaussians": model.num_points,
                 "image": [args.width, args.height]}

    def step_cb(step: int) -> None:
        model.step = step

    # ---- parts in isolation
    res["next_train_ms"] = timed(lambda s: dm.next_train(s), args.iters, S)
    camera, batch = dm.next_train(S)

    def fwd(s):
        step_cb(s)
        return model.get_outputs(camera)

    def fwd_loss(s):
        step_cb(s)
        out = model.get_outputs(camera)
        metrics = model.get_metrics_dict(out, batch)
        return model.get_loss_dict(out, batch, metrics)

    def fwd_loss_bwd(s):
        loss = sum(fwd_loss(s).values())
        loss.backward()

    res["cum_next_train_ms"] = res["next_train_ms"]
    res["cum_forward_ms"] = timed(fwd, args.iters, S)
    res["cum_loss_ms"] = timed(fwd_loss, args.iters, S)
    res["cum_backward_ms"] = timed(fwd_loss_bwd, args.iters, S)
    trainer.optimizers.zero_grad_all()

    # gsplat's own forward+backward on the model's parameters (colours as the model builds them)
    from nvsmask3d.render.projection import world_to_camera

    rasterize = model.rasterize_fn  # gsplat on CUDA

    p = model.gauss_params
    leaves = {k: p[k].detach().clone().requires_grad_(k != "means") for k in p}
    c2w = camera.camera_to_worlds.reshape(-1, 3, 4)[:1]
    K = camera.get_intrinsics_matrices().reshape(-1, 3, 3)[:1].to(dev)
    W, H = int(camera.width.item()), int(camera.height.item())
    viewmat = world_to_camera(c2w.to(dev))

    def gsplat_fb(_s, **extra):
        colors = torch.cat((leaves["features_dc"][:, None, :], leaves["features_rest"]), dim=1)
        kw = dict(packed=False, sh_degree=3, tile_size=model.config.tile_size)
        kw.update(extra)
        rgb, alpha, _ = rasterize(
            means=leaves["means"], quats=leaves["quats"], scales=torch.exp(leaves["scales"]),
            opacities=torch.sigmoid(leaves["opacities"]).squeeze(-1), colors=colors, viewmats=viewmat, Ks=K,
            width=W, height=H, near_plane=0.01, far_plane=1e10, render_mode="RGB",
            rasterize_mode=model.config.rasterize_mode, **kw)
        (rgb.sum() + alpha.sum()).backward()
        for v in leaves.values():
            v.grad = None

    def gsplat_fwd(_s):
        with torch.no_grad():
            colors = torch.cat((leaves["features_dc"][:, None, :], leaves["features_rest"]), dim=1)
            return rasterize(
                means=leaves["means"], quats=leaves["quats"], scales=torch.exp(leaves["scales"]),
                opacities=torch.sigmoid(leaves["opacities"]).squeeze(-1), colors=colors, viewmats=viewmat, Ks=K,
                width=W, height=H, packed=False, near_plane=0.01, far_plane=1e10, render_mode="RGB", sh_degree=3,
                rasterize_mode=model.config.rasterize_mode, tile_size=model.config.tile_size)

    res["gsplat_fwd_bwd_ms"] = timed(gsplat_fb, args.iters, S)
    res["gsplat_fwd_ms"] = timed(gsplat_fwd, args.iters, S)
    if dev.type == "cuda":  # the same render with other gsplat settings (same image up to float rounding)
        for tile in (16, 32):
            res[f"gsplat_fwd_bwd_tile{tile}_ms"] = timed(lambda s: gsplat_fb(s, tile_size=tile), args.iters, S)
        res["gsplat_fwd_bwd_packed_ms"] = timed(lambda s: gsplat_fb(s, packed=True), args.iters, S)
        res["gsplat_fwd_bwd_sh0_ms"] = timed(lambda s: gsplat_fb(s, sh_degree=0), args.iters, S)
    _, _, info = gsplat_fwd(0)
    res["n_isects"] = int(info["isect_ids"].numel()) if "isect_ids" in info else None
    res["visible_gaussians"] = int((info["radii"] > 0).sum()) if "radii" in info else None

    # the loss alone: the old one (autograd through the stacked SSIM), the fused one eager and compiled
    from nvsmask3d.render.image_loss import L1SSIMLoss

    pred = model.get_outputs(camera)["rgb"].detach().requires_grad_(True)
    gt = model.get_gt_img(batch["image"])
    losses = {"old": old_image_loss(model), "fused_eager": L1SSIMLoss(model.config.ssim_lambda, compile=False),
              "fused_compiled": L1SSIMLoss(model.config.ssim_lambda, compile=True, notice=CONSOLE.print)}
    _sync()
    t = time.perf_counter()
    losses["fused_compiled"](pred, gt).backward()  # compiles (cached by inductor across runs)
    _sync()
    res["loss_compile_s"] = time.perf_counter() - t
    for name, loss_fn in losses.items():
        def loss_only(_s, loss_fn=loss_fn):
            loss_fn(pred, gt).backward()
            pred.grad = None

        res[f"loss_{name}_fwd_bwd_ms"] = timed(loss_only, args.iters, S)
        res[f"loss_{name}_syncs"] = count_syncs(lambda loss_fn=loss_fn: loss_only(0))

    # optimizers: as configured, then foreach vs fused on copies
    fwd_loss_bwd(S)
    res["optimizer_configured_ms"] = timed(lambda s: trainer.optimizers.optimizer_step_all(), args.iters, S)
    res["zero_grad_ms"] = timed(lambda s: trainer.optimizers.zero_grad_all(), args.iters, S)
    for mode in ("foreach", "fused"):
        params = [p[k].detach().clone().requires_grad_(True) for k in model.get_gaussian_param_groups()]
        for q in params:
            q.grad = torch.randn_like(q) * 1e-3
        opts = [torch.optim.Adam([q], lr=1e-3, eps=1e-15, **{mode: True}) for q in params]
        res[f"adam_{mode}_ms"] = timed(lambda s: [o.step() for o in opts], args.iters, S)  # noqa: F821 (deleted after the loop body)
        del params, opts
    res["params"] = sum(q.numel() for g in model.get_gaussian_param_groups().values() for q in g)

    CONSOLE.log("parts: " + ", ".join(f"{k} {v:.3f}" for k, v in res.items() if isinstance(v, float)))
    # ---- the whole iteration and the trainer's loop
    res["train_iteration_ms"] = timed(trainer.train_iteration, args.iters, S)
    origins = sync_origins(lambda: trainer.train_iteration(S))
    res["syncs_per_iteration"] = -1 if origins is None else len(origins)
    if origins is not None:
        import gsplat

        res["sync_origins"] = origins
        res["syncs_outside_gsplat"] = sum(not o.startswith(str(Path(gsplat.__file__).parent)) for o in origins)
    prof = gpu_kernel_ms(trainer.train_iteration, S)
    print(prof["table"])
    res["gpu_kernel_ms_per_iteration"] = prof["kernel_ms_per_step"]
    CONSOLE.log(f"train_iteration {res['train_iteration_ms']:.3f} ms, GPU kernels {prof['kernel_ms_per_step']:.3f} "
                f"ms/step, {res['syncs_per_iteration']} host syncs per step")
    res["top_kernels"] = prof["top"]

    def loop(n: int) -> float:
        trainer._start_step = S
        trainer.config.max_num_iterations = n
        save = trainer.save_checkpoint
        trainer.save_checkpoint = lambda step: None
        try:
            _sync()
            t = time.perf_counter()
            trainer.train()
            _sync()
            return (time.perf_counter() - t) / n * 1e3
        finally:
            trainer.save_checkpoint = save

    res["trainer_loop_ms"] = loop(args.iters)
    t = time.perf_counter()
    trainer.save_checkpoint(S)
    res["checkpoint_save_s"] = time.perf_counter() - t

    # ---- cumulative changes
    if args.variants:
        res["variants"] = run_variants(trainer, args.iters, S)

    rows = [(k, v) for k, v in res.items() if isinstance(v, float)]
    from rich.table import Table

    table = Table(title=f"training step on {res['device']}: {res['num_gaussians']} Gaussians, "
                        f"{args.width}x{args.height}, {res.get('visible_gaussians')} visible, "
                        f"{res.get('n_isects')} tile intersections")
    table.add_column("part")
    table.add_column("value", justify="right")
    for k, v in rows:
        table.add_row(k, f"{v:.3f}")
    table.add_row("syncs_per_iteration", str(res["syncs_per_iteration"]))
    if "syncs_outside_gsplat" in res:
        table.add_row("syncs outside gsplat", str(res["syncs_outside_gsplat"]))
    for name, before, after in res.get("variants", []):
        table.add_row(f"variant: {name}", f"{before:.3f} -> {after:.3f} ms")
    CONSOLE.print(table)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1, default=str))


def run_variants(trainer, iters: int, start: int) -> List:
    """The image loss in ``train_iteration``: old (autograd through the stacked SSIM) -> fused eager -> fused compiled,
    each timed before/after (ms/step), with the host syncs per step of each."""
    from nvsmask3d.render.image_loss import L1SSIMLoss

    model = trainer.pipeline.model
    configured = model.image_loss
    out = []
    model.image_loss = old_image_loss(model)
    before = timed(trainer.train_iteration, iters, start)
    CONSOLE.log(f"old loss: {before:.3f} ms/step, {count_syncs(lambda: trainer.train_iteration(start))} syncs/step")

    def record(name: str) -> None:
        nonlocal before
        after = timed(trainer.train_iteration, iters, start)
        out.append((name, before, after))
        CONSOLE.log(f"{name}: {before:.3f} -> {after:.3f} ms/step, "
                    f"{count_syncs(lambda: trainer.train_iteration(start))} syncs/step")
        before = after

    model.image_loss = L1SSIMLoss(model.config.ssim_lambda, compile=False)
    record("fused loss (eager)")
    model.image_loss = L1SSIMLoss(model.config.ssim_lambda, compile=True, notice=CONSOLE.print)
    trainer.train_iteration(start)  # compiles
    record("fused loss (compiled)")
    model.image_loss = configured
    return out


if __name__ == "__main__":
    main()
