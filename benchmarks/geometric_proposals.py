"""Benchmark: the built-in geometric proposals against the demo scene's ground truth, class-agnostic.

Writes the demo scene (``nvsmask3d demo``'s generator) into a temporary folder, proposes instances on its mesh
points with :func:`nvsmask3d.data.geometric_proposals.geometric_proposals`, and scores them with the project's
ScanNet AP with every evaluated ground-truth class merged into one ("object"), so the score asks only whether the
masks are the instances. The demo's own proposals (ground truth with Mask3D-like defects) are scored beside it.
Recall@50 / @25: the fraction of ground-truth instances that some proposal overlaps with IoU >= 0.5 / 0.25.

    python benchmarks/geometric_proposals.py [--width 320 --height 240 --frames 80 --seed 0]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Dict

import numpy as np
from rich.table import Table

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.benchmark_io import read_ground_truth
from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.geometric_proposals import geometric_proposals
from nvsmask3d.data.io import read_ply_points
from nvsmask3d.data.proposals import load_proposals
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene
from nvsmask3d.eval.ap import ScenePredictions, evaluate_instances

OBJECT = ClassList(name="object", names=("object",), ids=(1,), eval_names=("object",))
"""One class for every instance: the class-agnostic evaluation."""


def class_agnostic_gt(gt: np.ndarray) -> np.ndarray:
    """[N] ids with every evaluated Replica class's instances relabelled to class 1, the rest 0 (unlabelled)."""
    evaluated = np.isin(gt // 1000, get_class_list("replica").eval_ids)
    instance = np.unique(gt[evaluated], return_inverse=True)[1] + 1
    out = np.zeros_like(gt)
    out[evaluated] = 1000 + instance
    return out


def recall(masks: np.ndarray, gt: np.ndarray, threshold: float) -> float:
    """Fraction of the ground-truth instances of ``gt`` [N] that a mask of ``masks`` [M, N] overlaps with IoU >=
    ``threshold``."""
    ids = [i for i in np.unique(gt) if i > 0]
    hits = 0
    for i in ids:
        inst = gt == i
        inter = (masks & inst).sum(axis=1)
        union = masks.sum(axis=1) + inst.sum() - inter
        hits += bool(len(masks)) and float((inter / np.maximum(union, 1)).max()) >= threshold
    return hits / max(len(ids), 1)


def score(masks: np.ndarray, gt: np.ndarray) -> Dict[str, float]:
    preds = ScenePredictions(masks, np.ones(len(masks), np.int64), np.ones(len(masks)))
    ap = evaluate_instances({"demo": gt}, {"demo": preds}, OBJECT)
    return {"proposals": len(masks), "AP": ap["AP"], "AP50": ap["AP50"], "AP25": ap["AP25"],
            "R50": recall(masks, gt, 0.5), "R25": recall(masks, gt, 0.25)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--frames", type=int, default=80)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        generate_demo_scene(DemoSceneConfig(output=root, width=args.width, height=args.height,
                                            num_frames=args.frames, seed=args.seed))
        xyz, _ = read_ply_points(root / "demo" / "demo_mesh.ply")
        gt = class_agnostic_gt(read_ground_truth(root / "ground_truth" / "demo.txt", len(xyz)))
        start = time.perf_counter()
        found = geometric_proposals(xyz)
        seconds = time.perf_counter() - start
        demo = load_proposals(root / "replica_masks" / "demo.pt", len(xyz)).masks.numpy()
        rows = {"geometric (built-in)": score(found.masks, gt), "demo's proposals (GT + defects)": score(demo, gt)}
    table = Table(title=f"class-agnostic, demo scene ({len(xyz)} points, {len(np.unique(gt)) - 1} GT instances)")
    for col in ("proposals", "", "AP", "AP50", "AP25", "R50", "R25"):
        table.add_column(col or "#", justify="right")
    for name, row in rows.items():
        table.add_row(name, str(row["proposals"]), *(f"{100 * row[k]:.1f}" for k in ("AP", "AP50", "AP25", "R50", "R25")))
    CONSOLE.print(table)
    CONSOLE.print(f"generator: {seconds:.2f} s, {len(found.planes)} planes removed, spacing {found.spacing:.4f}")


if __name__ == "__main__":
    main()
