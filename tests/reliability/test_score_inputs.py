"""``nvsmask3d ap`` and ``eval`` inputs: reads stay inside their folder (links resolved), the ground truth and the
predictions are of the same scenes, ground-truth ids are >= 0."""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nvsmask3d.console import UserInputError

N = 400
CHAIR = 20  # a Replica class id
SECRET = "root:x:0:0:root:/root:/bin/bash\n"
"""Content of the file outside the folders: must never be printed."""


def _gt(scene_dir: Path, scene: str) -> np.ndarray:
    gt = np.zeros(N, dtype=np.int64)
    gt[:150] = CHAIR * 1000 + 1
    scene_dir.mkdir(parents=True, exist_ok=True)
    (scene_dir / f"{scene}.txt").write_text("".join(f"{v}\n" for v in gt))
    return gt


def _perfect_prediction(pred: Path, scene: str, gt: np.ndarray, label: int = CHAIR) -> None:
    """One prediction equal to the chair: AP 1 for its scene."""
    (pred / "pred_mask").mkdir(parents=True, exist_ok=True)
    (pred / "pred_mask" / f"{scene}_0.txt").write_text("".join(f"{int(v)}\n" for v in gt == CHAIR * 1000 + 1))
    (pred / f"{scene}.txt").write_text(f"pred_mask/{scene}_0.txt {label} 0.9\n")


def _scenes(tmp_path: Path, gt_scenes=("s",), pred_scenes=("s",)) -> tuple:
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    for scene in sorted(set(gt_scenes) | set(pred_scenes)):
        gt = _gt(gt_dir if scene in gt_scenes else tmp_path / "unused", scene)
        if scene in pred_scenes:
            _perfect_prediction(pred_dir, scene, gt)
    return gt_dir, pred_dir


def _outside(tmp_path: Path) -> Path:
    secret = tmp_path / "outside" / "secret.txt"
    secret.parent.mkdir()
    secret.write_text(SECRET)
    return secret


# ------------------------------------------------------------------------------------------------ links


@pytest.mark.parametrize("linked, folder", [
    ("pred/pred_mask/s_0.txt", "pred"),  # a mask file the prediction file names
    ("pred/s.txt", "pred"),  # the prediction file itself
    ("gt/s.txt", "gt"),  # a ground-truth file
])
def test_file_linked_outside_its_folder_is_refused_unread(cli, tmp_path: Path, linked: str, folder: str) -> None:
    _scenes(tmp_path)
    secret = _outside(tmp_path)
    link = tmp_path / linked
    link.unlink()
    link.symlink_to(secret)
    out = tmp_path / "r.json"
    r = cli("ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt", "--output", out)
    what = {"pred": "predictions folder", "gt": "ground-truth folder"}[folder]
    root = tmp_path / folder
    assert r.code == 2 and r.lines == [
        f"error: {link}: resolves to {secret}, outside the {what} {root}; copy the file into {root} instead of "
        "linking to it"
    ]
    assert "root:x" not in r.text and not out.exists()


def test_mask_folder_linked_outside_is_refused(cli, tmp_path: Path) -> None:
    _scenes(tmp_path)
    pred = tmp_path / "pred"
    (pred / "pred_mask").rename(tmp_path / "outside")
    (pred / "pred_mask").symlink_to(tmp_path / "outside", target_is_directory=True)
    r = cli("ap", "--pred-path", pred, "--gt-path", tmp_path / "gt")
    assert r.code == 2 and r.lines == [
        f"error: {pred / 'pred_mask' / 's_0.txt'}: resolves to {tmp_path / 'outside' / 's_0.txt'}, outside the "
        f"predictions folder {pred}; copy the file into {pred} instead of linking to it"
    ]


def test_link_to_etc_passwd_prints_none_of_it(cli, tmp_path: Path) -> None:
    passwd = Path("/etc/passwd")
    if not passwd.is_file():
        pytest.skip("no /etc/passwd here")
    _scenes(tmp_path)
    mask = tmp_path / "pred" / "pred_mask" / "s_0.txt"
    mask.unlink()
    mask.symlink_to(passwd)
    r = cli("ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt")
    assert r.code == 2 and len(r.lines) == 1
    assert r.lines[0].startswith(f"error: {mask}: resolves to {os.path.realpath(passwd)}, outside the predictions")
    first_line = passwd.read_text(errors="replace").splitlines()[0]
    assert first_line not in r.text and "expected one integer" not in r.text


def test_linked_folders_the_user_names_are_followed(cli, tmp_path: Path) -> None:
    """The root is the folder the user named, wherever its link points; links inside it that stay inside it
    (a second mask file linked to the first) are fine."""
    gt_dir, pred_dir = _scenes(tmp_path / "real")
    (pred_dir / "pred_mask" / "s_1.txt").symlink_to("s_0.txt")
    with open(pred_dir / "s.txt", "a") as handle:
        handle.write("pred_mask/s_1.txt 20 0.5\n")  # a duplicate of the chair: a false positive below the TP
    (tmp_path / "pred").symlink_to(pred_dir, target_is_directory=True)
    (tmp_path / "gt").symlink_to(gt_dir, target_is_directory=True)
    out = tmp_path / "r.json"
    r = cli("ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt", "--output", out)
    assert r.code == 0, r.text
    results = json.loads(out.read_text())
    assert results["AP"] == 1.0 and list(results["per_scene"]) == ["s"]


