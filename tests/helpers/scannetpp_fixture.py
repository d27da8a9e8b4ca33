"""Write a ScanNet++-layout scene from the demo scene (OpenYOLO3D Replica layout), for dataparser and GT tests.

The demo's cameras go through all three ScanNet++ pose carriers:

- DSLR: ``dslr/colmap/images.txt`` (COLMAP world-to-camera quaternions) + ``cameras.txt`` (one OPENCV_FISHEYE
  camera), both written by nerfstudio's COLMAP writers, ``dslr/nerfstudio/transforms_undistorted.json`` (PINHOLE = the demo K, ``transform_matrix`` in ScanNet++'s
  permuted OpenGL world) and ``transforms.json`` (fisheye), ``dslr/undistorted_images/DSC%05d.JPG`` (the demo
  frames), some frames ``is_bad``, a few ``test_frames``. ``dslr/render_depth/DSC%05d.png`` holds the demo depth
  (mm) resampled into the *fisheye* geometry, as the toolkit's mesh render would be: fisheye pixel p takes the demo
  depth at the nearest pinhole pixel of ``undistort(p)``.
- iPhone: ``iphone/rgb/frame_%06d.jpg`` (the demo frames upscaled 2x, intrinsics 2K), ``iphone/depth/frame_%06d.png``
  (the demo depth in mm at the demo resolution, i.e. half the RGB size, as the real 256x192 LiDAR maps are smaller
  than the 1920x1440 RGB), ``iphone/pose_intrinsic_imu.json`` (``aligned_pose`` = demo c2w; ``pose`` deliberately
  wrong).
- ``scans/mesh_aligned_0.05.ply`` (the demo mesh), ``mesh_aligned_0.05_mask.txt`` (every 97th vertex),
  ``segments.json`` (one segment per demo instance, segment 0 the room), ``segments_anno.json`` (group 0 the room as
  ``wall``, then one group per demo instance under its demo class name), and
  ``<root>/metadata/semantic_benchmark/{map_benchmark.csv, top100.txt, top100_instance.txt}``.
- ``<root>/ground_truth/<scene>.txt``: the instance GT the toolkit makes of that annotation (computed here
  independently of the converter: instance = the group's position, label = the mapped class's top-100 index).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np


def c2w_to_w2c_qt(c2w: np.ndarray):
    """COLMAP ``(qvec, tvec)`` world-to-camera (unit quaternion, w >= 0) of a camera-to-world 4x4 (the inverse of
    ``scannetpp_io.w2c_to_c2w``, for writing fixtures)."""
    from nerfstudio.data.utils import colmap_parsing_utils as colmap

    c2w = np.asarray(c2w, dtype=np.float64)
    R = c2w[:3, :3].T
    t = -R @ c2w[:3, 3]
    return np.asarray(colmap.rotmat2qvec(R), dtype=np.float64), t


def opencv_c2w_to_nerfstudio(c2w_cv: np.ndarray, applied_transform=None) -> np.ndarray:
    """The inverse of ``scannetpp_io.nerfstudio_to_opencv_c2w`` (for writing fixtures)."""
    from nvsmask3d.datasets.scannetpp.scannetpp_io import LEGACY_APPLIED_TRANSFORM

    c2w = np.asarray(c2w_cv, dtype=np.float64)
    A = LEGACY_APPLIED_TRANSFORM if applied_transform is None else np.asarray(applied_transform, dtype=np.float64)
    A4 = np.eye(4)
    A4[:3, :] = A[:3, :4]
    return A4 @ c2w @ np.diag([1.0, -1.0, -1.0, 1.0])

# Raw demo class -> ScanNet++ benchmark class, as written to map_benchmark.csv ("" keeps the name).
RAW_TO_BENCHMARK: Dict[str, str] = {
    "chair": "",
    "table": "",
    "bin": "trash can",
    "vase": "jar",
    "lamp": "table lamp",
    "tv-stand": "cabinet",
    "tv-screen": "tv",
    "cabinet": "",
    "box": "",
    "picture": "",
    "sofa": "",
    "pillow": "",
    "wall": "",
}
FISHEYE_DISTORTION = np.array([0.05, 0.01, 0.0, 0.0])
"""k1..k4 of the fixture's OPENCV_FISHEYE camera (same fx, fy, cx, cy as the demo's pinhole)."""
IPHONE_RGB_SCALE = 2
"""iPhone RGB frames are this many times the demo (= depth) resolution."""


@dataclass
class ScanNetppFixture:
    root: Path
    scene_id: str
    scene_dir: Path
    c2w_cv: np.ndarray
    """[F, 4, 4] demo camera-to-world (OpenCV) of every demo frame."""
    K: np.ndarray
    """[3, 3] demo intrinsics."""
    size: tuple
    """(width, height)."""
    dslr_names: List[str]
    """DSC%05d.JPG name of each demo frame."""
    bad_frames: Sequence[int]
    test_frames: Sequence[int]
    demo_depth_m: np.ndarray
    """[F, H, W] demo depth in metres."""
    gt: np.ndarray
    """[N] toolkit-style instance GT (top-100 label ids)."""
    num_points: int


def _matrix(path: Path) -> np.ndarray:
    return np.loadtxt(path, dtype=np.float64).reshape(4, 4)


def _write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image), path


def fisheye_depth(depth_mm: np.ndarray, K: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Resample a pinhole depth map (camera K) into the fisheye camera (K, D) of the same size, nearest pixel."""
    import cv2

    h, w = depth_mm.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    und = cv2.fisheye.undistortPoints(pts, K, D.reshape(4, 1)).reshape(-1, 2)
    pu = np.rint(K[0, 0] * und[:, 0] + K[0, 2]).astype(np.int64)
    pv = np.rint(K[1, 1] * und[:, 1] + K[1, 2]).astype(np.int64)
    ok = (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
    out = np.zeros(h * w, dtype=np.uint16)
    out[ok] = depth_mm[pv[ok], pu[ok]]
    return out.reshape(h, w)


def _read_demo(demo_root: Path, scene: str = "demo"):
    import cv2

    d = demo_root / scene
    n = len(list((d / "poses").glob("*.txt")))
    c2w = np.stack([_matrix(d / "poses" / f"{i}.txt") for i in range(n)])
    K = np.loadtxt(d / "intrinsics.txt")[:3, :3]
    K[:2, 2] += 0.5  # Replica's integer-centre K -> the continuous one ScanNet++ (COLMAP, nerfstudio JSON) uses
    depth = np.stack([cv2.imread(str(d / "depth" / f"{i}.png"), cv2.IMREAD_UNCHANGED) for i in range(n)])
    return d, c2w, K, depth.astype(np.float64) / 6553.5


def write_scannetpp_fixture(
    demo_root: Path,
    out_root: Path,
    scene_id: str = "0a1b2c3d4e",
    bad_frames: Sequence[int] = (3, 17),
    test_frames: Sequence[int] = (10, 40),
    render_depth: bool = True,
    write_gt: bool = True,
) -> ScanNetppFixture:
    """Write ``<out_root>/data/<scene_id>/...`` (see the module docstring) from the demo under ``demo_root``."""
    from nerfstudio.data.utils import colmap_parsing_utils as colmap

    from nvsmask3d.datasets.registry import get_class_list

    demo_dir, c2w, K, depth_m = _read_demo(Path(demo_root))
    num = len(c2w)
    h, w = depth_m.shape[1:]
    out_root = Path(out_root)
    scene = out_root / "data" / scene_id
    dslr, iphone, scans = scene / "dslr", scene / "iphone", scene / "scans"
    for folder in (dslr / "colmap", dslr / "nerfstudio", dslr / "undistorted_images", iphone / "rgb",
                   iphone / "depth", scans, out_root / "metadata" / "semantic_benchmark", out_root / "splits"):
        folder.mkdir(parents=True, exist_ok=True)
    (out_root / "splits" / "nvs_sem_val.txt").write_text(scene_id + "\n")
    depth_mm = np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype(np.uint16)

    # ---------------- scans, annotation, ground truth ----------------
    shutil.copyfile(demo_dir / "demo_mesh.ply", scans / "mesh_aligned_0.05.ply")
    demo_gt = np.loadtxt(Path(demo_root) / "ground_truth" / "demo.txt", dtype=np.int64)
    n_points = demo_gt.shape[0]
    (scans / "mesh_aligned_0.05_mask.txt").write_text("".join(f"{i}\n" for i in range(0, n_points, 97)))
    meta = json.loads((demo_dir / "demo_scene.json").read_text())
    instances = meta["instances"]  # in layout order, ids label*1000+k
    seg = np.zeros(n_points, dtype=np.int64)
    for k, inst in enumerate(instances):
        seg[demo_gt == inst["id"]] = k + 1
    (scans / "segments.json").write_text(json.dumps({"segIndices": seg.tolist()}))
    groups = [{"id": 0, "objectId": 0, "label": "wall", "segments": [0]}]
    groups += [{"id": k + 1, "objectId": k + 1, "label": inst["class"], "segments": [k + 1]}
               for k, inst in enumerate(instances)]
    (scans / "segments_anno.json").write_text(json.dumps({"segGroups": groups}))
    bench = out_root / "metadata" / "semantic_benchmark"
    rows = ["class,count,semantic_map_to,instance_map_to"]
    rows += [f"{raw},{10 + i},{target},{target}" for i, (raw, target) in enumerate(RAW_TO_BENCHMARK.items())]
    (bench / "map_benchmark.csv").write_text("\n".join(rows) + "\n")
    classes = get_class_list("scannetpp")
    (bench / "top100.txt").write_text("\n".join(classes.names) + "\n")
    (bench / "top100_instance.txt").write_text("\n".join(classes.eval_names) + "\n")
    gt = np.zeros(n_points, dtype=np.int64)
    for k, inst in enumerate(instances):
        name = RAW_TO_BENCHMARK[inst["class"]] or inst["class"]
        gt[seg == k + 1] = classes.names.index(name) * 1000 + (k + 1)
    if write_gt:
        (out_root / "ground_truth").mkdir(exist_ok=True)
        (out_root / "ground_truth" / f"{scene_id}.txt").write_text("".join(f"{v}\n" for v in gt.tolist()))

    # ---------------- DSLR ----------------
    names = [f"DSC{100 + i:05d}.JPG" for i in range(num)]
    fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    params = [fx, fy, cx, cy] + [float(v) for v in FISHEYE_DISTORTION]
    colmap.write_cameras_text({1: colmap.Camera(id=1, model="OPENCV_FISHEYE", width=w, height=h, params=params)},
                              str(dslr / "colmap" / "cameras.txt"))
    images = {}
    for i in range(num):
        q, t = c2w_to_w2c_qt(c2w[i])
        # every other image has 2D points (two observations), the others an empty points line
        xys = np.zeros((0, 2)) if i % 2 else np.array([[12.5, 7.25], [3.0, 4.0]])
        ids = np.zeros(0, np.int64) if i % 2 else np.array([-1, 17])
        images[i + 1] = colmap.Image(id=i + 1, qvec=[float(v) for v in q], tvec=[float(v) for v in t], camera_id=1,
                                     name=names[i], xys=xys, point3D_ids=ids)
    colmap.write_images_text(images, str(dslr / "colmap" / "images.txt"))

    def frame(i: int) -> dict:
        entry = {"file_path": names[i], "transform_matrix": opencv_c2w_to_nerfstudio(c2w[i]).tolist(),
                 "mask_path": names[i].replace(".JPG", ".png")}
        if i in bad_frames:
            entry["is_bad"] = True
        elif i % 3 == 0:
            entry["is_bad"] = False
        return entry

    base = {"fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": w, "h": h,
            "frames": [frame(i) for i in range(num) if i not in test_frames],
            "test_frames": [frame(i) for i in test_frames]}
    undist = dict(base, camera_model="PINHOLE", k1=0.0, k2=0.0, k3=0.0, k4=0.0)
    fisheye = {f"k{j + 1}": float(v) for j, v in enumerate(FISHEYE_DISTORTION)}
    dist = dict(base, camera_model="OPENCV_FISHEYE", **fisheye)
    (dslr / "nerfstudio" / "transforms_undistorted.json").write_text(json.dumps(undist, indent=1))
    (dslr / "nerfstudio" / "transforms.json").write_text(json.dumps(dist, indent=1))
    for i in range(num):
        shutil.copyfile(demo_dir / "color" / f"{i}.jpg", dslr / "undistorted_images" / names[i])
        if render_depth:
            _write_png(dslr / "render_depth" / names[i].replace(".JPG", ".png"),
                       fisheye_depth(depth_mm[i], K, FISHEYE_DISTORTION))

    # ---------------- iPhone ----------------
    # RGB at twice the demo resolution (intrinsics 2K), depth at the demo resolution: the depth is the demo's own,
    # so scaling the RGB intrinsics to the depth size must give back the demo camera exactly.
    import cv2

    K_rgb = K.copy()
    K_rgb[:2] *= IPHONE_RGB_SCALE
    poses = {}
    for i in range(num):
        stem = f"frame_{i:06d}"
        rgb = cv2.imread(str(demo_dir / "color" / f"{i}.jpg"), cv2.IMREAD_COLOR)
        big = cv2.resize(rgb, (w * IPHONE_RGB_SCALE, h * IPHONE_RGB_SCALE), interpolation=cv2.INTER_NEAREST)
        assert cv2.imwrite(str(iphone / "rgb" / f"{stem}.jpg"), big)
        _write_png(iphone / "depth" / f"{stem}.png", depth_mm[i])
        wrong = c2w[i].copy()
        wrong[:3, 3] += 5.0
        poses[stem] = {"timestamp": i / 60.0, "intrinsic": K_rgb.tolist(), "pose": wrong.tolist(),
                       "aligned_pose": c2w[i].tolist(), "imu": {"gravity": [0.0, 0.0, -9.81]}}
    (iphone / "pose_intrinsic_imu.json").write_text(json.dumps(poses))

    return ScanNetppFixture(
        root=out_root, scene_id=scene_id, scene_dir=scene, c2w_cv=c2w, K=K, size=(w, h), dslr_names=names,
        bad_frames=tuple(bad_frames), test_frames=tuple(test_frames), demo_depth_m=depth_m, gt=gt,
        num_points=n_points,
    )
