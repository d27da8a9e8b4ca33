"""A small ScanNet scene written in ScanNet's own formats, from a tiny demo room:

``<root>/scans/<scene>/``: ``color/<i>.jpg`` (the demo's frames), ``depth/<i>.png`` (uint16 mm) at another
resolution *and* another camera (``intrinsic/intrinsic_depth.txt``, principal point off the colour camera's scaled
one), ``intrinsic/intrinsic_color.txt`` (4x4, integer pixel centres), ``pose/<i>.txt`` (frame 3 all ``-inf``, as
ScanNet writes invalid poses), ``<scene>_vh_clean_2.ply`` (the demo mesh, with faces),
``<scene>_vh_clean_2.0.010000.segs.json`` and ``<scene>.aggregation.json``; ``<root>/scannetv2-labels.combined.tsv``,
``<root>/scannetv2_val.txt`` and ``<root>/scannet_masks/<scene>.pt`` (the demo's proposals).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Dict

import numpy as np

from helpers.benchmark_inputs import make_scenes

SCENE = "scene0000_00"
INVALID_FRAME = 3
DEPTH_SIZE = (40, 30)
TSV_HEADER = ("id", "raw_category", "category", "count", "nyu40id", "eigen13id", "nyuClass", "nyu40class")
# raw category -> (ScanNet200 id, NYU40 id, NYU40 class), as in scannetv2-labels.combined.tsv
TSV_ROWS = {"wall": (1, 1, "wall"), "chair": (2, 5, "chair"), "floor": (3, 2, "floor"), "table": (4, 7, "table"),
            "cabinet": (7, 3, "cabinet"), "box": (26, 29, "box"), "lamp": (28, 35, "lamp"),
            "tv stand": (51, 39, "otherfurniture"), "trash can": (56, 39, "otherfurniture"),
            "picture": (15, 11, "picture"), "couch": (6, 6, "sofa"), "pillow": (13, 18, "pillow"),
            "vase": (1300, 40, "otherprop")}  # vase: not one of the 200 classes
# demo class -> ScanNet raw category (names the tsv does not list stay unmapped: void)
RAW = {"chair": "chair", "table": "table", "cabinet": "cabinet", "box": "box", "lamp": "lamp", "tv-stand": "tv stand",
       "bin": "trash can", "vase": "vase", "picture": "picture", "sofa": "couch", "pillow": "pillow",
       "tv-screen": "tv screen"}  # "tv screen" is not in the tsv


def _matrix(m: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.9g}" for v in row) for row in m) + "\n"


def _depth_camera(K: np.ndarray, size, depth_size) -> np.ndarray:
    """A depth camera of the same centre that is *not* the colour camera scaled: principal point 1.5 px off."""
    Kd = K.copy()
    Kd[0] *= depth_size[0] / size[0]
    Kd[1] *= depth_size[1] / size[1]
    Kd[0, 2] += 1.5
    Kd[1, 2] -= 1.0
    return Kd


def _resample_depth(depth: np.ndarray, K: np.ndarray, Kd: np.ndarray, depth_size) -> np.ndarray:
    """The depth camera's map of the same scene: each depth pixel centre's ray read in the colour map (nearest)."""
    wd, hd = depth_size
    u, v = np.meshgrid(np.arange(wd) + 0.5, np.arange(hd) + 0.5)
    rays = np.linalg.inv(Kd) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    uc, vc, _ = K @ rays
    h, w = depth.shape
    inside = (uc >= 0) & (uc < w) & (vc >= 0) & (vc < h)
    out = np.zeros(u.size, depth.dtype)
    out[inside] = depth[vc[inside].astype(int), uc[inside].astype(int)]
    return out.reshape(hd, wd)


def write_scannet_scene(root: Path, seed: int = 0) -> Dict:
    """Write the scene under ``root`` (see the module docstring); returns what the tests compare against."""
    from PIL import Image

    from nvsmask3d.data import io as dio
    from nvsmask3d.data.intrinsics import integer_centre_to_continuous

    demo_root = make_scenes(root.parent / f"{root.name}_demo", {"d": seed})
    demo = demo_root / "d"
    scene_dir = root / "scans" / SCENE
    for sub in ("color", "depth", "pose", "intrinsic"):
        (scene_dir / sub).mkdir(parents=True)
    K_int = dio.read_intrinsics_txt(demo / "intrinsics.txt")  # integer-centre, as ScanNet writes it
    K = integer_centre_to_continuous(K_int)
    info = json.loads((demo / "demo_scene.json").read_text())
    size = (info["width"], info["height"])
    Kd = _depth_camera(K, size, DEPTH_SIZE)
    for name, matrix in (("intrinsic_color.txt", K), ("intrinsic_depth.txt", Kd)):
        m = np.eye(4)
        m[:3, :3] = matrix
        m[:2, 2] -= 0.5  # back to ScanNet's integer pixel centres
        (scene_dir / "intrinsic" / name).write_text(_matrix(m))
    frames = sorted(int(p.stem) for p in (demo / "color").glob("*.jpg"))
    for i in frames:
        shutil.copy(demo / "color" / f"{i}.jpg", scene_dir / "color" / f"{i}.jpg")
        depth_m = dio.read_depth_png(demo / "depth" / f"{i}.png") / 6553.5
        depth_mm = np.round(_resample_depth(depth_m, K, Kd, DEPTH_SIZE) * 1000.0).astype(np.uint16)
        Image.fromarray(depth_mm).save(scene_dir / "depth" / f"{i}.png")
        pose = dio.read_pose_txt(demo / "poses" / f"{i}.txt")
        text = "\n".join(["-inf -inf -inf -inf"] * 4) + "\n" if i == INVALID_FRAME else _matrix(pose)
        (scene_dir / "pose" / f"{i}.txt").write_text(text)
    shutil.copy(demo / "d_mesh.ply", scene_dir / f"{SCENE}_vh_clean_2.ply")
    (root / "scannet_masks").mkdir()
    shutil.copy(demo_root / "replica_masks" / "d.pt", root / "scannet_masks" / f"{SCENE}.pt")

    # Annotation: the demo's instances as objects (two segments each), the structure as a wall and a floor object,
    # the rest of its vertices unannotated.
    demo_gt = np.loadtxt(demo_root / "ground_truth" / "d.txt", dtype=np.int64)
    n = len(demo_gt)
    seg = np.zeros(n, np.int64)
    groups, next_seg = [], 0
    classes = {inst["id"]: inst["class"] for inst in info["instances"]}
    for obj_id, inst in enumerate(sorted(classes)):
        verts = np.flatnonzero(demo_gt == inst)
        seg[verts[::2]], seg[verts[1::2]] = next_seg, next_seg + 1
        groups.append({"id": obj_id, "objectId": obj_id, "segments": [next_seg, next_seg + 1],
                       "label": RAW.get(classes[inst], classes[inst])})
        next_seg += 2
    structure = np.flatnonzero(demo_gt == 0)
    thirds = np.array_split(structure, 3)
    for part in thirds:
        seg[part] = next_seg
        next_seg += 1
    for label, s in (("wall", next_seg - 3), ("floor", next_seg - 2)):
        groups.append({"id": len(groups), "objectId": len(groups), "segments": [s], "label": label})
    (scene_dir / f"{SCENE}_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"params": {"kThresh": "0.0001", "segMinVerts": "20"}, "sceneId": SCENE,
                    "segIndices": seg.tolist()}))
    (scene_dir / f"{SCENE}.aggregation.json").write_text(
        json.dumps({"sceneId": f"scannet.{SCENE}", "appId": "Aggregator.v2", "segGroups": groups,
                    "segmentsFile": f"scannet.{SCENE}_vh_clean_2.0.010000.segs.json"}))
    lines = ["\t".join(TSV_HEADER)] + [f"{i}\t{raw}\t{raw}\t1\t{nyu}\t0\t{raw}\t{nyu_class}"
                                       for raw, (i, nyu, nyu_class) in TSV_ROWS.items()]
    (root / "scannetv2-labels.combined.tsv").write_text("\n".join(lines) + "\n")
    (root / "scannetv2_val.txt").write_text(SCENE + "\n")
    return {"scene_dir": scene_dir, "K": K, "K_depth": Kd, "size": size, "frames": frames, "groups": groups,
            "seg": seg, "num_points": n, "demo_gt": demo_gt, "classes": classes}
