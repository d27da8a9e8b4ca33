"""Plain readers for the ScanNet++ release: COLMAP text models, nerfstudio transforms, iPhone poses.

COLMAP text models are parsed by nerfstudio's ``colmap_parsing_utils`` (its quaternion conversions too); this
module checks them and converts them to our records. Every reader raises
:class:`nvsmask3d.console.UserInputError` with one line naming the file and what was expected.

Conventions:

- COLMAP ``images.txt`` holds world-to-camera poses (``QW QX QY QZ TX TY TZ``, Hamilton quaternion, OpenCV camera
  axes); the world is the ScanNet++ mesh frame in metres.
- ScanNet++'s nerfstudio JSONs (``dslr/nerfstudio/transforms*.json``) store ``transform_matrix`` as OpenGL
  camera-to-world in a *permuted* world: ``T = A @ c2w_gl`` where ``A`` is the JSON's ``applied_transform`` when it
  has one, else nerfstudio's legacy COLMAP convention ``A = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]`` (x and y swapped,
  z negated; this is what the ScanNet++ files use). :func:`nerfstudio_to_opencv_c2w` undoes it.
- ``iphone/pose_intrinsic_imu.json`` maps ``frame_%06d`` to ``intrinsic`` (3x3 at the RGB resolution),
  ``aligned_pose`` (4x4 camera-to-world, OpenCV axes, mesh frame) and ``pose`` (not aligned to the mesh: unused).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
from nerfstudio.data.utils import colmap_parsing_utils as colmap

from nvsmask3d.console import UserInputError
from nvsmask3d.data.io import check_camera_matrix, read_json

LEGACY_APPLIED_TRANSFORM = np.array([[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0]])
"""nerfstudio's world permutation for COLMAP data written before ``applied_transform`` existed (ScanNet++'s)."""

_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])

COLMAP_CAMERA_PARAMS = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "OPENCV_FISHEYE": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}
"""Parameter names of the COLMAP camera models we can read."""


# ----------------------------------------------------------------------------------------------------------------
# COLMAP text model (parsed by nerfstudio's colmap_parsing_utils)
# ----------------------------------------------------------------------------------------------------------------


def w2c_to_c2w(qvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """Camera-to-world 4x4 (same camera axes) of a COLMAP world-to-camera pose ``x_cam = R(q) x_world + t``
    (``q`` = (w, x, y, z), normalised first)."""
    q = np.asarray(qvec, dtype=np.float64)
    R = colmap.qvec2rotmat(q / np.linalg.norm(q))
    t = np.asarray(tvec, dtype=np.float64).reshape(3)
    c2w = np.eye(4)
    c2w[:3, :3] = R.T
    c2w[:3, 3] = -R.T @ t
    return c2w


@dataclass
class ColmapCamera:
    """One camera of COLMAP ``cameras.txt``."""

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray
    """[P] float64 in COLMAP's order for the model (see ``COLMAP_CAMERA_PARAMS``)."""

    def K(self) -> np.ndarray:
        """[3, 3] camera matrix."""
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        else:
            fx, fy, cx, cy = p[0], p[1], p[2], p[3]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def distortion(self) -> np.ndarray:
        """Distortion coefficients after the intrinsics (empty for pinhole models)."""
        n = 3 if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") else 4
        return np.asarray(self.params[n:], dtype=np.float64)


@dataclass
class ColmapImage:
    """One image record of COLMAP ``images.txt`` (its 2D points are not kept)."""

    image_id: int
    qvec: np.ndarray
    """[4] world-to-camera rotation (w, x, y, z)."""
    tvec: np.ndarray
    """[3] world-to-camera translation."""
    camera_id: int
    name: str

    def c2w(self) -> np.ndarray:
        """[4, 4] camera-to-world, OpenCV camera axes."""
        return w2c_to_c2w(self.qvec, self.tvec)


def _records(path: Path, what: str, lines_per_record: int) -> List[Tuple[int, str]]:
    """(1-based line number, stripped line) of every record line, read the way COLMAP's text readers read them:
    blank and ``#`` lines skipped, and after each record line of ``images.txt`` its 2D points line (possibly
    empty). Used for the names (which may hold spaces) and for one-line error messages."""
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path}: {what} not found")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise UserInputError(f"{path}: unreadable {what} ({type(err).__name__})") from None
    out, i = [], 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        if line and not line.startswith("#"):
            out.append((i, line))
            i += lines_per_record - 1
    return out


