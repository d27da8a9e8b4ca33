"""Own captures say what is wrong: a frame whose listed w x h is swapped or of another aspect than its image is one
line naming the frame (the same aspect at another scale still scales the intrinsics); ``--classes`` picks the class
list, and ground-truth ids outside it are one line. Each refusal leaves the user's files byte-identical."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers.refused_inputs import ns_train, one_error_line, tree_digest

from nvsmask3d.console import UserInputError


@pytest.fixture
def capture(tiny_demo_root: Path, tmp_path: Path) -> Path:
    """The tiny demo as a capture with its PLY and ground truth (Replica label ids), no depth."""
    from nvsmask3d.testing.capture import write_capture_from_demo

    return write_capture_from_demo(tiny_demo_root, "demo", tmp_path / "capture", depth=False, ply=True)


def _edit_transforms(capture: Path, change) -> None:
    path = capture / "transforms.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def _parse(capture: Path, cache: Path, **kwargs):
    from nvsmask3d.datasets.capture.dataparser import CaptureDataParserConfig

    return CaptureDataParserConfig(data=capture, cache_dir=cache, **kwargs).setup().get_dataparser_outputs("train")


def _refusal(capture: Path, cache: Path, **kwargs) -> str:
    with pytest.raises(UserInputError) as err:
        _parse(capture, cache, **kwargs)
    return str(err.value)


def test_a_frame_with_w_and_h_swapped_stops_ns_train_in_one_line(capture: Path, tmp_path: Path) -> None:
    def swap(meta):
        meta["frames"][3].update(w=48, h=64)  # a turned frame: its own w, h, the image still 64 x 48

    _edit_transforms(capture, swap)
    before = tree_digest(capture)
    out = tmp_path / "out"
    proc = ns_train(out, ["nvsmask3d-capture", "--data", capture])
    assert one_error_line(proc) == (
        f"error: {capture / 'transforms.json'} frame images/frame_00004.jpg: intrinsics are for 48x64 but "
        f"{capture / 'images' / 'frame_00004.jpg'} is 64x48: w and h are swapped (a frame turned after its "
        "intrinsics were written); turn the image back, or give it intrinsics of its own")
    assert tree_digest(capture) == before
    assert list(out.rglob("*.ckpt")) == [] and list(out.rglob("*.npz")) == []  # no proposals generated


def test_a_listed_size_of_another_aspect_is_one_line_naming_the_first_frame(capture: Path, tmp_path: Path) -> None:
    def square(meta):
        meta.update(w=64, h=64)

    _edit_transforms(capture, square)
    before = tree_digest(capture)
    assert _refusal(capture, tmp_path / "cache") == (
        f"{capture / 'transforms.json'} frame images/frame_00001.jpg: intrinsics are for 64x64 (aspect 1.000) but "
        f"{capture / 'images' / 'frame_00001.jpg'} is 64x48 (aspect 1.333): not a rescaled copy of the frame they "
        "describe, so scaling them would stretch one axis; give the image's own w, h and intrinsics")
    assert tree_digest(capture) == before and not (tmp_path / "cache").exists()


@pytest.mark.parametrize("w, h", [(128, 96), (129, 97)])  # twice the size; and sides rounded as a downscale rounds
def test_the_same_aspect_at_another_scale_still_scales_the_intrinsics(capture: Path, tmp_path: Path, w: int,
                                                                      h: int) -> None:
    meta = json.loads((capture / "transforms.json").read_text())
    fx, fy, cx, cy = (meta[k] for k in ("fl_x", "fl_y", "cx", "cy"))

    def larger(meta):
        meta.update(w=w, h=h, fl_x=fx * w / 64, fl_y=fy * h / 48, cx=cx * w / 64, cy=cy * h / 48)

    _edit_transforms(capture, larger)
    cameras = _parse(capture, tmp_path / "cache").cameras
    assert (int(cameras.width[0]), int(cameras.height[0])) == (64, 48)
    for key, want in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)):
        np.testing.assert_allclose(getattr(cameras, key).numpy(), want, rtol=1e-6)


def test_classes_picks_the_list_the_ground_truth_is_scored_against(capture: Path, tmp_path: Path) -> None:
    gt = capture / "ground_truth.txt"
    default = _parse(capture, tmp_path / "a", gt_path=gt).metadata["scene"]
    assert default.defaults.class_list == "scannetpp"  # as before: ScanNet++'s classes
    replica = _parse(capture, tmp_path / "b", gt_path=gt, classes="replica").metadata["scene"]
    assert (replica.dataset, replica.defaults.class_list, replica.gt_path) == ("capture", "replica", gt)
    assert (replica.defaults.top_k, replica.defaults.depth_tolerance) == (5, 0.05)  # the capture's own settings


def test_ground_truth_ids_outside_the_chosen_list_stop_ns_train_in_one_line(capture: Path, tmp_path: Path) -> None:
    gt = capture / "ground_truth.txt"
    ids = np.loadtxt(gt, dtype=np.int64)
    ids[ids >= 1000] = 1191 * 1000 + ids[ids >= 1000] % 1000  # every object a ScanNet200 'dumbbell' (id 1191)
    gt.write_text("".join(f"{v}\n" for v in ids.tolist()))
    before = tree_digest(capture)
    out = tmp_path / "out"
    proc = ns_train(out, ["nvsmask3d-capture", "--data", capture, "--gt-path", gt])
    assert one_error_line(proc) == (
        f"error: --gt-path {gt}: label id 1191 is not a class of --classes scannetpp; pass the --classes it was "
        "labelled with (lists that hold all its ids: scannet200)")
    assert tree_digest(capture) == before
    assert list(out.rglob("*.ckpt")) == [] and list(out.rglob("*.npz")) == []


def test_foreign_ids_that_no_list_holds_and_a_wrong_line_count_are_one_line(capture: Path, tmp_path: Path) -> None:
    gt = capture / "ground_truth.txt"
    ids = np.loadtxt(gt, dtype=np.int64)
    assert set((ids[ids >= 1000] // 1000).tolist()) <= set(range(100))  # Replica's ids: all ScanNet++ ids too
    ids[np.flatnonzero(ids >= 1000)[0]] = 5000 * 1000 + 1  # one point of a class no list has
    gt.write_text("".join(f"{v}\n" for v in ids.tolist()))
    before = tree_digest(capture)
    assert _refusal(capture, tmp_path / "cache", gt_path=gt) == (
        f"--gt-path {gt}: label id 5000 is not a class of --classes scannetpp; no packaged class list holds all its "
        "ids")
    short = tmp_path / "short.txt"
    short.write_text("0\n" * 10)
    assert _refusal(capture, tmp_path / "cache", gt_path=short) == (
        f"--gt-path {short}: 10 lines, expected {len(ids)} (one per point of {capture / 'sparse_pc.ply'})")
    assert tree_digest(capture) == before and not (tmp_path / "cache").exists()


def test_an_unknown_class_list_is_one_line_before_any_work(capture: Path, tmp_path: Path) -> None:
    assert _refusal(capture, tmp_path / "cache", classes="coco") == (
        "unknown class list 'coco': choose one of replica, scannetpp, scannet200, scannet20, scannet")
    assert not (tmp_path / "cache").exists()
