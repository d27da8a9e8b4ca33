"""An own capture written from the demo scene, in the form ``ns-process-data`` writes one: ``transforms.json``
(nerfstudio's OpenGL camera-to-world, ``fl_x``/``fl_y``/``cx``/``cy``/``w``/``h``), ``images/``, optionally
``depth/`` (16-bit millimetre PNGs, nerfstudio's convention) and ``sparse_pc.ply`` (the mesh vertices, so the demo's
ground truth indexes the points). For tests and benchmarks of ``nvsmask3d-capture``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
from PIL import Image

from nvsmask3d.data.io import read_depth_png, read_ply_points, write_ply_points
from nvsmask3d.datasets.capture.transforms import NERFSTUDIO_TO_OPENCV
from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig


def write_capture_from_demo(root: Path, scene: str, out: Path, depth: bool = True, ply: bool = True,
                            ground_truth: bool = True, downscale: int = 1, cache_dir: Optional[Path] = None,
                            colmap: bool = False) -> Path:
    """Write the Replica-layout demo scene ``root/scene`` as a capture folder ``out``; returns ``out``. Any scene
    the Replica dataparser reads will do (the real room0 frames too).

    ``depth``: also write the depth maps (``depth_file_path``); ``ply``: also the points (``ply_file_path``);
    ``ground_truth``: copy the demo's ground truth to ``out/ground_truth.txt`` (it indexes the PLY's vertices);
    ``downscale``: images (area-averaged) and depth maps (nearest) a factor smaller, the intrinsics to match, as a
    camera of that resolution would give them; ``cache_dir``: where the Replica dataparser puts a cloud it fuses;
    ``colmap``: give every frame a ``colmap_im_id``, as ns-process-data writes COLMAP's poses (whose unit counts
    as arbitrary).
    """
    parsed = ReplicaDataParserConfig(data=Path(root), sequence=scene, cache_dir=cache_dir).setup().parsed()
    out = Path(out)
    (out / "images").mkdir(parents=True)
    w, h = parsed.image_size
    small = (w // downscale, h // downscale)
    frames = []
    for i, image in enumerate(parsed.image_paths):
        name = f"frame_{i + 1:05d}{image.suffix}"
        if downscale == 1:
            shutil.copyfile(image, out / "images" / name)
        else:
            pixels = np.asarray(Image.open(image).convert("RGB"))
            Image.fromarray(cv2.resize(pixels, small, interpolation=cv2.INTER_AREA)).save(out / "images" / name)
        c2w_gl = parsed.c2w_cv[i] @ NERFSTUDIO_TO_OPENCV  # the matrix is its own inverse
        frame = {"file_path": f"images/{name}", "transform_matrix": c2w_gl.tolist()}
        if colmap:
            frame["colmap_im_id"] = i + 1
        if depth:
            (out / "depth").mkdir(exist_ok=True)
            metres = read_depth_png(parsed.meta.depth_filenames[i]) * parsed.meta.depth_unit_scale_factor
            if downscale != 1:
                metres = cv2.resize(metres.astype(np.float32), small, interpolation=cv2.INTER_NEAREST)
            Image.fromarray(np.round(metres * 1000.0).astype(np.uint16)).save(out / "depth" / f"frame_{i + 1:05d}.png")
            frame["depth_file_path"] = f"depth/frame_{i + 1:05d}.png"
        frames.append(frame)
    K = np.array(parsed.K[0], dtype=np.float64)
    K[:2] /= downscale  # pixel j centred on j + 0.5 (nerfstudio's convention, the one parsed.K is in)
    w, h = small
    meta = {"camera_model": "OPENCV", "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "w": w, "h": h,
            "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": frames,
            "applied_transform": np.eye(4)[:3].tolist()}
    if ply:
        shutil.copyfile(parsed.meta.points_path, out / "sparse_pc.ply")
        meta["ply_file_path"] = "sparse_pc.ply"
    (out / "transforms.json").write_text(json.dumps(meta, indent=2))
    if ground_truth and parsed.meta.gt_path is not None:
        shutil.copyfile(parsed.meta.gt_path, out / "ground_truth.txt")
    return out


def scale_capture(capture: Path, out: Path, factor: float) -> Path:
    """Copy the capture folder ``capture`` to ``out`` with the world scaled by ``factor``: the camera translations
    and the PLY's vertices multiplied by it (images, rotations and depth PNGs unchanged: read them with
    ``depth_unit_scale_factor`` × ``factor``, so the depth in scene units scales too). Returns ``out``."""
    shutil.copytree(capture, out)
    meta = json.loads((out / "transforms.json").read_text())
    for frame in meta["frames"]:
        c2w = np.asarray(frame["transform_matrix"], dtype=np.float64)
        c2w[:3, 3] *= factor
        frame["transform_matrix"] = c2w.tolist()
    (out / "transforms.json").write_text(json.dumps(meta, indent=2))
    if "ply_file_path" in meta:
        xyz, rgb = read_ply_points(out / meta["ply_file_path"])
        write_ply_points(out / meta["ply_file_path"], xyz.astype(np.float64) * factor, rgb)
    return out
