"""Camera matrices in the project's one pixel convention (``docs/method.md#conventions``).

Pixel (i, j) covers [j, j + 1) x [i, i + 1); its centre is (j + 0.5, i + 0.5), as in gsplat and nerfstudio. A camera
point (x, y, z) (OpenCV axes) lands on the continuous image coordinates u = fx·x/z + skew·y/z + cx,
v = fy·y/z + cy, so the image of width W spans u in [0, W).

Datasets that give K with integer pixel centres (pixel j centred on u = j, e.g. Replica's cx = 599.5 for a width of
1200) are converted once, on reading, with :func:`integer_centre_to_continuous`.
"""

from __future__ import annotations

from typing import Tuple, TypeVar, Union

import numpy as np
import torch

Matrix = TypeVar("Matrix", np.ndarray, torch.Tensor)


def scale_intrinsics(K: Matrix, from_size: Tuple[int, int], to_size: Tuple[int, int]) -> Matrix:
    """Camera matrices for another resolution of the same camera (continuous convention).

    fx, skew, cx are multiplied by sx = W_to / W_from; fy, cy by sy = H_to / H_from, so a point at u (in
    [0, W_from)) lands on u·sx (in [0, W_to)).

    Args:
        K: [..., 3, 3] numpy array or tensor at ``from_size``.
        from_size: (width, height) the matrices are given for.
        to_size: (width, height) wanted.

    Returns:
        [..., 3, 3] of the input's kind (numpy: float64); a new array, the input is not modified.
    """
    sx = to_size[0] / from_size[0]
    sy = to_size[1] / from_size[1]
    out = K.clone() if isinstance(K, torch.Tensor) else np.array(K, dtype=np.float64, copy=True)
    assert tuple(out.shape[-2:]) == (3, 3), tuple(out.shape)
    out[..., 0, :] *= sx  # fx, skew, cx
    out[..., 1, :] *= sy  # 0, fy, cy
    return out


def integer_centre_to_continuous(K: Union[np.ndarray, "list"]) -> np.ndarray:
    """[3, 3] K whose pixel j is centred on u = j → the continuous convention (pixel j centred on j + 0.5).

    The same camera in both conventions differs only by half a pixel in the principal point: cx + 0.5, cy + 0.5.
    """
    out = np.array(K, dtype=np.float64, copy=True)
    assert out.shape == (3, 3), out.shape
    out[0, 2] += 0.5
    out[1, 2] += 0.5
    return out
