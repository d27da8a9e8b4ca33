"""Reading what ``ns-process-data`` writes: ``transforms.json`` (nerfstudio's data format) and the files it lists.

The format (nerfstudio's ``nerfstudio-data`` dataparser reads the same file): camera fields ``fl_x``, ``fl_y``,
``cx``, ``cy``, ``w``, ``h``, ``camera_model`` and distortion ``k1..k4``, ``p1``, ``p2`` at the top level, each of
which a frame may override; ``frames[]`` with ``file_path``, ``transform_matrix`` (4x4 camera-to-world, OpenGL
camera axes: x right, y up, z backward) and optionally ``depth_file_path``; ``ply_file_path`` (the points,
``sparse_pc.ply`` for COLMAP) and ``applied_transform`` (the world change ns-process-data already applied to both
poses and points, so it is only recorded). Intrinsics are in COLMAP's continuous pixel convention (pixel j covers
[j, j + 1)), which is the project's: nothing to shift.

Frames are taken in the order of their file paths, as nerfstudio's own dataparser sorts them. Every listed path is
resolved inside the capture folder (:func:`nvsmask3d.data.untrusted.resolve_listed`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np
from nerfstudio.cameras.cameras import CAMERA_MODEL_TO_TYPE, CameraType

from nvsmask3d.console import UserInputError
from nvsmask3d.data import io as dio
from nvsmask3d.data.untrusted import resolve_listed

TRANSFORMS_NAME = "transforms.json"
INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")

NERFSTUDIO_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiplying a nerfstudio (OpenGL-axes) camera-to-world by this gives the OpenCV-axes one (camera y and z
negated); it is its own inverse."""


def nerfstudio_c2w_to_opencv(c2w_gl: np.ndarray) -> np.ndarray:
    """The one conversion of a capture's poses: ``transform_matrix`` (OpenGL camera axes) to the OpenCV
    camera-to-world the nvsmask3d dataparsers hand on; the camera centre and the world frame are unchanged.

    Args:
        c2w_gl: [..., 4, 4] camera-to-world, OpenGL camera axes.

    Returns:
        [..., 4, 4] float64 camera-to-world, OpenCV camera axes.
    """
    c2w_gl = np.asarray(c2w_gl, dtype=np.float64)
    assert c2w_gl.shape[-2:] == (4, 4), c2w_gl.shape
    return c2w_gl @ NERFSTUDIO_TO_OPENCV


@dataclass
class CaptureFrame:
    """One frame of ``transforms.json`` (paths resolved inside the capture folder)."""

    image_path: Path
    depth_path: Optional[Path]
    c2w_gl: np.ndarray
    """[4, 4] ``transform_matrix`` as written (OpenGL camera axes)."""
    K: np.ndarray
    """[3, 3] at the frame's ``w`` x ``h``."""
    size: Tuple[int, int]
    """(w, h) the intrinsics are given for."""
    distortion: Dict[str, float]
    """The non-zero distortion coefficients."""
    name: str
    """The frame's ``file_path`` as written (messages)."""


@dataclass
class CaptureListing:
    """``transforms.json`` read and checked."""

    path: Path
    frames: List[CaptureFrame]
    camera_model: str
    ply_path: Optional[Path]
    applied_transform: Optional[np.ndarray]
    """[3, 4] or None."""
    colmap: bool = False
    """The poses are COLMAP's: a frame carries ``colmap_im_id``, as ns-process-data writes it for COLMAP and hloc
    reconstructions (whose unit is the reconstruction's own, not metres)."""