def test_one_linked_prediction_file_the_user_names_is_followed(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path)
    (tmp_path / "named").mkdir()
    (tmp_path / "named" / "s.txt").symlink_to(pred_dir / "s.txt")
    (tmp_path / "named" / "pred_mask").symlink_to(pred_dir / "pred_mask", target_is_directory=True)
    r = cli("ap", "--pred-path", tmp_path / "named" / "s.txt", "--gt-path", gt_dir)
    # the file is the user's to follow; its masks are read relative to the folder they named, and must stay there
    assert r.code == 2 and r.lines == [
        f"error: {tmp_path / 'named' / 'pred_mask' / 's_0.txt'}: resolves to {pred_dir / 'pred_mask' / 's_0.txt'}, "
        f"outside the predictions folder {tmp_path / 'named'}; copy the file into {tmp_path / 'named'} instead of "
        "linking to it"
    ]
    (tmp_path / "named" / "pred_mask").unlink()
    (tmp_path / "named" / "pred_mask").mkdir()
    (tmp_path / "named" / "pred_mask" / "s_0.txt").write_bytes((pred_dir / "pred_mask" / "s_0.txt").read_bytes())
    out = tmp_path / "r.json"
    r = cli("ap", "--pred-path", tmp_path / "named" / "s.txt", "--gt-path", gt_dir, "--output", out)
    assert r.code == 0, r.text
    assert json.loads(out.read_text())["AP"] == 1.0


def test_ignore_mask_linked_outside_its_folder_is_refused(tmp_path: Path) -> None:
    from nvsmask3d.eval.score_files import evaluate_paths

    gt_dir, pred_dir = _scenes(tmp_path)
    secret = _outside(tmp_path)
    masks = tmp_path / "masks"
    masks.mkdir()
    (masks / "s.txt").symlink_to(secret)
    with pytest.raises(UserInputError) as exc:
        evaluate_paths(pred_dir, gt_dir, "replica", ignore_paths=masks)
    assert str(exc.value) == (f"{masks / 's.txt'}: resolves to {secret}, outside the ignore-mask folder {masks}; "
                              f"copy the file into {masks} instead of linking to it")


def test_resolve_inside(tmp_path: Path) -> None:
    from nvsmask3d.data.untrusted import resolve_inside

    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "a.txt").write_text("a")
    (tmp_path / "root" / "b.txt").symlink_to("a.txt")
    (tmp_path / "c.txt").write_text("c")
    (tmp_path / "root" / "c.txt").symlink_to(tmp_path / "c.txt")
    assert resolve_inside(tmp_path / "root" / "b.txt", tmp_path / "root", "folder") == tmp_path / "root" / "a.txt"
    assert resolve_inside(tmp_path / "root" / "new.txt", tmp_path / "root", "folder") == tmp_path / "root" / "new.txt"
    with pytest.raises(UserInputError) as exc:
        resolve_inside(tmp_path / "root" / "c.txt", tmp_path / "root", "test folder")
    assert str(exc.value) == (f"{tmp_path / 'root' / 'c.txt'}: resolves to {tmp_path / 'c.txt'}, outside the test "
                              f"folder {tmp_path / 'root'}; copy the file into {tmp_path / 'root'} instead of linking "
                              "to it")
    with pytest.raises(UserInputError):  # a lexical escape is outside too
        resolve_inside(tmp_path / "root" / ".." / "c.txt", tmp_path / "root", "folder")


# ------------------------------------------------------------------------------------------------ scenes


def test_extra_ground_truth_scene_is_refused(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path, gt_scenes=("s", "t"), pred_scenes=("s",))
    out = tmp_path / "r.json"
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir, "--output", out)
    assert r.code == 2 and r.lines == [
        f"error: {pred_dir}: no predictions for 1 of the 2 ground-truth scenes of {gt_dir} (t); the AP would count "
        "them as all missed. Pass --scenes to score only some scenes, or write an empty <scene>.txt for a scene "
        "with no predictions"
    ]
    assert not out.exists()


def test_extra_ground_truth_scene_yields_the_ap_asked_for(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path, gt_scenes=("s", "t"), pred_scenes=("s",))
    out = tmp_path / "r.json"
    # --scenes: the AP of that scene alone (100, where counting t as missed gave 50)
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir, "--scenes", "s", "--output", out)
    assert r.code == 0, r.text
    results = json.loads(out.read_text())
    assert (results["AP"], results["pooled"]["AP"], list(results["per_scene"])) == (1.0, 1.0, ["s"])
    # an empty prediction file says "no predictions for t": then t counts, all missed
    (pred_dir / "t.txt").write_text("")
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir, "--output", out)
    assert r.code == 0, r.text
    results = json.loads(out.read_text())
    assert (results["AP"], results["per_scene"]["s"]["AP"], results["per_scene"]["t"]["AP"]) == (0.5, 1.0, 0.0)


