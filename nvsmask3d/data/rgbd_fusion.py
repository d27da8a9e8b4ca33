"""RGB-D back-projection and voxel downsampling: builds a scene point cloud when no mesh is available.

:func:`ply_or_fused_points` is what the dataparsers call: the points of a PLY the dataset ships, else the frames
fused once into a PLY cached under the scene's cache folder, named by the digest of everything that decides it.

Plain numpy; no nerfstudio import. Conventions (``docs/method.md#conventions``): OpenCV camera axes (x right,
y down, z forward); pixel (i, j) covers [j, j + 1) x [i, i + 1) and is back-projected through its centre
(u, v) = (j + 0.5, i + 0.5), so a camera point (x, y, z) lands on u = fx·x/z + cx, v = fy·y/z + cy inside the pixel
it came from. World = the dataset's (mesh) frame in metres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError, progress_bar
from nvsmask3d.data.images import read_rgb
from nvsmask3d.data.intrinsics import scale_intrinsics
from nvsmask3d.data.io import cache_file, read_depth_png, read_ply_points, write_ply_points
from nvsmask3d.settings.identity import digest, file_stamp

FUSION_CACHE_VERSION = 3
"""Bumped whenever fusion changes what it gives (part of the cached cloud's key). 3: one key for every dataset."""

_KEY_BITS = 21  # bits per voxel coordinate in the packed int64 key
_KEY_OFFSET = 1 << (_KEY_BITS - 1)  # voxel coordinates must lie in [-2^20, 2^20)


def backproject_depth(
    depth: np.ndarray,
    K: np.ndarray,
    c2w: np.ndarray,
    pixel_stride: int = 1,
    max_depth: Optional[float] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """Back-project the valid pixels of a metric depth map to world points.

    Args:
        depth: [H, W] depth in metres along the optical axis (0, negative or non-finite: no measurement).
        K: [3, 3] camera matrix at the depth map's resolution.
        c2w: [4, 4] (or [3, 4]) camera-to-world, OpenCV camera axes.
        pixel_stride: use every ``pixel_stride``-th pixel in both directions.
        max_depth: ignore depths beyond this (metres); None keeps all.

    Returns:
        xyz: [M, 3] float64 world points through the pixel centres, row-major pixel order; pix: [M, 2] int64
        (column j, row i) of their pixels.
    """
    depth = np.asarray(depth)
    assert depth.ndim == 2, depth.shape
    K = np.asarray(K, dtype=np.float64)
    c2w = np.asarray(c2w, dtype=np.float64)
    assert K.shape == (3, 3), K.shape
    assert c2w.shape in ((4, 4), (3, 4)), c2w.shape
    assert pixel_stride >= 1, pixel_stride
    vs = np.arange(0, depth.shape[0], pixel_stride)
    us = np.arange(0, depth.shape[1], pixel_stride)
    z = depth[np.ix_(vs, us)].astype(np.float64)  # [h, w]
    valid = np.isfinite(z) & (z > 0)
    if max_depth is not None:
        valid &= z <= max_depth
    vi, ui = np.nonzero(valid)
    j = us[ui]
    i = vs[vi]
    u = j + 0.5  # pixel centres
    v = i + 0.5
    z = z[vi, ui]
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y_cam = (v - cy) / fy * z
    x_cam = ((u - cx) - skew * (v - cy) / fy) / fx * z
    cam = np.stack([x_cam, y_cam, z], axis=1)  # [M, 3]
    xyz = cam @ c2w[:3, :3].T + c2w[:3, 3]
    pix = np.stack([j, i], axis=1).astype(np.int64)
    return xyz, pix


class VoxelAccumulator:
    """Running per-voxel average of points and colours, fed frame by frame with bounded memory.

    Each voxel of side ``voxel_size`` (world-aligned grid, voxel (i, j, k) = floor(xyz / voxel_size)) becomes one
    point: the mean of its points' xyz and the rounded mean of their rgb. The output order is the increasing
    order of (i, j, k), lexicographic. The same inputs in the same calls give bit-identical results; splitting
    the input differently changes only the float summation order (last-bit differences).

    Each call is reduced to per-voxel sums at once; partial sums are merged whenever they exceed
    ``compact_rows`` rows, so memory stays proportional to the number of occupied voxels, not of input points.
    """

    def __init__(self, voxel_size: float, compact_rows: int = 4_000_000):
        if not voxel_size > 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        self.voxel_size = float(voxel_size)
        self.compact_rows = int(compact_rows)
        self._keys: List[np.ndarray] = []
        self._sums: List[np.ndarray] = []  # [V, 6] float64: x y z r g b
        self._counts: List[np.ndarray] = []
        self._compacted_rows = 0  # rows of the first (merged) block

    def _pack(self, xyz: np.ndarray) -> np.ndarray:
        ijk = np.floor(xyz / self.voxel_size).astype(np.int64)
        if ijk.size and (ijk.min() < -_KEY_OFFSET or ijk.max() >= _KEY_OFFSET):
            raise ValueError(
                f"points span more than {2 * _KEY_OFFSET} voxels of {self.voxel_size} m per axis; "
                "use a larger voxel size"
            )
        ijk = ijk + _KEY_OFFSET
        return (ijk[:, 0] << (2 * _KEY_BITS)) | (ijk[:, 1] << _KEY_BITS) | ijk[:, 2]

    @staticmethod
    def _reduce(keys: np.ndarray, values: np.ndarray, counts: np.ndarray):
        uniq, inverse = np.unique(keys, return_inverse=True)
        inverse = inverse.reshape(-1)
        sums = np.stack(
            [np.bincount(inverse, weights=values[:, c], minlength=len(uniq)) for c in range(values.shape[1])], axis=1
        )
        cnt = np.bincount(inverse, weights=counts, minlength=len(uniq))
        return uniq, sums, cnt

    def add(self, xyz: np.ndarray, rgb: np.ndarray) -> None:
        """Add points.

        Args:
            xyz: [M, 3] world points.
            rgb: [M, 3] colours (0..255).
        """
        xyz = np.asarray(xyz, dtype=np.float64)
        rgb = np.asarray(rgb, dtype=np.float64)
        assert xyz.ndim == 2 and xyz.shape[1] == 3, xyz.shape
        assert rgb.shape == xyz.shape, (rgb.shape, xyz.shape)
        if len(xyz) == 0:
            return
        keys = self._pack(xyz)
        keys, sums, counts = self._reduce(keys, np.concatenate([xyz, rgb], axis=1), np.ones(len(keys)))
        self._keys.append(keys)
        self._sums.append(sums)
        self._counts.append(counts)
        pending = sum(len(k) for k in self._keys)
        if pending > max(self.compact_rows, 2 * self._compacted_rows):
            self._compact()

    def _compact(self) -> None:
        keys, sums, counts = self._reduce(
            np.concatenate(self._keys), np.concatenate(self._sums), np.concatenate(self._counts)
        )
        self._keys, self._sums, self._counts = [keys], [sums], [counts]
        self._compacted_rows = len(keys)

    def __len__(self) -> int:
        """Number of input points added so far."""
        return int(sum(float(c.sum()) for c in self._counts))

    def result(self) -> Tuple[np.ndarray, np.ndarray]:
        """The downsampled cloud.

        Returns:
            xyz: [V, 3] float32 voxel means; rgb: [V, 3] uint8 rounded mean colours.
        """
        if not self._keys:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
        self._compact()
        sums, counts = self._sums[0], self._counts[0]
        mean = sums / counts[:, None]
        xyz = mean[:, :3].astype(np.float32)
        rgb = np.clip(np.round(mean[:, 3:]), 0, 255).astype(np.uint8)
        return xyz, rgb


@dataclass
class RGBDFrame:
    """One RGB-D frame to fuse."""

    rgb_path: Path
    """Colour image."""
    depth_path: Path
    """16-bit depth PNG (raw value / depth_scale = metres)."""
    K: np.ndarray
    """[3, 3] camera matrix at the colour image's resolution."""
    c2w: np.ndarray
    """[4, 4] camera-to-world, OpenCV axes."""


def fuse_rgbd(
    frames: Sequence[RGBDFrame],
    depth_scale: float,
    voxel_size: float,
    pixel_stride: int = 1,
    max_depth: Optional[float] = None,
    show_progress: bool = True,
) -> Tuple[np.ndarray, np.ndarray]:
    """Back-project every frame's depth map, colour the points from its image, and voxel-average them.

    Depth maps may have another resolution than the colour images: the camera matrix is rescaled to the depth
    map, and each depth pixel takes the colour of the colour pixel that covers its centre.

    Args:
        frames: the frames to fuse.
        depth_scale: depth PNG value per metre.
        voxel_size: voxel side in metres.
        pixel_stride: use every ``pixel_stride``-th depth pixel in both directions.
        max_depth: ignore depths beyond this (metres); None keeps all.
        show_progress: show a progress bar.

    Returns:
        xyz: [V, 3] float32; rgb: [V, 3] uint8, deterministic order (increasing voxel index).
    """
    acc = VoxelAccumulator(voxel_size)
    with progress_bar("fusing RGB-D frames", unit="frames", disable=not show_progress) as progress:
        for frame in progress.track(frames):
            raw = read_depth_png(frame.depth_path)
            rgb = read_rgb(frame.rgb_path)
            h_d, w_d = raw.shape
            h_c, w_c = rgb.shape[:2]
            K_d = depth_camera(frame, raw.shape, (w_c, h_c))
            depth = raw.astype(np.float64) / depth_scale
            xyz, pix = backproject_depth(depth, K_d, frame.c2w, pixel_stride=pixel_stride, max_depth=max_depth)
            if (w_d, h_d) == (w_c, h_c):
                colours = rgb[pix[:, 1], pix[:, 0]]
            else:
                uc = np.clip(((pix[:, 0] + 0.5) * (w_c / w_d)).astype(np.int64), 0, w_c - 1)
                vc = np.clip(((pix[:, 1] + 0.5) * (h_c / h_d)).astype(np.int64), 0, h_c - 1)
                colours = rgb[vc, uc]
            acc.add(xyz, colours)
    return acc.result()


def depth_camera(frame: RGBDFrame, depth_shape: Tuple[int, int], colour_size: Tuple[int, int]) -> np.ndarray:
    """[3, 3] the frame's camera matrix at its depth map's resolution (``depth_shape`` (h, w); ``colour_size``
    (w, h) of the image the matrix is given for)."""
    h_d, w_d = depth_shape
    return scale_intrinsics(frame.K, colour_size, (w_d, h_d)) if (w_d, h_d) != tuple(colour_size) else frame.K


def depth_sample_points(frames: Sequence[RGBDFrame], depth_scale: float, colour_size: Tuple[int, int],
                        max_frames: int = 8, pixel_stride: int = 8, max_depth: Optional[float] = None) -> np.ndarray:
    """The scene's points before fusion, cheaply: the depth maps of at most ``max_frames`` frames (evenly spaced
    over ``frames``) back-projected at every ``pixel_stride``-th pixel.

    Args:
        frames: the frames (all with depth maps).
        depth_scale: depth PNG value per scene unit.
        colour_size: (w, h) of the colour images the frames' camera matrices are given for.
        max_frames: frames read.
        pixel_stride: pixel step in both directions.
        max_depth: ignore depths beyond this (scene units); None keeps all.

    Returns:
        [M, 3] float64 world points (M may be 0: no valid depth).
    """
    picked = np.unique(np.round(np.linspace(0, len(frames) - 1, min(len(frames), max_frames))).astype(np.int64))
    clouds = [np.zeros((0, 3))]
    for i in picked.tolist():
        raw = read_depth_png(frames[i].depth_path)
        K = depth_camera(frames[i], raw.shape, colour_size)
        xyz, _ = backproject_depth(raw.astype(np.float64) / depth_scale, K, frames[i].c2w, pixel_stride, max_depth)
        clouds.append(xyz)
    return np.concatenate(clouds)


@dataclass(frozen=True)
class FusionSettings:
    """How RGB-D frames are fused (:func:`fuse_rgbd`)."""

    depth_scale: float
    """Depth PNG value per metre (scene unit)."""
    voxel_size: float
    """Voxel side in metres (scene units)."""
    pixel_stride: int
    """Back-project every N-th depth pixel in both directions."""
    max_depth: Optional[float]
    """Ignore depths beyond this; None keeps all."""


def fused_points_path(frames: Sequence[RGBDFrame], settings: FusionSettings, cache_folder: Path, scene: str) -> Path:
    """The cached fusion of ``frames``: ``<cache_folder>/<scene>_fused_<digest>.ply``, the digest of the fusion
    settings and of every frame's files (:func:`~nvsmask3d.settings.identity.file_stamp`: path, size, mtime),
    camera matrix and pose, so a changed input fuses again."""
    key = {
        "version": FUSION_CACHE_VERSION,
        "settings": settings,
        "frames": [{"rgb": file_stamp(f.rgb_path), "depth": file_stamp(f.depth_path),
                    "K": np.asarray(f.K, dtype=np.float64).tolist(), "c2w": np.asarray(f.c2w, dtype=np.float64).tolist()}
                   for f in frames],
    }
    return cache_file(cache_folder, scene, "fused", digest(key), ".ply")


def ply_or_fused_points(ply: Optional[Path], ply_source: str, frames: Sequence[RGBDFrame], settings: FusionSettings,
                        cache_folder: Path, scene: str, where: Path,
                        scale_hint: str) -> Tuple[np.ndarray, np.ndarray, Path, str]:
    """A scene's points: the vertices of ``ply`` (in file order) when given, else ``frames`` fused once into a PLY
    under ``cache_folder`` (:func:`fused_points_path`) and always read back from it, so every run has bit-identical
    points.

    Args:
        ply: the dataset's point file (a mesh, ``ply_file_path``), or None to fuse.
        ply_source: what ``ply`` is, returned as the source ("mesh", "ply").
        frames: the training frames to fuse.
        where: the scene folder, and ``scale_hint`` the depth-scale option and its value: the one line of an
            empty result names them.

    Returns:
        xyz [N, 3] float32, rgb [N, 3] uint8, the PLY they were read from, and ``ply_source`` or "fused".
    """
    if ply is not None:
        xyz, rgb = read_ply_points(ply)
        if len(xyz) == 0:
            raise UserInputError(f"{ply}: the {ply_source} has no vertices (expected the scene points)")
        return xyz, rgb, Path(ply), ply_source
    path = fused_points_path(frames, settings, cache_folder, scene)
    if path.is_file():
        CONSOLE.log(f"Reusing fused point cloud {escape(str(path))}")
    else:
        start = time.perf_counter()
        xyz, rgb = fuse_rgbd(frames, depth_scale=settings.depth_scale, voxel_size=settings.voxel_size,
                             pixel_stride=settings.pixel_stride, max_depth=settings.max_depth)
        if len(xyz) == 0:
            raise UserInputError(f"{where}: fusing {len(frames)} RGB-D frames gave an empty point cloud (no valid "
                                 f"depth; check the depth maps and {scale_hint})")
        path.parent.mkdir(parents=True, exist_ok=True)
        write_ply_points(path, xyz, rgb)
        CONSOLE.log(f"Fused {len(frames)} RGB-D frames into {len(xyz)} points (voxel {settings.voxel_size:.4g}) in "
                    f"{time.perf_counter() - start:.1f} s: {escape(str(path))}")
    xyz, rgb = read_ply_points(path)
    if len(xyz) == 0:
        raise UserInputError(f"{path}: cached point cloud is empty (delete it to fuse again)")
    return xyz, rgb, path, "fused"
