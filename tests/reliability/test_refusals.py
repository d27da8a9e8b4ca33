"""Wrong inputs are refused in one line, Ctrl-C is one line, error text keeps its brackets, files get the umask."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nvsmask3d.console import UserInputError


def test_markup_in_error_text_is_printed_as_is(capsys) -> None:
    from nvsmask3d.console import print_error

    print_error("masks.pt: shape (5, 7) (it looks transposed: [masks, points]); pass [points, masks]")
    assert capsys.readouterr().out == (
        "error: masks.pt: shape (5, 7) (it looks transposed: [masks, points]); pass [points, masks]\n"
    )


def test_user_error_hook_prints_markup_safe_line_and_ctrl_c_line(capsys) -> None:
    from nvsmask3d.console import INTERRUPTED, _user_error_hook

    _user_error_hook(UserInputError, UserInputError("x [bold]y[/bold]"), None)
    _user_error_hook(KeyboardInterrupt, KeyboardInterrupt(), None)
    assert capsys.readouterr().out.splitlines() == ["error: x [bold]y[/bold]", INTERRUPTED]


def test_ctrl_c_in_eval_is_one_line_and_leaves_no_results(cli, tiny_trained_demo, tiny_clip_args, tmp_path: Path,
                                                          monkeypatch) -> None:
    from nvsmask3d.console import INTERRUPTED
    from nvsmask3d.eval import labelling as eval_script  # where the command takes evaluate_scene from

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(eval_script, "evaluate_scene", interrupted)
    _, config_path = tiny_trained_demo
    out = tmp_path / "results.json"
    r = cli("eval", "--load-config", config_path, "--output", out, *tiny_clip_args)
    assert r.code == 130
    assert r.lines[-1] == INTERRUPTED and not any("Traceback" in line for line in r.lines)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_writes_respect_the_umask(tmp_path: Path, umask: int, mode: int) -> None:
    from nvsmask3d.data.io import atomic_write_bytes, write_ply_points

    old = os.umask(umask)
    try:
        atomic_write_bytes(tmp_path / "a.json", b"{}")
        write_ply_points(tmp_path / "p.ply", np.zeros((2, 3), np.float32), np.zeros((2, 3), np.uint8))
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == mode
    assert (tmp_path / "p.ply").stat().st_mode & 0o777 == mode


@pytest.mark.parametrize("bad, shown", [(float("nan"), "nan"), (-0.5, "-0.5"), (float("inf"), "inf")])
def test_bad_proposal_scores_are_refused(tmp_path: Path, bad: float, shown: str) -> None:
    from nvsmask3d.data.proposals import load_proposals

    masks = torch.zeros(10, 3)
    masks[:4, 0] = masks[4:7, 1] = masks[7:, 2] = 1
    path = tmp_path / "p.pt"
    torch.save((masks, torch.tensor([0.9, bad, 0.1])), path)
    with pytest.raises(UserInputError) as exc:
        load_proposals(path, 10)
    assert str(exc.value) == f"{path}: proposal scores must be finite and >= 0; proposal 1 has {shown}"


def _write_gt_and_preds(tmp_path: Path, confidence: str, label: int = 20) -> None:
    n = 400
    gt = np.zeros(n, dtype=np.int64)
    gt[:150] = 20 * 1000 + 1
    (tmp_path / "gt").mkdir()
    (tmp_path / "gt" / "s.txt").write_text("".join(f"{v}\n" for v in gt))
    (tmp_path / "pred" / "pred_mask").mkdir(parents=True)
    (tmp_path / "pred" / "pred_mask" / "s_0.txt").write_text("".join(f"{int(v)}\n" for v in gt == 20001))
    (tmp_path / "pred" / "s.txt").write_text(f"pred_mask/s_0.txt {label} {confidence}\n")


def test_negative_confidence_is_refused(cli, tmp_path: Path) -> None:
    _write_gt_and_preds(tmp_path, "-0.3")
    r = cli("ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt", "--output", tmp_path / "r.json")
    assert r.code == 2 and len(r.lines) == 1
    assert r.lines[0] == f"error: {tmp_path / 'pred' / 's.txt'}:1: confidence must be a finite number >= 0, got '-0.3'"
    assert not (tmp_path / "r.json").exists()


def test_ap_warns_when_the_classes_miss_the_ground_truth(cli, tmp_path: Path) -> None:
    import json

    # Replica chair (20) ground truth and a prediction label 20, scored with the ScanNet classes (no id 20).
    _write_gt_and_preds(tmp_path, "0.9", label=20)
    out = tmp_path / "r.json"
    r = cli("ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt", "--classes", "scannet",
            "--output", out)
    assert r.code == 0, r.text
    assert ("warning: only 0 of 1 ground-truth instances are of a --classes scannet class: the AP covers those alone "
            "(is --classes the ground truth's class list?)") in r.lines
    assert "warning: 1 of 1 predictions have a label id outside --classes scannet; skipped" in r.lines
    assert json.loads(out.read_text())["coverage"] == {"gt_instances": 1, "gt_instances_in_classes": 0,
                                                       "predictions": 1, "predictions_skipped": 1}


def test_ap_with_matching_classes_warns_nothing(cli, tmp_path: Path) -> None:
    _write_gt_and_preds(tmp_path, "0.9", label=20)
    r = cli("ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt", "--classes", "replica")
    assert r.code == 0 and not any(line.startswith("warning") for line in r.lines)


def test_export_scene_name_with_a_space_is_refused_before_labelling() -> None:
    from nvsmask3d.scripts.checks import check_scene

    trained = SimpleNamespace(name="living room", metadata=SimpleNamespace(gt_path=None))
    with pytest.raises(UserInputError) as exc:
        check_scene(trained, "runs/a/config.yml", {}, export=True)
    assert str(exc.value).startswith("runs/a/config.yml: scene name 'living room' cannot be exported")
    check_scene(trained, "runs/a/config.yml", {}, export=False)  # without an export the name is fine


def test_duplicate_scene_name_is_refused() -> None:
    from nvsmask3d.scripts.checks import check_scene

    trained = SimpleNamespace(name="room0", metadata=SimpleNamespace(gt_path=None))
    seen: dict = {}
    check_scene(trained, "a/config.yml", seen, export=False)
    with pytest.raises(UserInputError) as exc:
        check_scene(trained, "b/config.yml", seen, export=False)
    assert str(exc.value) == "b/config.yml: scene room0 is also the scene of a/config.yml; pass each scene once"


def test_ground_truth_length_is_checked_before_labelling(tmp_path: Path) -> None:
    from nvsmask3d.scripts.checks import check_scene

    gt = tmp_path / "gt.txt"
    gt.write_text("1001\n1001\n")
    trained = SimpleNamespace(name="s", metadata=SimpleNamespace(gt_path=gt),
                              scene=SimpleNamespace(points=torch.zeros(3, 3)))
    with pytest.raises(UserInputError) as exc:
        check_scene(trained, "c.yml", {}, export=False)
    assert str(exc.value) == f"{gt}: 2 lines, expected 3 (one per point)"


def test_truncated_jpeg_is_named_when_the_dataparser_runs(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    root = tmp_path / "root"
    shutil.copytree(tiny_demo_root, root)
    jpg = sorted((root / "demo" / "color").glob("*.jpg"))[7]
    data = jpg.read_bytes()
    jpg.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserInputError) as exc:
        ReplicaDataParserConfig(data=root, sequence="demo").setup().get_dataparser_outputs("train")
    assert str(exc.value) == (f"{jpg}: truncated JPEG image ({len(data) // 2} bytes, no end marker); restore the "
                              "file from the dataset")


def test_offline_hub_is_detected_at_once(monkeypatch, tmp_path: Path) -> None:
    import open_clip

    from nvsmask3d.features import clip

    def no_download(*_a, **_k):
        raise AssertionError("open_clip must not be asked to download when the hub is offline")

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(clip, "_OFFLINE", {})
    monkeypatch.setattr(open_clip, "create_model", no_download)
    t0 = time.perf_counter()
    with pytest.raises(UserInputError) as exc:
        clip.ClipEncoder(clip.ClipConfig(model="ViT-B-32", pretrained="openai", device="cpu", cache_dir=tmp_path))
    assert time.perf_counter() - t0 < 5.0
    assert str(exc.value) == (
        "CLIP weights ViT-B-32/openai are not in the local cache and the hub cannot be reached (offline): download "
        "them on a connected machine (open_clip caches them under ~/.cache/huggingface) or pass --clip.checkpoint FILE"
    )


def test_unreachable_hub_is_checked_once(monkeypatch) -> None:
    import socket

    from nvsmask3d.features import clip

    calls = []

    def refuse(address, timeout=None):
        calls.append((address, timeout))
        raise OSError("unreachable")

    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setattr(clip, "_OFFLINE", {})
    monkeypatch.setattr(socket, "create_connection", refuse)
    assert clip.hub_offline() and clip.hub_offline()
    assert calls == [(("huggingface.co", 443), 2.0)]