def read_colmap_cameras_txt(path: Path) -> Dict[int, ColmapCamera]:
    """Read COLMAP ``cameras.txt`` (``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`` per line) with nerfstudio's reader,
    checking every camera's model, parameter count and size.

    Returns:
        camera id -> :class:`ColmapCamera`.
    """
    records = _records(path, "COLMAP cameras file", 1)
    expect = "'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'"
    try:
        parsed = colmap.read_cameras_text(str(path))
    except (ValueError, IndexError):
        parsed = None
    line_of: Dict[int, int] = {}
    for lineno, line in records:
        parts = line.split()
        try:
            line_of[int(parts[0])] = lineno
            int(parts[2]), int(parts[3])
            [float(p) for p in parts[4:]]
        except (ValueError, IndexError):
            raise UserInputError(f"{path}: line {lineno} is not {expect}: {line[:80]!r}") from None
    assert parsed is not None
    cameras: Dict[int, ColmapCamera] = {}
    for cam_id, cam in parsed.items():
        lineno = line_of[cam_id]
        expected = COLMAP_CAMERA_PARAMS.get(cam.model)
        if expected is None:
            raise UserInputError(
                f"{path}: line {lineno}: camera model {cam.model} is not supported (expected one of "
                f"{', '.join(COLMAP_CAMERA_PARAMS)})"
            )
        if len(cam.params) != len(expected):
            raise UserInputError(
                f"{path}: line {lineno}: {cam.model} needs {len(expected)} parameters ({' '.join(expected)}), "
                f"got {len(cam.params)}"
            )
        if cam.width <= 0 or cam.height <= 0:
            raise UserInputError(f"{path}: line {lineno}: camera size must be positive, got {cam.width}x{cam.height}")
        cameras[cam_id] = ColmapCamera(cam_id, cam.model, cam.width, cam.height, np.asarray(cam.params, np.float64))
    if not cameras:
        raise UserInputError(f"{path}: no cameras (expected lines {expect})")
    return cameras


def read_colmap_images_txt(path: Path) -> List[ColmapImage]:
    """Read COLMAP ``images.txt`` (per image ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and a line of 2D
    points) with nerfstudio's reader; names may contain spaces (the rest of the line, as COLMAP writes it).

    Returns:
        the images in file order.
    """
    records = _records(path, "COLMAP images file", 2)
    expect = "'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'"
    for lineno, line in records:
        parts = line.split(maxsplit=9)
        try:
            if len(parts) != 10:
                raise ValueError
            int(parts[0]), int(parts[8]), [float(v) for v in parts[1:8]]
        except ValueError:
            raise UserInputError(f"{path}: line {lineno} is not {expect}: {line[:80]!r}") from None
    try:
        parsed = colmap.read_images_text(str(path))
    except (ValueError, IndexError):  # a malformed 2D points line
        raise UserInputError(f"{path}: a POINTS2D line is not 'X Y POINT3D_ID ...' triples") from None
    images: List[ColmapImage] = []
    for lineno, line in records:
        parts = line.split(maxsplit=9)
        im = parsed[int(parts[0])]
        q, t = np.asarray(im.qvec, np.float64), np.asarray(im.tvec, np.float64)
        name = parts[9].strip()
        if not np.all(np.isfinite(q)) or not np.all(np.isfinite(t)) or np.linalg.norm(q) < 1e-12:
            raise UserInputError(f"{path}: line {lineno}: image {name} has a non-finite or zero pose")
        images.append(ColmapImage(int(im.id), q, t, int(im.camera_id), name))
    if not images:
        raise UserInputError(f"{path}: no images (expected {expect} lines)")
    return images


# ----------------------------------------------------------------------------------------------------------------
# nerfstudio transforms JSON (ScanNet++ DSLR)
# ----------------------------------------------------------------------------------------------------------------


@dataclass
class TransformsFrame:
    """One frame of a nerfstudio transforms JSON."""

    file_path: str
    transform_matrix: np.ndarray
    """[4, 4] as stored: OpenGL camera-to-world in the JSON's (permuted) world."""
    is_bad: bool
    is_test: bool
    """True when listed under ``test_frames``."""


@dataclass
class Transforms:
    """A ScanNet++ nerfstudio transforms JSON (one shared camera)."""

    path: Path
    camera_model: str
    K: np.ndarray
    """[3, 3]."""
    width: int
    height: int
    distortion: Dict[str, float]
    """Distortion coefficients present in the file (k1..k4, p1, p2), possibly all zero."""
    applied_transform: np.ndarray
    """[3, 4] world permutation applied to the poses (from the file, else the legacy COLMAP one)."""
    frames: List[TransformsFrame]
    """``frames`` then ``test_frames``, in file order."""


def _matrix(value: Any, shape: Tuple[int, int], path: Path, where: str) -> np.ndarray:
    try:
        mat = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        mat = None
    if mat is None or mat.shape != shape:
        got = "a non-numeric value" if mat is None else f"shape {mat.shape}"
        raise UserInputError(f"{path}: {where} must be a {shape[0]}x{shape[1]} matrix, got {got}")
    return mat


