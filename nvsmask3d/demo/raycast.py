"""Exact renderer of the demo scene (analytic ray casting) and its camera model and trajectory.

Cameras are pinhole, OpenCV axes (x right, y down, z forward), camera-to-world 4x4. Pixel (i, j) is the square
[i, i + 1) x [j, j + 1) and its ray goes through its centre (i + 0.5, j + 0.5): with cx = W / 2 a point projects
to u = fx * x / z + cx and lands in pixel floor(u), as nerfstudio does it. Depth is the camera z of the hit.
"""

from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from nvsmask3d.demo.layout import Part
from nvsmask3d.demo.textures import colour_at


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """3x3 K with fx = fy from the horizontal field of view, cx = W / 2, cy = H / 2."""
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera-to-world 4x4 at ``eye`` looking at ``target`` with no roll (world ``up``)."""
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, y, z, eye
    return c2w


ROTATION_WEIGHT = 0.6
"""Metres of camera travel that count as much as one radian of turning when frames are spaced along the loop."""


def trajectory(keyframes: np.ndarray, num_frames: int) -> List[np.ndarray]:
    """Poses on a closed, smooth loop: periodic cubic splines through keyframe eyes and look-at targets.

    Frames are spaced evenly in motion (travel plus ``ROTATION_WEIGHT`` times turning), so consecutive frames
    are about equally far apart and every held-out frame lies between two close training frames.
    """
    from scipy.interpolate import CubicSpline

    k = len(keyframes)
    closed = np.concatenate([keyframes, keyframes[:1]], axis=0).reshape(k + 1, 6)
    spline = CubicSpline(np.arange(k + 1, dtype=np.float64), closed, bc_type="periodic", axis=0)
    dense_s = np.linspace(0.0, k, 256 * k + 1)
    dense = spline(dense_s).reshape(-1, 2, 3)
    fwd = dense[:, 1] - dense[:, 0]
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    travel = np.linalg.norm(np.diff(dense[:, 0], axis=0), axis=1)
    turn = np.arccos(np.clip((fwd[1:] * fwd[:-1]).sum(1), -1.0, 1.0))
    cost = np.concatenate([[0.0], np.cumsum(travel + ROTATION_WEIGHT * turn)])
    s = np.interp(np.arange(num_frames) * (cost[-1] / num_frames), cost, dense_s)
    samples = spline(s).reshape(num_frames, 2, 3)
    return [look_at(e, t) for e, t in samples]


def _screen_rect(corners: np.ndarray, c2w: np.ndarray, K: np.ndarray, width: int, height: int
                 ) -> Optional[Tuple[int, int, int, int]]:
    """Pixel rectangle (y0, y1, x0, x1) that contains the projection of a bounded solid, None when off-screen."""
    pc = (corners - c2w[:3, 3]) @ c2w[:3, :3]
    z = pc[:, 2]
    if np.all(z <= 0):
        return None
    if np.any(z <= 1e-3):
        return 0, height, 0, width
    u = K[0, 0] * pc[:, 0] / z + K[0, 2]
    v = K[1, 1] * pc[:, 1] / z + K[1, 2]
    x0, x1 = int(max(0, math.floor(u.min()) - 1)), int(min(width, math.ceil(u.max()) + 1))
    y0, y1 = int(max(0, math.floor(v.min()) - 1)), int(min(height, math.ceil(v.max()) + 1))
    if x0 >= x1 or y0 >= y1:
        return None
    return y0, y1, x0, x1


def render(parts: List[Part], c2w: np.ndarray, K: np.ndarray, width: int, height: int
           ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast every pixel centre: colour [H, W, 3] in [0, 1], depth [H, W] (camera z), part index [H, W]."""
    u = np.arange(width, dtype=np.float64) + 0.5
    v = np.arange(height, dtype=np.float64) + 0.5
    uu, vv = np.meshgrid(u, v)
    cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
    dirs = cam @ c2w[:3, :3].T  # [H, W, 3]; camera z component 1, so t is the depth
    origin = c2w[:3, 3]
    t_best = np.full((height, width), np.inf)
    index = np.full((height, width), -1, dtype=np.int64)
    face = np.zeros((height, width), dtype=np.int64)
    uv = np.zeros((height, width, 2))
    for k, part in enumerate(parts):
        rect = _screen_rect(part.prim.corners(), c2w, K, width, height)
        if rect is None:
            continue
        y0, y1, x0, x1 = rect
        d = dirs[y0:y1, x0:x1].reshape(-1, 3)
        o = np.broadcast_to(origin, d.shape)
        t, f, puv = part.prim.intersect(o, d)
        shape = (y1 - y0, x1 - x0)
        t = t.reshape(shape)
        closer = t < t_best[y0:y1, x0:x1]
        if not closer.any():
            continue
        t_best[y0:y1, x0:x1][closer] = t[closer]
        index[y0:y1, x0:x1][closer] = k
        face[y0:y1, x0:x1][closer] = f.reshape(shape)[closer]
        uv[y0:y1, x0:x1][closer] = puv.reshape(shape + (2,))[closer]
    rgb = np.zeros((height, width, 3))
    for k in np.unique(index):
        if k < 0:
            continue
        sel = index == k
        part = parts[k]
        p, n = part.prim.surface(face[sel], uv[sel])
        rgb[sel] = colour_at(part.material, face[sel], uv[sel], p, n)
    depth = np.where(np.isfinite(t_best), t_best, 0.0)
    return rgb, depth, index
