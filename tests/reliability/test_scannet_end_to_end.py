"""ScanNet end to end on the CPU: training with nvsmask3d-scannet on a scene in ScanNet's formats, ``nvsmask3d eval``
(results.json with the head / common / tail groups, exported predictions), ``nvsmask3d ap --classes scannet200`` on
those predictions equal to the official script's arithmetic, and ``nvsmask3d benchmark --dataset scannet200``."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers.benchmark_inputs import clip_args, run_cli, write_tiny_clip
from helpers.scannet_ap_reference import reference_ap, reference_summary
from helpers.scannet_fixture import SCENE, write_scannet_scene

pytestmark = pytest.mark.slow


def test_scannet200_trains_evaluates_scores_and_benchmarks(tmp_path: Path):
    from nvsmask3d.data.benchmark_io import read_ground_truth, read_predictions
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig
    from nvsmask3d.scene import load_trained_scene
    from nvsmask3d.scripts.eval import Eval
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.train_run import build_trainer_config, train

    root = tmp_path / "scannet"
    write_scannet_scene(root)
    tiny_clip = write_tiny_clip(tmp_path / "clip")

    parser = ScanNetDataParserConfig(data=root, sequence=SCENE, frame_stride=1, cache_dir=tmp_path / "cache")
    config = build_trainer_config(root, SCENE, tmp_path / "runs", steps=30, rasterizer="torch", device_type="cpu",
                                  timestamp="t", dataparser=parser)
    train(config)
    config_yml = config.get_base_dir() / "config.yml"
    trained = load_trained_scene(config_yml)
    assert trained.dataset == "scannet200" and trained.scene.depth_K is not None
    assert tuple(trained.scene.depth.shape[1:]) == (30, 40)  # the depth camera's 40x30 maps, read as they are

    out, pred = tmp_path / "eval" / "results.json", tmp_path / "pred"
    clip = ClipConfig(model=tiny_clip["name"], pretrained=None, checkpoint=tiny_clip["weights"], device="cpu")
    Eval(load_config=[config_yml], clip=clip, output=out, export_predictions=pred).main()
    results = json.loads(out.read_text())["results"]
    assert list(results["groups"]) == ["head", "common", "tail"]
    assert all(set(v) == {"AP", "AP50", "AP25"} for v in results["groups"].values())

    # nvsmask3d ap on the exported files equals the official arithmetic on the same files.
    gt_dir = tmp_path / "gt"
    gt_dir.mkdir()
    shutil.copy(trained.metadata.gt_path, gt_dir / f"{SCENE}.txt")
    scored = tmp_path / "ap.json"
    proc = run_cli(["ap", "--pred-path", str(pred), "--gt-path", str(gt_dir), "--classes", "scannet200",
                    "--output", str(scored)], cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    got = json.loads(scored.read_text())
    gt = read_ground_truth(gt_dir / f"{SCENE}.txt")
    file = read_predictions(pred / f"{SCENE}.txt", len(gt))
    dense = file.masks.toarray()
    classes = get_class_list("scannet200")
    expected = reference_summary(reference_ap({SCENE: (gt, [(dense[k], int(file.labels[k]), float(file.scores[k]))
                                                           for k in range(len(file))])}, classes.eval_ids),
                                 classes.eval_names, classes.groups)
    for key in ("AP", "AP50", "AP25"):
        assert abs(got["pooled"][key] - expected[key]) <= 1e-6
        for group in ("head", "common", "tail"):
            want, have = expected["groups"][group][key], got["groups"][group][key]
            assert (math.isnan(want) and have is None) or abs(want - have) <= 1e-6
    assert abs(got["pooled"]["AP"] - results["pooled"]["AP"]) <= 1e-9  # the export scores as the evaluation did

    # ScanNet200's headline is the pooled AP; under --protocol openmask3d (SAM off: no weights here) and authors the
    # leading numbers equal the official arithmetic on the exported files, to 1e-6
    from nvsmask3d.settings.eval_options import EvalConfig

    for protocol in ("openmask3d", "authors"):
        out_p, pred_p = tmp_path / protocol / "results.json", tmp_path / protocol / "pred"
        Eval(load_config=[config_yml], clip=clip, output=out_p, export_predictions=pred_p,
             settings=EvalConfig(protocol=protocol, sam=False if protocol == "openmask3d" else None)).main()
        report = json.loads(out_p.read_text())
        assert report["scenes"][SCENE]["settings"]["protocol"] == protocol
        assert report["results"]["headline"] == "pooled"
        file = read_predictions(pred_p / f"{SCENE}.txt", len(gt))
        dense = file.masks.toarray()
        want = reference_summary(reference_ap({SCENE: (gt, [(dense[k], int(file.labels[k]), float(file.scores[k]))
                                                            for k in range(len(file))])}, classes.eval_ids),
                                 classes.eval_names, classes.groups)
        for key in ("AP", "AP50", "AP25"):
            assert abs(report["results"][key] - want[key]) <= 1e-6, (protocol, key)
            assert report["results"][key] == report["results"]["pooled"][key]

    # the benchmark over the validation split (scannetv2_val.txt under the root: this one scene)
    bench = tmp_path / "bench"
    proc = run_cli(["benchmark", "--dataset", "scannet200", "--data", str(root), "--output", str(bench), "--steps",
                    "10", "--save-every", "10", "--device", "cpu", "--no-live", *clip_args(tiny_clip)], cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    summary = json.loads((bench / "summary.json").read_text())
    assert summary["dataset"] == "scannet200" and summary["scenes"] == [SCENE] and summary["missing"] == {}
    entry = next(iter(summary["configs"].values()))
    assert list(entry["groups"]) == ["head", "common", "tail"]
    tables = (bench / "tables.md").read_text()
    assert "# nvsmask3d benchmark: scannet200" in tables and "## AP over class groups" in tables
    assert np.isfinite(entry["pooled"]["AP"])