def test_one_prediction_file_scores_its_scene_alone(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path, gt_scenes=("s", "t"), pred_scenes=("s",))
    out = tmp_path / "r.json"
    r = cli("ap", "--pred-path", pred_dir / "s.txt", "--gt-path", gt_dir, "--output", out)
    assert r.code == 0, r.text
    results = json.loads(out.read_text())
    assert results["AP"] == 1.0 and list(results["per_scene"]) == ["s"]


def test_prediction_scene_without_ground_truth_is_refused(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path, gt_scenes=("s",), pred_scenes=("s", "u", "v"))
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir)
    assert r.code == 2 and r.lines == [f"error: {pred_dir / 'u.txt'}: no ground truth for scene u in {gt_dir} "
                                       "(and 1 more: v)"]
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir, "--scenes", "s", "u")
    assert r.code == 2 and r.lines == [f"error: --scenes: no ground truth for u in {gt_dir}"]
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir, "--scenes", "s")
    assert r.code == 0, r.text


def test_named_scene_without_predictions_is_refused(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path, gt_scenes=("s", "t"), pred_scenes=("s",))
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir, "--scenes", "s", "t")
    assert r.code == 2 and r.lines == [
        f"error: --scenes: no predictions for t in {pred_dir}; an empty <scene>.txt there scores a scene with no "
        "predictions (all its instances missed)"
    ]


def test_help_says_how_scenes_are_matched(cli) -> None:
    r = cli("ap", "--help")
    assert r.code == 0
    text = " ".join(r.text.replace("│", " ").split())
    assert ("--scenes {None}|{[STR [STR ...]]} Score these scenes alone (each needs a ground-truth and a prediction "
            "file). Default: the scenes of --pred-path, which must be those of --gt-path: a ground-truth scene "
            "without a prediction file is an error naming it, never silently counted as all missed") in text


def test_eval_refuses_scenes_with_and_without_ground_truth_together() -> None:
    from nvsmask3d.scripts.checks import CheckedScene, check_all_or_none_scored

    a = CheckedScene("a/config.yml", "room0", "replica", 10, True)
    b = CheckedScene("b/config.yml", "room1", "replica", 10, False)
    c = CheckedScene("c/config.yml", "room2", "replica", 10, False)
    with pytest.raises(UserInputError) as exc:
        check_all_or_none_scored([a, b, c])
    assert str(exc.value) == ("b/config.yml: scene room1 has no ground truth (and 1 more: room2), the other scenes "
                              "have: the AP would cover only those. Evaluate the scenes without ground truth in a run "
                              "of their own")
    check_all_or_none_scored([a])
    check_all_or_none_scored([b, c])  # labels only, no AP


# ------------------------------------------------------------------------------------------------ ids


def test_negative_ground_truth_id_is_refused(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path)
    lines = (gt_dir / "s.txt").read_text().splitlines()
    lines[2], lines[300] = "-100", "-1"
    (gt_dir / "s.txt").write_text("\n".join(lines) + "\n")
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir)
    assert r.code == 2 and r.lines == [
        f"error: {gt_dir / 's.txt'}:3: ground-truth id -100 is negative; ids are label_id * 1000 + instance, >= 0 "
        "(0: unlabelled) (and 1 more line)"
    ]


def test_ground_truth_id_beyond_64_bits_is_one_line(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path)
    lines = (gt_dir / "s.txt").read_text().splitlines()
    lines[1] = "99999999999999999999"
    (gt_dir / "s.txt").write_text("\n".join(lines) + "\n")
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir)
    assert r.code == 2 and r.lines == [f"error: {gt_dir / 's.txt'}:2: 99999999999999999999 does not fit a 64-bit "
                                       "integer"]


def test_eval_refuses_negative_ground_truth_before_labelling(tmp_path: Path) -> None:
    from nvsmask3d.scripts.checks import check_scene

    gt = tmp_path / "gt.txt"
    gt.write_text("1001\n-5\n0\n")
    trained = SimpleNamespace(name="s", metadata=SimpleNamespace(gt_path=gt),
                              scene=SimpleNamespace(points=torch.zeros(3, 3)))
    with pytest.raises(UserInputError) as exc:
        check_scene(trained, "c.yml", {}, export=False)
    assert str(exc.value) == (f"{gt}:2: ground-truth id -5 is negative; ids are label_id * 1000 + instance, >= 0 "
                              "(0: unlabelled)")


def test_negative_prediction_label_is_skipped_with_a_warning(cli, tmp_path: Path) -> None:
    gt_dir, pred_dir = _scenes(tmp_path)
    (pred_dir / "s.txt").write_text("pred_mask/s_0.txt -20 0.9\n")
    out = tmp_path / "r.json"
    r = cli("ap", "--pred-path", pred_dir, "--gt-path", gt_dir, "--output", out)
    assert r.code == 0, r.text
    assert "warning: 1 of 1 predictions have a label id outside --classes replica; skipped" in r.lines
    assert json.loads(out.read_text())["AP"] == 0.0
