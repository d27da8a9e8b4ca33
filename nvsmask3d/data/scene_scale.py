"""The scale of a scene whose unit is not metres (a COLMAP capture): scene units per metre, from its geometry.

The method's lengths are given in metres: the depth tolerance δ of the views (the paper's 0.05 m on ScanNet++,
the capture profile's), the voxel of a cloud fused from depth (0.01 m), the occlusion test's absolute tolerance
(0.05 m). COLMAP's unit is arbitrary (the reconstruction's own), so a metre there is

    units_per_metre = median camera-to-point distance (scene units) / REFERENCE_DISTANCE_M

and each such length becomes ``length_m × units_per_metre``: δ keeps the same ratio to the distance the cameras see
the scene from as 0.05 m has to :data:`REFERENCE_DISTANCE_M` in a room-sized capture. Scaling the scene (points,
camera centres and depth) by s scales the median by s, so every derived length scales by s and the views, labels
and proposals stay the same (tests/reliability/test_scene_units.py trains a capture at 1 and 7.3 times its size).

The median is over every pair of a camera centre and a point, on a deterministic subsample (evenly spaced indices,
chosen from the counts only, never from the values): at most :data:`MAX_CAMERAS` cameras × :data:`MAX_POINTS`
points, one vectorised pass. Plain numpy.
"""

from __future__ import annotations

from typing import Literal, Optional, Tuple

import numpy as np

REFERENCE_DISTANCE_M = 3.0
"""The median camera-to-point distance (metres) of the room-sized indoor captures the metre lengths are meant for,
measured with :func:`median_camera_point_distance`: 2.43 m on the demo room (``nvsmask3d demo-scene``, seed 0, its
mesh and 60 cameras on its loop) and 4.20 m on Replica room0's first 20 frames (their depth fused at 2 cm); 3.0 m
is about their geometric mean (3.19 m), so a metric room capture taken as arbitrary gets δ between 0.041 and
0.070 m for 0.05 m (docs/capture.md#scene-units)."""

MAX_CAMERAS = 64
"""Cameras of the subsample (evenly spaced over the given order)."""
MAX_POINTS = 4096
"""Points of the subsample (evenly spaced over the file order)."""

SceneUnit = Literal["metres", "arbitrary"]
"""A scene's unit: metres (a depth device, the scanned datasets) or arbitrary (COLMAP's: lengths are derived)."""


def spread_indices(n: int, most: int) -> np.ndarray:
    """[min(n, most)] int64 indices spread evenly over 0..n-1 (the first and the last included), from ``n`` and
    ``most`` only."""
    if n <= most:
        return np.arange(n, dtype=np.int64)
    return np.unique(np.round(np.linspace(0, n - 1, most)).astype(np.int64))


def median_camera_point_distance(points: np.ndarray, centres: np.ndarray, max_points: int = MAX_POINTS,
                                 max_cameras: int = MAX_CAMERAS) -> float:
    """The median distance between a camera centre and a scene point, over every pair of the subsample.

    Args:
        points: [N, 3] scene points (N >= 1).
        centres: [F, 3] camera centres (F >= 1).
        max_points: points kept (evenly spaced indices).
        max_cameras: cameras kept (evenly spaced indices).

    Returns:
        The median, in the scene's unit (float64 arithmetic).
    """
    points = np.asarray(points, dtype=np.float64)
    centres = np.asarray(centres, dtype=np.float64)
    assert points.ndim == 2 and points.shape[1] == 3 and len(points), points.shape
    assert centres.ndim == 2 and centres.shape[1] == 3 and len(centres), centres.shape
    p = points[spread_indices(len(points), max_points)]  # [n, 3]
    c = centres[spread_indices(len(centres), max_cameras)]  # [f, 3]
    distances = np.linalg.norm(c[:, None, :] - p[None, :, :], axis=-1)  # [f, n]
    return float(np.median(distances))


def units_per_metre(points: np.ndarray, centres: np.ndarray) -> Tuple[float, float]:
    """Scene units per metre of a scene whose unit is arbitrary, and the median distance it comes from.

    Args:
        points: [N, 3] scene points.
        centres: [F, 3] camera centres.

    Returns:
        (median camera-to-point distance / :data:`REFERENCE_DISTANCE_M`, that median in scene units).
    """
    median = median_camera_point_distance(points, centres)
    if not median > 0 or not np.isfinite(median):
        raise ValueError(f"the scene's median camera-to-point distance is {median}; cannot derive its unit")
    return median / REFERENCE_DISTANCE_M, median


def scaled_length(metres: float, unit_scale: Optional[float]) -> float:
    """A length given in metres, in the scene's unit: ``metres × unit_scale`` (None: the scene is in metres)."""
    return float(metres) if unit_scale is None else float(metres) * float(unit_scale)