def read_transforms_json(path: Path) -> Transforms:
    """Read a ScanNet++ ``dslr/nerfstudio/transforms*.json`` (shared intrinsics, ``frames`` and ``test_frames``)."""
    path = Path(path)
    meta = read_json(path, "nerfstudio transforms file")
    if not isinstance(meta, dict):
        raise UserInputError(f"{path}: expected a JSON object with fl_x, fl_y, cx, cy, w, h and frames")
    try:
        fx, fy, cx, cy = (float(meta[k]) for k in ("fl_x", "fl_y", "cx", "cy"))
        width, height = int(round(float(meta["w"]))), int(round(float(meta["h"])))
    except (KeyError, TypeError, ValueError) as err:
        raise UserInputError(f"{path}: needs numeric fl_x, fl_y, cx, cy, w, h ({type(err).__name__}: {err})") from None
    if not (fx > 0 and fy > 0 and width > 0 and height > 0):
        raise UserInputError(
            f"{path}: focal lengths and image size must be positive (fl_x={fx}, fl_y={fy}, w={width}, h={height})"
        )
    if not (np.isfinite(cx) and np.isfinite(cy)):
        raise UserInputError(f"{path}: the principal point must be finite (cx={cx}, cy={cy})")
    distortion = {k: float(meta[k]) for k in ("k1", "k2", "k3", "k4", "p1", "p2") if k in meta}
    if "applied_transform" in meta:
        applied = np.asarray(meta["applied_transform"], dtype=np.float64)
        if applied.shape == (4, 4):
            applied = applied[:3]
        applied = _matrix(applied, (3, 4), path, "applied_transform")
    else:
        applied = LEGACY_APPLIED_TRANSFORM.copy()
    frames: List[TransformsFrame] = []
    for key, is_test in (("frames", False), ("test_frames", True)):
        entries = meta.get(key, [])
        if not isinstance(entries, list):
            raise UserInputError(f"{path}: '{key}' must be a list of frames")
        for k, entry in enumerate(entries):
            if not isinstance(entry, dict) or "file_path" not in entry or "transform_matrix" not in entry:
                raise UserInputError(f"{path}: {key}[{k}] needs 'file_path' and 'transform_matrix'")
            T = _matrix(entry["transform_matrix"], (4, 4), path, f"{key}[{k}].transform_matrix")
            frames.append(TransformsFrame(str(entry["file_path"]), T, bool(entry.get("is_bad", False)), is_test))
    if not any(not f.is_test for f in frames):
        raise UserInputError(f"{path}: 'frames' is empty (expected the DSLR training frames)")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Transforms(path, str(meta.get("camera_model", "")), K, width, height, distortion, applied, frames)


def nerfstudio_to_opencv_c2w(
    transform_matrix: np.ndarray, applied_transform: Optional[np.ndarray] = None
) -> np.ndarray:
    """Undo a nerfstudio JSON's world permutation and OpenGL axes: OpenCV camera-to-world in the original world.

    ``T = A @ c2w_gl`` with ``A`` = ``applied_transform`` (an invertible 3x4, default the legacy ScanNet++ one), so
    ``c2w_cv = A^-1 @ T @ diag(1, -1, -1, 1)``.

    Args:
        transform_matrix: [..., 4, 4] as stored in the JSON.
        applied_transform: [3, 4] or [4, 4]; None: :data:`LEGACY_APPLIED_TRANSFORM`.

    Returns:
        [..., 4, 4] float64.
    """
    T = np.asarray(transform_matrix, dtype=np.float64)
    assert T.shape[-2:] == (4, 4), T.shape
    A = LEGACY_APPLIED_TRANSFORM if applied_transform is None else np.asarray(applied_transform, dtype=np.float64)
    A4 = np.eye(4)
    A4[:3, :] = A[:3, :4]
    return np.linalg.inv(A4) @ T @ _CV_TO_GL


# ----------------------------------------------------------------------------------------------------------------
# iPhone
# ----------------------------------------------------------------------------------------------------------------


@dataclass
class IphoneFrame:
    """One entry of ``iphone/pose_intrinsic_imu.json``."""

    name: str
    """Key in the JSON, e.g. ``frame_000120``."""
    K: np.ndarray
    """[3, 3] at the RGB resolution."""
    c2w: np.ndarray
    """[4, 4] ``aligned_pose``: camera-to-world, OpenCV axes, mesh frame (may be non-finite)."""


def read_pose_intrinsic_imu_json(path: Path) -> Dict[str, IphoneFrame]:
    """Read ``iphone/pose_intrinsic_imu.json``: ``{"frame_%06d": {"intrinsic", "aligned_pose", ...}, ...}``."""
    path = Path(path)
    meta = read_json(path, "iPhone pose file")
    if not isinstance(meta, dict) or not meta:
        raise UserInputError(f"{path}: expected a JSON object mapping frame names to intrinsic and aligned_pose")
    frames: Dict[str, IphoneFrame] = {}
    for name, entry in meta.items():
        if not isinstance(entry, dict) or "intrinsic" not in entry or "aligned_pose" not in entry:
            raise UserInputError(f"{path}: frame {name} needs 'intrinsic' (3x3) and 'aligned_pose' (4x4)")
        K = _matrix(entry["intrinsic"], (3, 3), path, f"{name}.intrinsic")
        c2w = _matrix(entry["aligned_pose"], (4, 4), path, f"{name}.aligned_pose")
        check_camera_matrix(K, f"{path}: {name}.intrinsic")
        frames[str(name)] = IphoneFrame(str(name), K, c2w)
    return frames
