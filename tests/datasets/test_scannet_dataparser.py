"""The ScanNet dataparser on a scene written in ScanNet's own formats, and the ground-truth conversion against
values derived by hand."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Dict

import numpy as np
import pytest
from helpers.scannet_fixture import INVALID_FRAME, SCENE, write_scannet_scene

from nvsmask3d.console import UserInputError
from nvsmask3d.datasets.scannet.scannet_gt import convert_scannet_annotation, read_label_map

TSV = ("id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class\n"
       "2\tchair\tchair\t4923\t5\t4\tchair\tchair\n"
       "1\twall\twall\t8277\t1\t12\twall\twall\n"
       "4\ttable\ttable\t1170\t7\t8\ttable\ttable\n"
       "1300\tvase\tvase\t20\t40\t\tvase\totherprop\n"
       "1301\tmystery\tmystery\t1\t\t\t\t\n")


def _write_annotation(tmp: Path):
    segs = tmp / "s_vh_clean_2.0.010000.segs.json"
    segs.write_text(json.dumps({"segIndices": [7, 7, 3, 3, 9, 9, 5, 5, 1, 1, 8, 8]}))
    agg = tmp / "s.aggregation.json"
    agg.write_text(json.dumps({"segGroups": [
        {"objectId": 0, "label": "chair", "segments": [7, 3]},     # vertices 0-3
        {"objectId": 1, "label": "wall", "segments": [9]},         # vertices 4-5
        {"objectId": 2, "label": "unknown thing", "segments": [5]},  # vertices 6-7: not in the tsv
        {"objectId": 3, "label": "table", "segments": [5, 1]},     # vertices 6-9: later object wins 6-7
        {"objectId": 4, "label": "vase", "segments": [42]},        # a segment no vertex has
    ]}))
    tsv = tmp / "labels.tsv"
    tsv.write_text(TSV)
    return segs, agg, tsv


def test_ground_truth_from_scannets_files_derived_by_hand(tmp_path):
    segs, agg, tsv = _write_annotation(tmp_path)
    # vertex:          0     1     2     3     4     5     6     7     8     9    10 11 (segment 8: unannotated)
    # ScanNet200 ids: chair 2, wall 1, table 4; instance = objectId + 1
    want200 = [2001, 2001, 2001, 2001, 1002, 1002, 4004, 4004, 4004, 4004, 0, 0]
    # NYU40 ids: chair 5, wall 1, table 7
    want20 = [5001, 5001, 5001, 5001, 1002, 1002, 7004, 7004, 7004, 7004, 0, 0]
    got200 = convert_scannet_annotation(segs, agg, read_label_map(tsv, "id"), 12)
    got20 = convert_scannet_annotation(segs, agg, read_label_map(tsv, "nyu40id"), 12)
    assert got200.tolist() == want200 and got20.tolist() == want20
    assert read_label_map(tsv, "nyu40id") == {"chair": 5, "wall": 1, "table": 7, "vase": 40}  # empty id: left out


def test_ground_truth_refusals_are_one_line(tmp_path):
    segs, agg, tsv = _write_annotation(tmp_path)
    with pytest.raises(UserInputError, match=re.escape(f"{segs}: 12 segIndices, expected 13 (one per mesh vertex)")):
        convert_scannet_annotation(segs, agg, read_label_map(tsv, "id"), 13)
    bad = tmp_path / "bad.tsv"
    bad.write_text("id\tname\n1\twall\n")
    with pytest.raises(UserInputError, match=re.escape(f"{bad}: expected a tab-separated table with columns "
                                                       "raw_category and nyu40id")):
        read_label_map(bad, "nyu40id")


@pytest.fixture(scope="module")
def scannet_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("scannet") / "root"
    return root, write_scannet_scene(root)


def _parse(root: Path, tmp: Path, **kw):
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig

    cfg = ScanNetDataParserConfig(data=root, sequence=SCENE, frame_stride=1, cache_dir=tmp / "cache", **kw)
    return cfg.setup().get_dataparser_outputs("train")


def test_the_sens_layout_two_cameras_and_the_inf_pose(scannet_root, tmp_path, capsys):
    from nvsmask3d.data.scene_metadata import SceneMetadata

    root, info = scannet_root
    outputs = _parse(root, tmp_path)
    meta = SceneMetadata.of(outputs.metadata)
    out = capsys.readouterr().out
    assert f"dropping 1 frame(s) with non-finite poses: pose/{INVALID_FRAME}.txt" in " ".join(out.split())
    assert (meta.dataset, meta.layout, meta.defaults.class_list) == ("scannet200", "sens", "scannet200")
    assert (meta.defaults.top_k, meta.defaults.depth_tolerance) == (5, 0.2)
    assert meta.frame_indices == [i for i in info["frames"] if i != INVALID_FRAME]
    assert meta.depth_size == (40, 30) and np.allclose(meta.depth_K, info["K_depth"], atol=1e-6)
    K = outputs.cameras.get_intrinsics_matrices()[0].double().numpy()
    assert np.allclose(K, info["K"], atol=1e-4)  # ScanNet's integer-centre K, +0.5 on the principal point
    assert int(outputs.cameras.width[0]) == info["size"][0] and len(outputs.metadata["points3D_xyz"]) == info[
        "num_points"]
    assert meta.proposals_path == root / "scannet_masks" / f"{SCENE}.pt"
    gt = np.loadtxt(meta.gt_path, dtype=np.int64)
    for obj in info["groups"]:  # converted ids: the tsv's ScanNet200 id * 1000 + objectId + 1, or void
        verts = np.isin(info["seg"], obj["segments"])
        expected = {"chair": 2, "table": 4, "lamp": 28, "couch": 6, "wall": 1, "floor": 3, "vase": 1300}.get(
            obj["label"])
        if expected is not None:
            assert set(gt[verts].tolist()) == {expected * 1000 + obj["objectId"] + 1}, obj["label"]
        elif obj["label"] == "tv screen":
            assert set(gt[verts].tolist()) == {obj["objectId"] + 1}  # not in the tsv: label 0, void
    # the same ids under the benchmark's name, for `nvsmask3d ap --gt-path`
    named = meta.gt_path.parent / "ground_truth_scannet200" / f"{SCENE}.txt"
    assert named.read_bytes() == meta.gt_path.read_bytes()


def test_scannet20_labels_with_nyu40_ids(scannet_root, tmp_path):
    from nvsmask3d.data.scene_metadata import SceneMetadata

    root, info = scannet_root
    meta = SceneMetadata.of(_parse(root, tmp_path, classes="scannet20").metadata)
    assert (meta.dataset, meta.defaults.class_list) == ("scannet", "scannet20")
    gt = np.loadtxt(meta.gt_path, dtype=np.int64)
    chair = next(g for g in info["groups"] if g["label"] == "chair")
    assert set(gt[np.isin(info["seg"], chair["segments"])].tolist()) == {5000 + chair["objectId"] + 1}


def test_the_openyolo3d_layout_uses_the_colour_camera_scaled(scannet_root, tmp_path):
    from nvsmask3d.data.scene_metadata import SceneMetadata

    root, info = scannet_root
    copy = tmp_path / "oy" / SCENE
    src = info["scene_dir"]
    for sub in ("color", "depth"):
        shutil.copytree(src / sub, copy / sub)
    shutil.copytree(src / "pose", copy / "poses")
    shutil.copy(src / "intrinsic" / "intrinsic_color.txt", copy / "intrinsics.txt")
    shutil.copy(src / f"{SCENE}_vh_clean_2.ply", copy / f"{SCENE}_vh_clean_2.ply")
    (tmp_path / "oy" / "ground_truth").mkdir()
    (tmp_path / "oy" / "ground_truth" / f"{SCENE}.txt").write_text("0\n" * info["num_points"])
    meta = SceneMetadata.of(_parse(tmp_path / "oy", tmp_path).metadata)
    assert (meta.layout, meta.depth_K, meta.gt_path) == ("openyolo3d", None,
                                                         tmp_path / "oy" / "ground_truth" / f"{SCENE}.txt")


def test_a_missing_depth_map_and_a_root_without_sequence_are_one_line(scannet_root, tmp_path):
    root, info = scannet_root
    copy = tmp_path / "r"
    shutil.copytree(root, copy)
    (copy / "scans" / SCENE / "depth" / "5.png").unlink()
    with pytest.raises(UserInputError, match=re.escape(f"{copy / 'scans' / SCENE / 'depth'}: no depth map for 1 "
                                                       "selected frame(s): 5")):
        _parse(copy, tmp_path)
    from nvsmask3d.datasets.scannet.dataparser import resolve_scene_dir

    with pytest.raises(UserInputError, match=re.escape(f"{copy}: is a dataset root; pass --sequence, e.g. one of: "
                                                       f"{SCENE}")):
        resolve_scene_dir(copy, None)


def test_the_profiles_registry_and_entry_point():
    import tomllib

    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.datasets.scannet.dataparser import scannet_dataparser

    assert get_profile("scannet200").defaults.class_list == "scannet200"
    assert get_profile("ScanNet").defaults.class_list == get_profile("scannet20").defaults.class_list == "scannet20"
    assert get_profile("scannet200").frame_stride == 10
    project = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
    entry = project["project"]["entry-points"]["nerfstudio.dataparser_configs"]["nvsmask3d-scannet"]
    assert entry == "nvsmask3d.datasets.scannet.dataparser:scannet_dataparser"
    assert scannet_dataparser.config.classes == "scannet200"


def _openmask3d_copy(root: Path, size, camera=(1296, 968), scene_txt: bool = False) -> Dict:
    """The fixture's scene as OpenMask3D's copy of ScanNet has it: ``intrinsic_color.txt`` describes the colour
    camera at ``camera`` (ScanNet's 1296x968), the colour frames are saved at ``size`` (640x480). With
    ``scene_txt`` the scan's ``<scene>.txt`` names the camera's size. Returns the fixture's info and ``K_file``,
    the continuous-convention K at ``camera``."""
    from PIL import Image

    from nvsmask3d.data.intrinsics import scale_intrinsics

    info = write_scannet_scene(root)
    scene_dir = info["scene_dir"]
    K_file = scale_intrinsics(info["K"], info["size"], camera)
    m = np.eye(4)
    m[:3, :3] = K_file
    m[:2, 2] -= 0.5  # ScanNet's integer pixel centres
    (scene_dir / "intrinsic" / "intrinsic_color.txt").write_text(
        "\n".join(" ".join(f"{v:.9f}" for v in row) for row in m) + "\n")
    for path in (scene_dir / "color").glob("*.jpg"):
        Image.open(path).resize(size).save(path)
    if scene_txt:
        (scene_dir / f"{SCENE}.txt").write_text(f"colorHeight = {camera[1]}\ncolorWidth = {camera[0]}\n"
                                               "depthHeight = 30\ndepthWidth = 40\n")
    return {**info, "K_file": K_file}


def test_openmask3ds_640x480_copy_reads_with_the_colour_intrinsics_scaled(tmp_path, capsys):
    from nvsmask3d.data.intrinsics import scale_intrinsics
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig, scan_scene

    root = tmp_path / "root"
    info = _openmask3d_copy(root, (640, 480))
    expected = scale_intrinsics(info["K_file"], (1296, 968), (640, 480))
    # per axis: fx, cx by 640/1296, fy, cy by 480/968
    assert expected[0, 0] == pytest.approx(info["K_file"][0, 0] * 640 / 1296, abs=1e-9)
    assert expected[1, 1] == pytest.approx(info["K_file"][1, 1] * 480 / 968, abs=1e-9)
    cfg = ScanNetDataParserConfig(data=root, sequence=SCENE, frame_stride=1, cache_dir=tmp_path / "cache")
    scene = scan_scene(info["scene_dir"], cfg)
    assert scene.image_size == (640, 480)
    np.testing.assert_allclose(scene.K, expected, rtol=0, atol=1e-6)
    capsys.readouterr()
    outputs = _parse(root, tmp_path)  # the whole parse: one note, naming both sizes
    out = " ".join(capsys.readouterr().out.split())
    note = "describes the 1296x968 colour camera and the colour images are 640x480"
    assert out.count(note) == 1, out
    K = outputs.cameras.get_intrinsics_matrices()[0].double().numpy()
    np.testing.assert_allclose(K, expected, rtol=1e-6, atol=1e-4)  # the cameras hold float32
    assert (int(outputs.cameras.width[0]), int(outputs.cameras.height[0])) == (640, 480)


def test_the_scans_own_colour_size_and_intrinsics_size_still_rule(tmp_path, capsys):
    from nvsmask3d.data.intrinsics import scale_intrinsics
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig, scan_scene

    root = tmp_path / "root"
    info = _openmask3d_copy(root, (640, 480), camera=(1280, 960), scene_txt=True)  # <scene>.txt: 1280x960
    cfg = ScanNetDataParserConfig(data=root, sequence=SCENE, frame_stride=1, cache_dir=tmp_path / "cache")
    scene = scan_scene(info["scene_dir"], cfg)
    np.testing.assert_allclose(scene.K, scale_intrinsics(info["K_file"], (1280, 960), (640, 480)), atol=1e-6)
    assert "describes the 1280x960 colour camera" in " ".join(capsys.readouterr().out.split())
    # --intrinsics-size names the size itself: no note, the same matrix
    cfg = ScanNetDataParserConfig(data=root, sequence=SCENE, frame_stride=1, cache_dir=tmp_path / "cache",
                                  intrinsics_size=(1280, 960))
    np.testing.assert_allclose(scan_scene(info["scene_dir"], cfg).K, scene.K, rtol=0, atol=1e-12)
    assert "colour camera and the colour images" not in capsys.readouterr().out


def test_colour_frames_of_another_aspect_than_the_camera_are_refused(tmp_path):
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig, scan_scene

    root = tmp_path / "root"
    info = _openmask3d_copy(root, (640, 360))  # 16:9 frames of the 4:3 camera: scaling would stretch an axis
    cfg = ScanNetDataParserConfig(data=root, sequence=SCENE, frame_stride=1, cache_dir=tmp_path / "cache")
    path = info["scene_dir"] / "intrinsic" / "intrinsic_color.txt"
    first = info["scene_dir"] / "color" / "0.jpg"
    with pytest.raises(UserInputError) as err:
        scan_scene(info["scene_dir"], cfg)
    assert str(err.value) == (
        f"{path} (ScanNet's 1296x968 colour camera): intrinsics are for 1296x968 (aspect 1.339) but {first} is "
        "640x360 (aspect 1.778): not a rescaled copy of the frame they describe, so scaling them would stretch one "
        "axis; give the image's own w, h and intrinsics")
