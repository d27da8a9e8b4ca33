"""Benchmark: what each departure from the paper's evaluation protocol does to AP / AP50 / AP25 on the demo scene.

It measures the protocol, not CLIP: the encoder is a deterministic double (``nvsmask3d/testing/doubles.py``), so
every difference between two rows comes from the protocol option alone (docs/method.md#evaluation-protocol,
#departures). Two cases:

* ``oracle``: the ground-truth instances as proposals (``--proposals gt``) and the class-text double, whose
  feature of every prompt is the one-hot text feature of the proposal's class, so every label is right.
* ``defective``: the demo's own proposals (merges, splits, spurious masks) and the pixel double, the proposal's
  majority class plus a fixed random projection of the prompt's pixels, so labels can be wrong and every score
  depends on the prompt images the protocol keeps.

Each case is evaluated under the paper's protocol (the defaults of ``EvalConfig``) and under each departure that
the doubles can show, one row each; ``--template`` only changes CLIP's text features and SAM needs its weights,
so neither is a row. Every row uses the same top-k (``--top-k``, default 5: on the 60-frame demo Replica's 15
triples the CPU time and changes no protocol item). Prints one table and writes ``benchmark-results/protocol.json``
and ``protocol.md``.

    python benchmarks/protocol.py [--load-config outputs/.../config.yml] [--output benchmark-results] [--top-k 5]

Without ``--load-config`` it generates the demo scene at 64x48 (60 frames) and trains nvsmask3d on it for 300
steps on the CPU (torch rasterizer), as the tests' tiny demo; on 2 CPU cores that takes several minutes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Tuple

import torch
from rich.table import Table

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.benchmark_io import read_ids
from nvsmask3d.data.io import atomic_write_bytes
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.labelling import evaluate_scene, score_results
from nvsmask3d.scene import load_scene_proposals, load_trained_scene
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.testing.doubles import ClassTextDouble, PixelOracle, majority_labels

#: (row name, the EvalConfig overrides of the departure, the option as a user writes it); the first is the paper.
DEPARTURES: Tuple[Tuple[str, Dict, str], ...] = (
    ("paper's protocol (default)", {}, ""),
    ("confidence softmax", {"confidence": "softmax"}, "--confidence softmax"),
    ("confidence cosine", {"confidence": "cosine"}, "--confidence cosine"),
    ("drop occluded views", {"drop_occluded_views": True}, "--drop-occluded-views"),
    ("drop occluded views, min 50 px", {"drop_occluded_views": True, "min_mask_pixels": 50},
     "--drop-occluded-views --min-mask-pixels 50"),
    ("fusion average", {"fusion": "average"}, "--fusion average"),
    ("depth rendered", {"depth_source": "rendered"}, "--depth-source rendered"),
    ("multi-level crops", {"multi_level": True}, "--multi-level True"),
    ("view score pixels", {"view_score": "pixels"}, "--view-score pixels"),
    ("CLIP input centre crop", {"clip_input": "center-crop"}, "--clip-input center-crop"),
    ("unseen proposals class 0", {"unseen": "class0"}, "--unseen class0"),
    ("multi-level, fusion average", {"multi_level": True, "fusion": "average"}, "--multi-level True --fusion average"),
    ("multi-level, last-k reference crops", {"multi_level": True, "sam_reference_crops": "last-k"},
     "--multi-level True --sam-reference-crops last-k"),
)


def train_tiny_demo(work: Path) -> Path:
    """The demo scene at 64x48 trained for 300 CPU steps; returns its config.yml."""
    from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene
    from nvsmask3d.train_run import build_trainer_config, train

    root = work / "data"
    generate_demo_scene(DemoSceneConfig(output=root, width=64, height=48, num_frames=60, seed=0))
    config = build_trainer_config(root, "demo", work / "outputs", steps=300, rasterizer="torch",
                                  device_type="cpu", timestamp="t")
    train(config)
    return config.get_base_dir() / "config.yml"


def run_case(config_path: Path, case: str, cache_dir: Path, top_k: int, only: Tuple[str, ...] = ()) -> List[Dict]:
    """Every row of one case: AP / AP50 / AP25 (scene mean = pooled, one scene), views dropped, seconds."""
    classes = get_class_list("replica")
    scenes = {}
    rows = []
    for name, overrides, option in DEPARTURES:
        if only and name not in only:
            continue
        depth = overrides.get("depth_source")
        if depth not in scenes:
            # A fresh cache folder per case and depth source: features computed by this run only, shared by the
            # rows whose prompts agree (the depth source is a property of the loaded scene, not of the views
            # settings the cache key holds, so each depth source gets its own folder).
            scenes[depth] = dataclasses.replace(load_trained_scene(config_path, depth),
                                                cache_dir=cache_dir / f"{case}-{depth or 'default'}")
        trained = scenes[depth]
        proposals = "gt" if case == "oracle" else "file"
        props = load_scene_proposals(trained, proposals)
        if case == "oracle":
            encoder = ClassTextDouble(classes.eval_names, props.gt_labels, classes)
        else:
            gt = torch.from_numpy(read_ids(trained.metadata.gt_path, trained.scene.points.shape[0]))
            encoder = PixelOracle(classes.eval_names, majority_labels(props.masks, gt, classes), classes,
                                  pixels=3 * 32 * 32)
        config = EvalConfig(proposals=proposals, top_k=top_k, **overrides)
        config.validate()
        t = time.perf_counter()
        with torch.no_grad():
            result = evaluate_scene(trained, encoder, config, classes)
        scores = score_results([result], classes)
        rows.append({
            "case": case, "row": name, "option": option, "config": {k: v for k, v in overrides.items()},
            "AP": scores["AP"], "AP50": scores["AP50"], "AP25": scores["AP25"],
            "pooled": scores["pooled"], "labelled": int(result.label_ids.numel()),
            "proposals": result.num_proposals, "cached_features": result.cached_features,
            "seconds": time.perf_counter() - t,
        })
        CONSOLE.print(f"{case} / {name}: AP {100 * scores['AP']:.1f}, AP50 {100 * scores['AP50']:.1f}, "
                      f"AP25 {100 * scores['AP25']:.1f} ({rows[-1]['seconds']:.1f} s)")
    return rows


def markdown(rows: List[Dict]) -> str:
    lines = ["| case | protocol | option | AP | AP50 | AP25 | labelled |", "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        opt = f"`{r['option']}`" if r["option"] else "(defaults)"
        lines.append(f"| {r['case']} | {r['row']} | {opt} | {100 * r['AP']:.1f} | {100 * r['AP50']:.1f} | "
                     f"{100 * r['AP25']:.1f} | {r['labelled']}/{r['proposals']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--load-config", type=Path, default=None, help="a trained demo run's config.yml (default: train one)")
    ap.add_argument("--output", type=Path, default=Path("benchmark-results"), help="folder of protocol.json / .md")
    ap.add_argument("--rows", nargs="*", default=[], metavar="ROW",
                    help="only these rows (names as in the table, e.g. 'depth rendered'); default: all")
    ap.add_argument("--top-k", type=int, default=5,
                    help="reference views per proposal in every row (Replica's 15 triples the CPU time; 5 = ScanNet++'s)")
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory(prefix="nvsmask3d-protocol-") as tmp:
        work = Path(tmp)
        config_path = args.load_config or train_tiny_demo(work)
        t0 = time.perf_counter()
        only = tuple(args.rows)
        rows = (run_case(config_path, "oracle", work / "cache", args.top_k, only)
                + run_case(config_path, "defective", work / "cache", args.top_k, only))
        elapsed = time.perf_counter() - t0
    table = Table(title="AP (%) of the demo scene under the paper's protocol and each departure (encoder doubles)")
    for col in ("case", "protocol", "option", "AP", "AP50", "AP25", "labelled"):
        table.add_column(col, justify="right" if col in ("AP", "AP50", "AP25", "labelled") else "left")
    for r in rows:
        table.add_row(r["case"], r["row"], r["option"] or "(defaults)", f"{100 * r['AP']:.1f}",
                      f"{100 * r['AP50']:.1f}", f"{100 * r['AP25']:.1f}", f"{r['labelled']}/{r['proposals']}")
    CONSOLE.print(table)
    machine = f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}"
    CONSOLE.print(f"{len(rows)} evaluations (top-k {args.top_k}) in {elapsed:.0f} s on {machine}")
    args.output.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(args.output / "protocol.json", json.dumps(
        {"rows": rows, "machine": machine, "seconds": elapsed, "scene": str(config_path), "top_k": args.top_k}, indent=2,
        default=str).encode())
    atomic_write_bytes(args.output / "protocol.md", markdown(rows).encode())
    CONSOLE.print(f"Written to {args.output / 'protocol.json'} and {args.output / 'protocol.md'}")


if __name__ == "__main__":
    main()
