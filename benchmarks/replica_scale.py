"""Benchmark: NVSMask3D end to end, stage by stage, on a synthetic Replica-sized scene (GPU) or the demo (CPU).

Synthetic scene (default): the room of ``benchmarks/visibility.py`` written in the OpenYOLO3D Replica layout, so the
real dataparser, trainer and evaluation read it: 1M points on its surfaces (the mesh's vertices, with a procedural
texture), 200 frames at 1200x680 ray cast with that texture (JPEG) and exact depth (16-bit PNG), 100 proposals of
2k-50k points (spatial patches) and ground truth made of them (Replica classes). Nothing is downloaded.

Stages timed, each next to a floor (the time the stage would take at the card's measured peak):
- training: ``ns-train nvsmask3d``'s Trainer (gsplat on CUDA), 10k steps; floor: the bytes of one step (parameters,
  gradients and Adam moments read and written, ~9 x 236 bytes per Gaussian) over the measured copy bandwidth;
- load: the trained scene's cameras and sensor depth (``trained_scene_from_pipeline``);
- visibility (scores + top-k) and cameras (geometric medians + interpolated poses);
- prompts: reference masks, full-scene and object renders at every interpolated pose, crops; floor: the bytes of
  the renders (Gaussians read, pixels written) over the bandwidth;
- CLIP: image tower at the real size (ViT-L-14-336) with RANDOM weights; floor: FLOPs per image x images over
  the measured fp16 matmul rate;
- fusion (WFB), labels (text features + argmax), AP (ScanNet protocol).

    python benchmarks/replica_scale.py [--out DIR] [--steps 10000] [--paths batched one-by-one] [--json FILE]
                                       [--eval-interval 8] [--train-only] [--profile]
    python benchmarks/replica_scale.py --demo [--steps 500]        # the demo scene (the CPU numbers)

Random CLIP weights make the labels (and AP) meaningless; the times are what a real run takes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))

from clip import ACTIVATIONS, analytic_vit_flops, matmul_tflops, tower_config  # noqa: E402
from visibility import _cameras, _ray_cast_depth, _surface_points, _sync  # noqa: E402

import nvsmask3d.eval.labelling as labelling_mod  # noqa: E402
import nvsmask3d.nvs.views as views_mod  # noqa: E402
from nvsmask3d.console import CONSOLE  # noqa: E402
from nvsmask3d.datasets.registry import get_class_list, get_profile  # noqa: E402
from nvsmask3d.demo import writer  # noqa: E402
from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene  # noqa: E402
from nvsmask3d.eval.labelling import evaluate_scene, score_results  # noqa: E402
from nvsmask3d.features.clip import build_encoder  # noqa: E402
from nvsmask3d.scene import trained_scene_from_pipeline  # noqa: E402
from nvsmask3d.settings.eval_options import EvalConfig  # noqa: E402
from nvsmask3d.train_run import build_trainer_config  # noqa: E402

SCENE = "synthetic"
BYTES_PER_GAUSSIAN = 4 * (3 + 4 + 3 + 1 + 48)  # means, quats, scales, opacity, SH degree 3 (float32)


# ----------------------------------------------------------------------------------------------- floors
def copy_bandwidth(dev: torch.device) -> float:
    """Measured device-to-device copy rate in bytes/s (bytes read + written)."""
    n = (1 << 28) if dev.type == "cuda" else (1 << 25)  # 1 GiB / 128 MiB of float32
    a = torch.empty(n, device=dev)
    b = torch.empty_like(a)
    for _ in range(2):
        b.copy_(a)
    _sync(dev)
    reps = 10 if dev.type == "cuda" else 3
    t = time.perf_counter()
    for _ in range(reps):
        b.copy_(a)
    _sync(dev)
    return 2 * a.numel() * 4 * reps / (time.perf_counter() - t)


def matmul_rate(dev: torch.device) -> float:
    """Measured dense matmul rate in FLOP/s: fp16 on CUDA, fp32 on CPU (benchmarks/clip.py's measurement)."""
    if dev.type == "cuda":
        return matmul_tflops(dev, torch.float16, 8192, iters=10) * 1e12
    return matmul_tflops(dev, torch.float32, 1024, iters=5) * 1e12


def clip_flops_per_image(model: str) -> float:
    """Matmul FLOPs of the image tower per image (analytic, as benchmarks/clip.py)."""
    import open_clip

    return analytic_vit_flops(open_clip.get_model_config(model))


# ----------------------------------------------------------------------------------------------- scene
def _texture(p: torch.Tensor) -> torch.Tensor:
    """[..., 3] colours 0..1 of world points: smooth colour waves plus a 25 cm checker."""
    f = torch.tensor([[1.3, 0.7, 0.9], [0.5, 1.7, 1.1], [0.8, 0.6, 1.9]], device=p.device)
    phase = torch.tensor([0.0, 2.0, 4.0], device=p.device)
    smooth = 0.5 + 0.3 * torch.sin(2 * math.pi * p @ f.T + phase)
    checker = (torch.floor(4 * p).sum(-1) % 2)[..., None]
    return (smooth * (0.8 + 0.2 * checker)).clamp(0, 1)


def proposal_indices(points: torch.Tensor, m: int, lo: int, hi: int, g: torch.Generator,
                     dev: torch.device) -> List[torch.Tensor]:
    """Each of ``m`` proposals as the indices (CPU, int64) of the n nearest points (n uniform in [lo, hi]) to a
    random point: the sets of ``benchmarks/visibility.py``'s ``_proposals`` (same draws), computed on ``dev`` a
    block of proposals at a time (at most ~1 GiB of distances), without an [m, N] mask."""
    n = points.shape[0]
    sizes = torch.randint(lo, hi + 1, (m,), generator=g)
    centres = points[torch.randint(0, n, (m,), generator=g)]
    pts = points.to(dev)
    block = max(1, min(m, (1 << 26) // max(n, 1)))
    out: List[torch.Tensor] = []
    for b in range(0, m, block):
        c = centres[b : b + block].to(dev)
        d = (pts[None] - c[:, None]).square().sum(-1)
        k = int(sizes[b : b + block].max())
        nearest = torch.topk(d, k, dim=1, largest=False, sorted=True).indices.cpu()
        out.extend(nearest[i, : int(sizes[b + i])] for i in range(nearest.shape[0]))
    return out


def _write_frame(scene_dir: Path, i: int, pose: np.ndarray, rgb: np.ndarray, depth: np.ndarray) -> None:
    (scene_dir / "poses" / f"{i}.txt").write_text(writer.matrix_text(pose))
    writer.write_jpeg(scene_dir / "color" / f"{i}.jpg", rgb, 95)
    writer.write_depth_png(scene_dir / "depth" / f"{i}.png", depth)


def build_synthetic_scene(root: Path, args, dev: torch.device) -> None:
    """Write the synthetic scene (OpenYOLO3D layout) under ``root`` unless the same one is there already.

    Memory-bounded at the scale row (3M points, 1000 frames at 1200x680, 1000 proposals): proposals are index
    lists until the one [N, M] mask array the proposal file holds (N*M bytes: 3 GB there), frames are ray cast 8
    at a time on ``dev`` and encoded (JPEG, 16-bit PNG) by a thread pool while the next 8 are cast."""
    spec = {k: getattr(args, k) for k in ("points", "frames", "width", "height", "proposals", "seed")}
    stamp = root / SCENE / "benchmark_scene.json"
    if stamp.exists() and json.loads(stamp.read_text()) == spec:
        CONSOLE.log(f"scene: reusing {root / SCENE}")
        return
    t0 = time.perf_counter()
    g = torch.Generator().manual_seed(args.seed)
    points = _surface_points(args.points, g)
    c2w, K = _cameras(args.frames, args.width, args.height, g)
    hi = max(1, min(50_000, args.points // 4))
    indices = proposal_indices(points, args.proposals, min(2_000, hi), hi, g, dev)
    t_prop = time.perf_counter() - t0
    scene_dir = root / SCENE
    for sub in ("color", "depth", "poses"):
        (scene_dir / sub).mkdir(parents=True, exist_ok=True)
    (root / "ground_truth").mkdir(parents=True, exist_ok=True)
    (root / "replica_masks").mkdir(parents=True, exist_ok=True)
    colours = (_texture(points) * 255).round().to(torch.uint8).numpy()
    writer.write_ply(scene_dir / f"{SCENE}_mesh.ply", points.numpy(), colours, np.zeros((0, 3), dtype=np.int32))
    K4 = np.eye(4)
    K4[:3, :3] = K[0].double().numpy()
    (scene_dir / "intrinsics.txt").write_text(writer.matrix_text(K4))
    # Ground truth: each patch an instance (points in several patches go to the first), Replica eval classes.
    classes = get_class_list("replica")
    owner = torch.full((args.points,), -1, dtype=torch.long)
    for m in range(len(indices) - 1, -1, -1):
        owner[indices[m]] = m
    label = torch.as_tensor(classes.eval_ids)[torch.arange(len(indices)) % len(classes.eval_ids)]
    gt = torch.where(owner >= 0, label[owner.clamp_min(0)] * 1000 + owner.clamp_min(0) + 1, torch.zeros_like(owner))
    writer.write_ground_truth(root / "ground_truth" / f"{SCENE}.txt", gt.numpy())
    scores = torch.rand(len(indices), generator=g)
    masks = np.zeros((args.points, len(indices)), dtype=bool)  # [N, M], as the file holds it
    for m, idx in enumerate(indices):
        masks[idx.numpy(), m] = True
    writer.write_proposals(root / "replica_masks" / f"{SCENE}.pt", masks, scores.numpy())
    del masks
    t_static = time.perf_counter() - t0
    # Frames: OpenCV camera-to-world poses, ray-cast texture and depth; encoding in threads (cv2 releases the GIL).
    flip = torch.tensor([1.0, -1.0, -1.0, 1.0])
    workers = max(1, min(16, os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = []
        for lo in range(0, args.frames, 8):
            hi_f = min(args.frames, lo + 8)
            depth, hits = _ray_cast_depth(c2w[lo:hi_f].to(dev), K[lo:hi_f].to(dev), args.width, args.height,
                                          return_points=True)
            rgb = (_texture(hits) * 255).round().to(torch.uint8).cpu().numpy()
            depth = depth.cpu().numpy()
            del hits
            for f in pending:
                f.result()  # at most one block of frames waits in memory
            pending = []
            for j, i in enumerate(range(lo, hi_f)):
                pose = np.eye(4)
                pose[:3, :4] = (c2w[i] * flip).double().numpy()
                pending.append(pool.submit(_write_frame, scene_dir, i, pose, rgb[j], depth[j]))
        for f in pending:
            f.result()
    stamp.write_text(json.dumps(spec))
    total = time.perf_counter() - t0
    CONSOLE.log(f"scene: {args.points} points, {args.frames} frames {args.width}x{args.height}, "
                f"{args.proposals} proposals written in {total:.1f} s (proposals {t_prop:.1f} s, points, ground "
                f"truth and proposal file {t_static - t_prop:.1f} s, frames {total - t_static:.1f} s with "
                f"{workers} encoding threads)")


# ----------------------------------------------------------------------------------------------- stages
class Meter:
    """Times calls of a function (synchronising the device) and counts them."""

    def __init__(self, fn, dev: torch.device, count=None) -> None:
        self.fn, self.dev, self.count_fn = fn, dev, count
        self.seconds, self.calls, self.count = 0.0, 0, 0

    def __call__(self, *a, **k):
        _sync(self.dev)
        t = time.perf_counter()
        out = self.fn(*a, **k)
        _sync(self.dev)
        self.seconds += time.perf_counter() - t
        self.calls += 1
        if self.count_fn is not None:
            self.count += self.count_fn(*a, **k)
        return out


def heldout_psnr(trainer) -> Optional[float]:
    """Mean PSNR (dB) of the trained model's renders of the held-out (eval) frames; None when there are none."""
    dm, model = trainer.pipeline.datamanager, trainer.pipeline.model
    if not dm.eval_dataset or len(dm.eval_dataset) == 0:
        return None
    was_training = model.training
    model.eval()
    values = []
    with torch.no_grad():
        for camera, batch in dm.fixed_indices_eval_dataloader:
            out = model.get_outputs(camera)
            gt = model.composite_with_background(model.get_gt_img(batch["image"]), out["background"])
            mse = torch.mean((out["rgb"].clamp(0, 1) - gt) ** 2)
            values.append(float(-10.0 * torch.log10(mse)))
    model.train(was_training)
    return float(np.mean(values))


def train_scene(root: Path, scene: str, out: Path, steps: int, dev: torch.device,
                max_seconds: Optional[float] = None, eval_interval: int = 0, skip: bool = False) -> Dict:
    """Train through nerfstudio's Trainer (what ``ns-train nvsmask3d`` runs); returns the trainer and numbers.

    ``max_seconds``: stop early (through the trainer's own stop flag) and report the steps done.
    ``eval_interval``: hold every n-th frame out of training (0: none) and report their mean PSNR.
    ``skip``: set the trainer up (the Gaussians at their initial values) but run no step (``--skip-train``)."""
    config = build_trainer_config(root, scene, out, max(steps, 1), device_type=dev.type, timestamp="bench",
                                  eval_interval=eval_interval)
    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
    config.save_config()
    t0 = time.perf_counter()
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    t_setup = time.perf_counter() - t0
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    _sync(dev)
    if skip:
        psnr = heldout_psnr(trainer) if eval_interval else None
        return {"trainer": trainer, "setup_s": t_setup, "train_s": 0.0, "steps": 0, "peak_gib": float("nan"),
                "heldout_psnr": psnr, "eval_interval": eval_interval}
    timer = None
    if max_seconds:
        timer = threading.Timer(max_seconds, lambda: setattr(trainer, "stop_training", True))
        timer.start()
    t0 = time.perf_counter()
    trainer.train()
    _sync(dev)
    t_train = time.perf_counter() - t0
    if timer is not None:
        timer.cancel()
    done = trainer.step + 1 if trainer.stop_training else steps
    if done < steps:
        CONSOLE.log(f"[yellow]training stopped after {max_seconds:.0f} s at step {done} of {steps}")
    peak = torch.cuda.max_memory_allocated(dev) / 2**30 if dev.type == "cuda" else float("nan")
    psnr = heldout_psnr(trainer) if eval_interval else None
    return {"trainer": trainer, "setup_s": t_setup, "train_s": t_train, "steps": done, "peak_gib": peak,
            "heldout_psnr": psnr, "eval_interval": eval_interval}


def profile_training(trainer, dev: torch.device, steps: int = 30) -> None:
    """Extra training iterations: wall time per bare ``train_iteration`` and the top operators (torch profiler)."""
    from torch.profiler import ProfilerActivity, profile

    start = trainer.step + 1
    for i in range(5):
        trainer.train_iteration(start + i)
    _sync(dev)
    t = time.perf_counter()
    for i in range(steps):
        trainer.train_iteration(start + 5 + i)
    _sync(dev)
    CONSOLE.log(f"bare train_iteration: {(time.perf_counter() - t) / steps * 1e3:.2f} ms/step")
    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if dev.type == "cuda" else [])
    with profile(activities=acts) as prof:
        for i in range(10):
            trainer.train_iteration(start + 5 + steps + i)
        _sync(dev)
    key = "self_cuda_time_total" if dev.type == "cuda" else "self_cpu_time_total"
    print(prof.key_averages().table(sort_by=key, row_limit=22, max_name_column_width=48))


def evaluate(trainer, args, dev: torch.device, path: str, encoder, class_list) -> Dict:
    """One evaluation of the trained scene, stage by stage (the ``nvsmask3d eval`` code path)."""
    if dev.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(dev)
    start = torch.cuda.memory_allocated(dev) / 2**30 if dev.type == "cuda" else float("nan")
    _sync(dev)
    t0 = time.perf_counter()
    trained = trained_scene_from_pipeline(trainer.pipeline)
    t_load = time.perf_counter() - t0
    n = trained.scene.points.shape[0]
    W, H = trained.scene.image_size

    def render_bytes(c2w, K, w, h, mask=None, depth_only=False):
        g = n if mask is None else int(mask.sum())
        return c2w.shape[0] * (g * BYTES_PER_GAUSSIAN + w * h * (8 if depth_only else 20))  # + outputs written

    render = Meter(trained.render, dev, render_bytes)
    trained.render = render  # the instance attribute shadows the method
    vis = Meter(views_mod.visibility_scores, dev)
    topk = Meter(views_mod.top_k_views, dev)
    clip = Meter(encoder.encode_images, dev, lambda images: images.shape[0])
    # evaluate_scene's own steps outside its timings, timed where it calls them (its module's names)
    proposals = Meter(labelling_mod.load_scene_proposals, dev)
    gt = Meter(labelling_mod.read_ground_truth, dev)
    saved = (views_mod.visibility_scores, views_mod.top_k_views, encoder.encode_images,
             labelling_mod.load_scene_proposals, labelling_mod.read_ground_truth)
    views_mod.visibility_scores, views_mod.top_k_views, encoder.encode_images = vis, topk, clip
    labelling_mod.load_scene_proposals, labelling_mod.read_ground_truth = proposals, gt
    try:
        cfg = EvalConfig(prompt=args.prompt, n_interp=args.n_interp, top_k=args.top_k, use_cache=False,
                         batched=path == "batched")
        t0 = time.perf_counter()
        result = evaluate_scene(trained, encoder, cfg, class_list)
        _sync(dev)
        t_eval = time.perf_counter() - t0
    finally:
        (views_mod.visibility_scores, views_mod.top_k_views, encoder.encode_images,
         labelling_mod.load_scene_proposals, labelling_mod.read_ground_truth) = saved
    t0 = time.perf_counter()
    ap = score_results([result], class_list)
    _sync(dev)
    t_ap = time.perf_counter() - t0
    peak = torch.cuda.max_memory_allocated(dev) / 2**30 if dev.type == "cuda" else float("nan")
    tm = result.timings
    stages = {"settings_s": tm.get("load", 0.0) - proposals.seconds, "proposals_s": proposals.seconds,
              "visibility_s": vis.seconds + topk.seconds, "cameras_s": tm["views"] - vis.seconds - topk.seconds,
              "prompts_s": tm["prompts"], "clip_s": tm["clip"], "fusion_s": tm["fusion"],
              "labels_s": tm["labels"], "ground_truth_s": gt.seconds}
    # what evaluate_scene does between and after those (the result's copies to the host, warnings): the rest
    stages["rest_s"] = max(0.0, t_eval - sum(stages.values()))
    c = int(trained.scene.c2w.shape[0])
    return {
        "path": path, "load_s": t_load, **stages,
        "render_s": render.seconds, "renders": render.calls, "render_bytes": render.count,
        "images": clip.count, "ap_s": t_ap, "eval_s": t_eval + t_load + t_ap, "peak_gib": peak,
        "start_gib": start, "num_gaussians": n, "activation": encoder.activation,
        "num_cameras": c, "depth_bytes": c * W * H * 4, "mask_bytes": int(result.num_proposals) * n,
        "feature_bytes": clip.count * int(encoder.embedding_dim) * 4,
        "ground_truth_points": n,
        "num_proposals": result.num_proposals, "labelled": int(result.label_ids.numel()),
        "labels": result.label_ids.tolist(), "scores": result.scores.tolist(),
        "ap": None if ap is None else {k: float(ap[k]) for k in ("AP", "AP50", "AP25")},
        "image_size": [W, H],
    }


# ----------------------------------------------------------------------------------------------- report
def _fmt_s(s: float) -> str:
    return f"{s:.3f} s" if s < 10 else f"{s:.1f} s"


NO_FLOOR = "—"


def report(dev_name: str, floors: Dict, train: Optional[Dict], evals: List[Dict], flops_img: float,
           title: str = "") -> Table:
    """The stage table: every row's time beside its floor (the stage at the card's measured peak) and the floor's
    basis, or "—" and why no device floor applies (host work, file decoding, latency-bound bookkeeping)."""
    bw, rate = floors["bandwidth"], floors["matmul"]
    table = Table(title=f"nvsmask3d end to end on {dev_name}{title}")
    for col in ("stage", "time", "throughput", "floor", "floor / time", "floor basis"):
        table.add_column(col, justify="left" if col in ("stage", "floor basis") else "right")

    def row(stage, seconds, throughput, floor_s, basis):
        frac = NO_FLOOR if floor_s is None or seconds <= 0 else f"{floor_s / seconds:.0%}"
        table.add_row(stage, _fmt_s(seconds), throughput, NO_FLOOR if floor_s is None else _fmt_s(floor_s), frac,
                      basis)

    gb = 1e9
    if train is not None:
        n = evals[0]["num_gaussians"] if evals else 0
        step_floor = 9 * n * BYTES_PER_GAUSSIAN / bw
        if train["steps"] > 0:
            row(f"training ({train['steps']} steps)", train["train_s"],
                f"{train['steps'] / max(train['train_s'], 1e-9):.3g} steps/s", train["steps"] * step_floor,
                "per step: parameters, gradients, Adam moments (~9 x 236 B per Gaussian) / copy bandwidth")
        else:
            table.add_row("training skipped (--skip-train)", "", "", NO_FLOOR, NO_FLOOR, "untrained Gaussians")
        row("  trainer set-up (images cached)", train["setup_s"], "", None,
            "host: reading and decoding the frames (disk, JPEG)")
        if train.get("heldout_psnr") is not None:
            table.add_row(f"  held-out PSNR (every {train['eval_interval']}th frame)",
                          f"{train['heldout_psnr']:.2f} dB", "", NO_FLOOR, NO_FLOOR, "a quality figure, not a time")
    for e in evals:
        table.add_section()
        table.add_row(f"[bold]evaluation, {e['path']} path", "", "", "", "", "")
        row("  load cameras + depth", e["load_s"], f"{e['num_cameras']} frames", None,
            "host: 16-bit PNG decoding of the sensor depth")
        row("  settings + feature-cache key", e["settings_s"], "", None, "host bookkeeping")
        row("  proposals (read + filters)", e["proposals_s"], f"{e['num_proposals']} proposals", None,
            f"host: torch.load of the [N, M] mask file ({e['mask_bytes'] / gb:.2f} GB)")
        vis_floor = (e["depth_bytes"] + e["mask_bytes"]) / bw
        row("  visibility + top-k", e["visibility_s"], f"{e['num_proposals']} x {e['num_cameras']} pairs", vis_floor,
            "depth maps and masks read once / copy bandwidth")
        row("  medians + interpolation", e["cameras_s"], "", None, "latency-bound: a few poses per proposal")
        prompt_floor = e["render_bytes"] / bw
        row("  prompts", e["prompts_s"], f"{e['images']} prompt images", prompt_floor, "its renders' bytes (below)")
        row("    of which renders", e["render_s"], f"{e['renders']} calls, {e['render_bytes'] / gb:.0f} GB",
            prompt_floor, "Gaussians read + pixels written / copy bandwidth")
        row("  CLIP", e["clip_s"], f"{e['images'] / max(e['clip_s'], 1e-9):.0f} img/s", e["images"] * flops_img / rate,
            "FLOPs per image x images / measured matmul rate")
        row("  fusion", e["fusion_s"], "", e["feature_bytes"] / bw, "prompt features read once / copy bandwidth")
        row("  labels", e["labels_s"], "", None, "latency-bound: text tower on the class names, argmax")
        row("  ground truth (read_ground_truth)", e["ground_truth_s"], f"{e['ground_truth_points']} points", None,
            "host: parsing one text line per point")
        row("  rest of evaluate_scene", e["rest_s"], "", None, "host: the result's copies, warnings")
        row("  AP", e["ap_s"], "", None, "host: numpy over proposals x instances")
        floored = vis_floor + prompt_floor + e["images"] * flops_img / rate + e["feature_bytes"] / bw
        row("  [bold]total", e["eval_s"], f"peak {e['peak_gib']:.1f} GiB" if not math.isnan(e["peak_gib"]) else "",
            floored, "sum of the floors above (host stages have none)")
    return table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("/tmp/nvsmask3d_bench"), help="scene and run folder")
    ap.add_argument("--demo", action="store_true", help="the demo scene at 160x120 instead (the CPU numbers)")
    ap.add_argument("--points", type=int, default=1_000_000, help="synthetic scene: points (= Gaussians)")
    ap.add_argument("--frames", type=int, default=200, help="synthetic scene: frames")
    ap.add_argument("--width", type=int, default=1200, help="synthetic scene: image width")
    ap.add_argument("--height", type=int, default=680, help="synthetic scene: image height")
    ap.add_argument("--proposals", type=int, default=100, help="synthetic scene: proposals")
    ap.add_argument("--seed", type=int, default=0, help="synthetic scene: seed")
    ap.add_argument("--steps", type=int, default=None, help="training steps (default 10000; 500 with --demo)")
    ap.add_argument("--max-train-seconds", type=float, default=None, help="stop training early after this long")
    ap.add_argument("--eval-interval", type=int, default=8,
                    help="hold every n-th frame out of training and report its PSNR (0: train on all frames)")
    ap.add_argument("--train-only", action="store_true", help="stop after training (no evaluation)")
    ap.add_argument("--scene-only", action="store_true",
                    help="write the synthetic scene and stop (no gsplat needed: e.g. while gsplat compiles)")
    replica = get_profile("replica").defaults  # the paper's Replica settings, from the dataset's profile
    ap.add_argument("--top-k", type=int, default=replica.top_k, help="reference views per proposal")
    ap.add_argument("--n-interp", type=int, default=1, help="interpolated views per pair")
    ap.add_argument("--prompt", default="segmented-gaussian", choices=["crop", "blur", "segmented-gaussian"],
                    help="prompt of the interpolated views")
    ap.add_argument("--scale-row", action="store_true",
                    help="the scale row: --points 3000000 --frames 1000 --proposals 1000 and, unless --steps says "
                         "otherwise, 200 training steps (it measures the evaluation)")
    ap.add_argument("--skip-train", action="store_true",
                    help="set the trainer up but train no step: evaluate the Gaussians as initialised")
    ap.add_argument("--clip-model", default="ViT-L-14-336", help="open_clip architecture (random weights)")
    ap.add_argument("--activation", default="production", choices=list(ACTIVATIONS),
                    help="CLIP activation: production (what the default pretrained openai resolves to: QuickGELU), "
                         "quick-gelu or gelu")
    ap.add_argument("--clip-rate-model", default=None,
                    help="also time this CLIP model alone on --clip-rate-images prompt-sized images (e.g. "
                         "ViT-L-14-336 on CPU, where encoding every prompt with it takes too long)")
    ap.add_argument("--clip-rate-images", type=int, default=16, help="images for --clip-rate-model")
    ap.add_argument("--paths", nargs="+", default=["batched"], choices=["batched", "one-by-one"],
                    help="prompt-building paths to time (with both, their labels are compared)")
    ap.add_argument("--warmup", action=argparse.BooleanOptionalAction, default=None,
                    help="one untimed evaluation first (default: on CUDA)")
    ap.add_argument("--profile", action="store_true", help="profile 10 extra training iterations")
    ap.add_argument("--device", default=None, help="default: cuda when available")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args()

    dev = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    dev_name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"CPU ({torch.get_num_threads()} threads)"
    if args.scale_row:
        args.points, args.frames, args.proposals = 3_000_000, 1000, 1000
    steps = args.steps if args.steps is not None else (500 if args.demo else 200 if args.scale_row else 10000)
    args.out.mkdir(parents=True, exist_ok=True)
    floors = {"bandwidth": copy_bandwidth(dev), "matmul": matmul_rate(dev)}
    CONSOLE.log(f"{dev_name}: copy {floors['bandwidth'] / 1e9:.0f} GB/s, matmul "
                f"{floors['matmul'] / 1e12:.2f} TFLOP/s ({'fp16' if dev.type == 'cuda' else 'fp32'})")

    root = args.out / ("demo" if args.demo else "data")
    if args.demo:
        scene = "demo"
        if not (root / scene).exists():
            generate_demo_scene(DemoSceneConfig(output=root, width=160, height=120))
    else:
        scene = SCENE
        build_synthetic_scene(root, args, dev)
    if args.scene_only:
        return

    CONSOLE.log("trainer set-up only (--skip-train) ..." if args.skip_train else f"training {steps} steps ...")
    train = train_scene(root, scene, args.out / "runs", steps, dev, args.max_train_seconds, args.eval_interval,
                        skip=args.skip_train)
    peak = "" if math.isnan(train["peak_gib"]) else f", peak {train['peak_gib']:.2f} GiB"
    psnr = "" if train["heldout_psnr"] is None else f", held-out PSNR {train['heldout_psnr']:.2f} dB"
    CONSOLE.log(f"trained in {train['train_s']:.1f} s (set-up {train['setup_s']:.1f} s){peak}{psnr}")
    if args.train_only:
        if args.json:
            args.json.write_text(json.dumps({"device": dev_name, "floors": floors,
                                             "train": {k: v for k, v in train.items() if k != "trainer"}}, indent=1))
        return

    if args.profile:
        profile_training(train["trainer"], dev)

    # the tower production builds (QuickGELU for the default openai weights), random weights
    encoder = build_encoder(tower_config(args.clip_model, args.activation, device=str(dev)))
    warm = torch.rand(min(8, encoder.config.batch_size), 3, *encoder.image_size, device=dev)
    encoder.encode_images(warm)  # kernels and weights ready before the timed runs
    CONSOLE.log(f"CLIP {args.clip_model} (random weights): {encoder.precision}, image tower "
                f"{encoder.image_tower_mode}, activation {encoder.activation} (--activation {args.activation})")
    class_list = get_class_list("replica")
    evals = []
    if args.warmup if args.warmup is not None else dev.type == "cuda":
        CONSOLE.log("warm-up evaluation (untimed) ...")
        evaluate(train["trainer"], args, dev, args.paths[0], encoder, class_list)
    for path in args.paths:
        CONSOLE.log(f"evaluating ({path}) ...")
        e = evaluate(train["trainer"], args, dev, path, encoder, class_list)
        evals.append(e)
        CONSOLE.log(f"{path}: evaluation {e['eval_s']:.2f} s (load {e['load_s']:.2f}, views "
                    f"{e['visibility_s'] + e['cameras_s']:.2f}, prompts {e['prompts_s']:.2f} of which renders "
                    f"{e['render_s']:.2f} in {e['renders']} calls, CLIP {e['clip_s']:.2f} for {e['images']} images, "
                    f"fusion+labels {e['fusion_s'] + e['labels_s']:.2f}, ground truth {e['ground_truth_s']:.2f}, AP "
                    f"{e['ap_s']:.2f}), AP {e['ap']}")
        if dev.type == "cuda":
            CONSOLE.log(f"{path}: peak GPU memory of the evaluation {e['peak_gib']:.2f} GiB "
                        f"(torch.cuda.max_memory_allocated, reset before it; {e['start_gib']:.2f} GiB held at its "
                        f"start: the trained model and the trainer's cached images)")
    flops_img = clip_flops_per_image(args.clip_model)
    shape = "" if args.demo else (f" ({'scale row: ' if args.scale_row else ''}{args.points:,} points, {args.frames} "
                                  f"frames at {args.width}x{args.height}, {args.proposals} proposals)")
    table = report(dev_name, floors, train, evals, flops_img, shape)
    rate = None
    if args.clip_rate_model:
        other = build_encoder(tower_config(args.clip_rate_model, args.activation, device=str(dev)))
        images = torch.rand(args.clip_rate_images, 3, *other.image_size, device=dev)
        other.encode_images(images[:2])
        _sync(dev)
        t = time.perf_counter()
        other.encode_images(images)
        _sync(dev)
        sec = time.perf_counter() - t
        rate = {"model": args.clip_rate_model, "images": args.clip_rate_images, "seconds": sec}
        floor = args.clip_rate_images * clip_flops_per_image(args.clip_rate_model) / floors["matmul"]
        table.add_section()
        table.add_row(f"CLIP {args.clip_rate_model} alone", _fmt_s(sec),
                      f"{args.clip_rate_images / sec:.2f} img/s", _fmt_s(floor), f"{floor / sec:.0%}",
                      f"FLOPs per image x images / measured matmul rate ({other.activation})")
    CONSOLE.print(table)
    if len(evals) == 2:
        a, b = evals
        same = a["labels"] == b["labels"] and np.allclose(a["scores"], b["scores"], atol=1e-6)
        ap_same = a["ap"] == b["ap"] or all(abs(a["ap"][k] - b["ap"][k]) <= 1e-6 for k in a["ap"])
        CONSOLE.print(f"{a['path']} vs {b['path']}: labels {'identical' if same else '[red]DIFFER'}, AP "
                      f"{'identical (1e-6)' if ap_same else '[red]DIFFERS'}: {a['ap']} / {b['ap']}")
    if args.json:
        train_out = {k: v for k, v in train.items() if k != "trainer"}
        args.json.write_text(json.dumps({"device": dev_name, "floors": floors, "train": train_out,
                                         "clip_flops_per_image": flops_img, "evals": evals,
                                         "clip_rate": rate}, indent=1))


if __name__ == "__main__":
    main()
