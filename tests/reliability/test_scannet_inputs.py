"""ScanNet says what is missing or wrong, in one line and with the user's files byte-identical: an annotation
without its label table, an aggregation of another scene, intrinsics of another resolution (and a
``--intrinsics-size`` of another aspect), and a mesh, annotation, label table or ground-truth file reached through a
link that leaves its folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers.refused_inputs import ns_train, one_error_line, tree_digest
from helpers.scannet_fixture import SCENE, write_scannet_scene

from nvsmask3d.console import UserInputError


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("scannet") / "root"
    return root, write_scannet_scene(root)


@pytest.fixture
def scannet(written, tmp_path: Path):
    """A copy of the fixture's dataset root to change: (root, scene folder, what the fixture wrote)."""
    root, info = written
    copy = tmp_path / "root"
    shutil.copytree(root, copy, symlinks=True)
    return copy, copy / "scans" / SCENE, info


def _parse(root: Path, cache: Path, **kw):
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig

    cfg = ScanNetDataParserConfig(data=root, sequence=SCENE, frame_stride=1, cache_dir=cache, **kw)
    return cfg.setup().get_dataparser_outputs("train")


def _refusal(root: Path, cache: Path, **kw) -> str:
    with pytest.raises(UserInputError) as err:
        _parse(root, cache, **kw)
    return str(err.value)


def _write_K(path: Path, K: np.ndarray) -> None:
    """A 4x4 ScanNet intrinsics file (integer pixel centres) of a continuous-convention K."""
    m = np.eye(4)
    m[:3, :3] = K
    m[:2, 2] -= 0.5
    path.write_text("\n".join(" ".join(f"{v:.9g}" for v in row) for row in m) + "\n")


def test_an_annotation_without_its_label_table_stops_ns_train_in_one_line(scannet, tmp_path: Path) -> None:
    root, scene_dir, _ = scannet
    (root / "scannetv2-labels.combined.tsv").unlink()
    before = tree_digest(root)
    out = tmp_path / "out"
    proc = ns_train(out, ["nvsmask3d-scannet", "--data", root, "--sequence", SCENE, "--frame-stride", "1"])
    assert one_error_line(proc) == (
        f"error: {scene_dir}: has ScanNet's annotation ({SCENE}_vh_clean_2.0.010000.segs.json, "
        f"{SCENE}.aggregation.json) but not its label table scannetv2-labels.combined.tsv (not in the scene folder "
        "nor the 3 folders above it), so no ground truth; pass --labels-tsv FILE, or --gt-from-annotation False to "
        "train without ground truth")
    assert tree_digest(root) == before
    assert list(out.rglob("*.ckpt")) == [] and list(out.rglob("*_gt_*.txt")) == []


def test_without_annotation_the_scene_simply_has_no_ground_truth(scannet, tmp_path: Path) -> None:
    root, scene_dir, _ = scannet
    (root / "scannetv2-labels.combined.tsv").unlink()
    (scene_dir / f"{SCENE}.aggregation.json").unlink()
    assert _parse(root, tmp_path / "cache").metadata["scene"].gt_path is None
    assert _parse(root, tmp_path / "cache2", gt_from_annotation=False).metadata["scene"].gt_path is None


def test_an_aggregation_of_another_scene_is_one_line(scannet, tmp_path: Path) -> None:
    root, scene_dir, _ = scannet
    agg = scene_dir / f"{SCENE}.aggregation.json"
    data = json.loads(agg.read_text())
    data["sceneId"] = "scannet.scene0011_00"
    agg.write_text(json.dumps(data))
    before = tree_digest(root)
    assert _refusal(root, tmp_path / "cache") == (
        f"{agg}: sceneId 'scannet.scene0011_00' names another scene than {SCENE}; restore {SCENE}'s own "
        f"{agg.name} from the ScanNet download")
    assert tree_digest(root) == before and not (tmp_path / "cache").exists()