def _number(value: Any, key: str, where: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise UserInputError(f"{where}: {key} must be a number, got {value!r}") from None
    if not np.isfinite(number):
        raise UserInputError(f"{where}: {key} must be finite, got {value!r}")
    return number


def _camera(frame: Mapping, top: Mapping, where: str) -> Tuple[np.ndarray, Tuple[int, int], Dict[str, float]]:
    """K, (w, h) and the non-zero distortion of a frame: its own fields, else the top-level ones."""
    values = {}
    for key in INTRINSIC_KEYS:
        raw = frame.get(key, top.get(key))
        if raw is None:
            raise UserInputError(f"{where}: no {key} (neither in the frame nor at the top level of the file)")
        values[key] = _number(raw, key, where)
    w, h = int(round(values["w"])), int(round(values["h"]))
    if w < 1 or h < 1:
        raise UserInputError(f"{where}: image size w={w}, h={h} must be positive")
    K = np.array([[values["fl_x"], 0.0, values["cx"]], [0.0, values["fl_y"], values["cy"]], [0.0, 0.0, 1.0]])
    dio.check_camera_matrix(K, where)
    distortion = {}
    for key in DISTORTION_KEYS:
        raw = frame.get(key, top.get(key))
        if raw is not None and _number(raw, key, where) != 0.0:
            distortion[key] = float(raw)
    return K, (w, h), distortion


def _matrix(value: Any, shape: Tuple[int, int], key: str, where: str) -> np.ndarray:
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise UserInputError(f"{where}: {key} must be a {shape[0]}x{shape[1]} matrix of numbers") from None
    if matrix.shape != shape:
        raise UserInputError(f"{where}: {key} must be a {shape[0]}x{shape[1]} matrix, got shape {matrix.shape}")
    return matrix


def _listed(folder: Path, value: Any, key: str, where: str) -> Path:
    if not isinstance(value, str) or not value.strip():
        raise UserInputError(f"{where}: {key} must be a file path, got {value!r}")
    return resolve_listed(folder / value, folder, f"{key} of {where}")


def read_transforms(folder: Path, downscale_factor: int = 1) -> CaptureListing:
    """Read and check ``<folder>/transforms.json``.

    Args:
        folder: the capture folder ns-process-data wrote.
        downscale_factor: read the images from ``images_<factor>/`` (which ns-process-data also writes) instead of
            the listed ones; the intrinsics are rescaled to them by the caller.
    """
    folder = Path(folder)
    path = folder / TRANSFORMS_NAME
    meta = dio.read_json(path, "nerfstudio transforms file (ns-process-data writes it)")
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or not meta["frames"]:
        raise UserInputError(f"{path}: no frames (expected a 'frames' list, as ns-process-data writes it)")
    camera_model = str(meta.get("camera_model", "OPENCV"))
    camera_type = CAMERA_MODEL_TO_TYPE.get(camera_model)
    if camera_type != CameraType.PERSPECTIVE:
        raise UserInputError(
            f"{path}: camera_model {camera_model} is not a perspective camera; nvsmask3d-capture reads pinhole-like "
            "cameras (PINHOLE, OPENCV, ...): process the images with --camera-type perspective"
        )
    frames: List[CaptureFrame] = []
    colmap = False
    for k, frame in enumerate(meta["frames"]):
        where = f"{path} frame {k}"
        if not isinstance(frame, dict):
            raise UserInputError(f"{where}: expected an object with file_path and transform_matrix")
        if frame.get("camera_model", camera_model) != camera_model:
            raise UserInputError(f"{where}: camera_model {frame['camera_model']} differs from the file's {camera_model}")
        image = _listed(folder, frame.get("file_path"), "file_path", where)
        if downscale_factor > 1:  # nerfstudio's layout: images_<factor>/<name>
            image = resolve_listed(folder / f"images_{downscale_factor}" / image.name, folder, f"image of {where}")
        depth = frame.get("depth_file_path")
        depth_path = None if depth is None else _listed(folder, depth, "depth_file_path", where)
        K, size, distortion = _camera(frame, meta, where)
        c2w = _matrix(frame.get("transform_matrix"), (4, 4), "transform_matrix", where)
        frames.append(CaptureFrame(image, depth_path, c2w, K, size, distortion, str(frame.get("file_path"))))
        colmap = colmap or "colmap_im_id" in frame
    frames.sort(key=lambda f: f.name)
    ply = meta.get("ply_file_path")
    ply_path = None if ply is None else _listed(folder, ply, "ply_file_path", str(path))
    applied = meta.get("applied_transform")
    applied = None if applied is None else _matrix(applied, (3, 4), "applied_transform", str(path))
    return CaptureListing(path, frames, camera_model, ply_path, applied, colmap)