def test_colour_intrinsics_of_another_resolution_are_one_line_naming_the_size(scannet, tmp_path: Path) -> None:
    root, scene_dir, info = scannet
    (w, h), K = info["size"], info["K"]
    half = K.copy()
    half[:2] *= 0.5  # the same camera at half the size: the principal point in the images' top-left quarter
    path = scene_dir / "intrinsic" / "intrinsic_color.txt"
    _write_K(path, half)
    before = tree_digest(root)
    off = 100 * max(abs(half[0, 2] / w - 0.5), abs(half[1, 2] / h - 0.5))
    assert _refusal(root, tmp_path / "cache") == (
        f"{path}: principal point ({half[0, 2]:.1f}, {half[1, 2]:.1f}) is {off:.0f} % off the centre of the {w}x{h} "
        f"colour images (at most 10 %): the intrinsics are for about {w // 2}x{h // 2}; pass --intrinsics-size "
        f"{w // 2} {h // 2} if the images were resized from that size")
    assert tree_digest(root) == before and not (tmp_path / "cache").exists()
    # what the line says to pass: the camera scaled to the images, as the fixture wrote it
    outputs = _parse(root, tmp_path / "cache", intrinsics_size=(w // 2, h // 2))
    np.testing.assert_allclose(outputs.cameras.get_intrinsics_matrices()[0].double().numpy(), K, atol=1e-4)


def test_an_intrinsics_size_of_another_aspect_is_one_line(scannet, tmp_path: Path) -> None:
    root, scene_dir, info = scannet
    w, h = info["size"]
    before = tree_digest(root)
    assert _refusal(root, tmp_path / "cache", intrinsics_size=(w, w)) == (
        f"--intrinsics-size {w} {w}: intrinsics are for {w}x{w} (aspect 1.000) but {scene_dir / 'color' / '0.jpg'} "
        f"is {w}x{h} (aspect {w / h:.3f}): not a rescaled copy of the frame they describe, so scaling them would "
        "stretch one axis; give the image's own w, h and intrinsics")
    assert tree_digest(root) == before and not (tmp_path / "cache").exists()


def test_depth_intrinsics_of_another_resolution_are_one_line(scannet, tmp_path: Path) -> None:
    root, scene_dir, info = scannet
    double = info["K_depth"].copy()
    double[:2] *= 2.0  # for depth maps twice as large: the principal point at the maps' far corner
    path = scene_dir / "intrinsic" / "intrinsic_depth.txt"
    _write_K(path, double)
    wd, hd = 40, 30
    off = 100 * max(abs(double[0, 2] / wd - 0.5), abs(double[1, 2] / hd - 0.5))
    made_for = (round(2 * double[0, 2]), round(2 * double[1, 2]))
    assert _refusal(root, tmp_path / "cache") == (
        f"{path}: principal point ({double[0, 2]:.1f}, {double[1, 2]:.1f}) is {off:.0f} % off the centre of the "
        f"{wd}x{hd} depth maps (at most 10 %): the intrinsics are for about {made_for[0]}x{made_for[1]}; give the "
        "depth maps the intrinsics of their own camera")


@pytest.mark.parametrize("name, what", [
    (f"scans/{SCENE}/{SCENE}_vh_clean_2.ply", "mesh of the scene"),
    (f"scans/{SCENE}/{SCENE}.aggregation.json", "annotation file of the scene"),
    (f"scans/{SCENE}/{SCENE}_vh_clean_2.0.010000.segs.json", "annotation file of the scene"),
    ("scannetv2-labels.combined.tsv", "label table"),
    (f"ground_truth/{SCENE}.txt", "ground-truth file of the dataset"),
])
def test_a_file_reached_through_a_link_out_of_its_folder_is_one_line(scannet, tmp_path: Path, name: str,
                                                                    what: str) -> None:
    root, scene_dir, info = scannet
    link = root / name
    outside = tmp_path / "elsewhere" / link.name
    outside.parent.mkdir()
    if link.exists():
        shutil.move(link, outside)
    else:  # Open-YOLO 3D's ground truth beside the scenes
        link.parent.mkdir()
        outside.write_text("0\n" * info["num_points"])
    link.symlink_to(outside)
    folder = {"mesh of the scene": scene_dir, "annotation file of the scene": scene_dir, "label table": root,
              "ground-truth file of the dataset": root / "ground_truth"}[what]
    before, elsewhere = tree_digest(root), tree_digest(outside.parent)
    assert _refusal(root, tmp_path / "cache") == (
        f"{link}: {what} leads outside {folder} (it resolves to {outside}); only files inside it are read")
    assert tree_digest(root) == before and tree_digest(outside.parent) == elsewhere
    assert not (tmp_path / "cache").exists()


def test_a_linked_dataset_root_is_still_read(written, tmp_path: Path) -> None:
    root, info = written
    linked = tmp_path / "linked"
    linked.symlink_to(root)  # the whole dataset elsewhere: its files stay inside their (resolved) folders
    meta = _parse(linked, tmp_path / "cache").metadata["scene"]
    assert meta.points_source == "mesh" and meta.gt_path is not None
