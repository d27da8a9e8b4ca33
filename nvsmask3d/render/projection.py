"""Projection of 3D Gaussians to image-space ellipses and SH colour evaluation, in plain torch.

These follow gsplat 1.4.0's CUDA kernels (``fully_fused_projection``, ``spherical_harmonics``) rule for rule,
so the torch rasterizer and gsplat's agree on which Gaussians are culled and where they land.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
from torch import Tensor

# Real SH basis constants (degree 0..3), the values gsplat's kernel uses.
_SH_C0 = 0.2820947917738781
_SH_C1 = 0.48860251190292


@dataclass
class Projection:
    """Per-camera, per-Gaussian projection results. Invalid (culled) entries have radius 0 and zeros elsewhere."""

    means2d: Tensor  # [C, N, 2] pixel coordinates (differentiable)
    conics: Tensor  # [C, N, 3] inverse 2D covariance (xx, xy, yy) incl. eps2d blur (differentiable)
    depths: Tensor  # [C, N] camera-space z (differentiable)
    radii: Tensor  # [C, N] int32, 0 where culled
    compensations: Optional[Tensor]  # [C, N] sqrt(det(cov) / det(cov + eps2d I)), for antialiased mode


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices from (unnormalised) quaternions.

    Args:
        quats: [..., 4] quaternions, wxyz order.

    Returns:
        [..., 3, 3] rotation matrices (row-major, acting on column vectors).
    """
    assert quats.shape[-1] == 4, quats.shape
    # gsplat divides by the plain norm (rsqrt), no epsilon.
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    r = torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return r.reshape(quats.shape[:-1] + (3, 3))


def project_gaussians(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    viewmats: Tensor,  # [C, 4, 4]
    Ks: Tensor,  # [C, 3, 3]
    width: int,
    height: int,
    eps2d: float = 0.3,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    calc_compensations: bool = False,
) -> Projection:
    """Pinhole EWA projection of 3D Gaussians into a batch of cameras, with gsplat 1.4.0's culling rules.

    A Gaussian is culled in a camera (radius 0) when its depth is outside [near_plane, far_plane], the blurred 2D
    covariance is not positive definite, its radius is <= radius_clip, or its radius box misses the image.
    The radius is ceil(3 * sqrt(lambda_max)) with lambda_max = b + sqrt(max(0.01, b^2 - det)), b = trace / 2,
    computed on the blurred covariance.

    Args:
        means: [N, 3] world-space centres.
        quats: [N, 4] wxyz quaternions.
        scales: [N, 3] activated scales.
        viewmats: [C, 4, 4] world-to-camera matrices (OpenCV axes: x right, y down, z forward).
        Ks: [C, 3, 3] pinhole intrinsics.
        width: Image width in pixels.
        height: Image height in pixels.
        eps2d: Added to the diagonal of each 2D covariance.
        near_plane: Gaussians with camera z below this are culled.
        far_plane: Gaussians with camera z above this are culled.
        radius_clip: Gaussians with a radius at or below this (pixels) are culled.
        calc_compensations: Also return the antialiasing opacity compensation.

    Returns:
        A :class:`Projection`.
    """
    N = means.shape[0]
    C = viewmats.shape[0]
    assert means.shape == (N, 3), means.shape
    assert quats.shape == (N, 4), quats.shape
    assert scales.shape == (N, 3), scales.shape
    assert viewmats.shape == (C, 4, 4), viewmats.shape
    assert Ks.shape == (C, 3, 3), Ks.shape

    R = viewmats[:, :3, :3]  # [C, 3, 3]
    t = viewmats[:, :3, 3]  # [C, 3]
    means_c = torch.einsum("cij,nj->cni", R, means) + t[:, None, :]  # [C, N, 3]
    # Camera-frame square root of the covariance, A = R_cam R_quat diag(s), so that cov_c = A A^T.
    M = quat_to_rotmat(quats) * scales[:, None, :]  # [N, 3, 3]
    A0, A1, A2 = torch.einsum("cij,njk->cnik", R, M).unbind(-2)  # rows of A, [C, N, 3] each

    x, y, z = means_c.unbind(-1)  # [C, N]
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]  # [C, 1]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    in_depth = (z >= near_plane) & (z <= far_plane)
    # Culled entries get z = 1 so that nothing below divides by ~0; they are masked out at the end.
    zs = torch.where(in_depth, z, torch.ones_like(z))

    # The Jacobian uses the centre clamped to 1.3x the field of view (as gsplat does) to tame far off-screen
    # Gaussians; the mean itself is projected without the clamp.
    lim_x_pos = (width - cx) / fx + 0.3 * (0.5 * width / fx)
    lim_x_neg = cx / fx + 0.3 * (0.5 * width / fx)
    lim_y_pos = (height - cy) / fy + 0.3 * (0.5 * height / fy)
    lim_y_neg = cy / fy + 0.3 * (0.5 * height / fy)
    tx = zs * torch.minimum(lim_x_pos, torch.maximum(-lim_x_neg, x / zs))
    ty = zs * torch.minimum(lim_y_pos, torch.maximum(-lim_y_neg, y / zs))
    rz = 1.0 / zs
    zero = torch.zeros_like(zs)
    # J = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]]; cov2d = (J A)(J A)^T, written out per row.
    B0 = (fx * rz)[..., None] * A0 - (fx * tx * rz * rz)[..., None] * A2  # [C, N, 3]
    B1 = (fy * rz)[..., None] * A1 - (fy * ty * rz * rz)[..., None] * A2
    c00 = (B0 * B0).sum(-1)
    c01 = (B0 * B1).sum(-1)
    c11 = (B1 * B1).sum(-1)
    means2d = torch.stack([fx * x * rz + cx, fy * y * rz + cy], dim=-1)  # [C, N, 2]

    det_orig = c00 * c11 - c01 * c01
    c00 = c00 + eps2d
    c11 = c11 + eps2d
    det = c00 * c11 - c01 * c01
    valid = in_depth & (det > 0)
    det_safe = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([c11 / det_safe, -c01 / det_safe, c00 / det_safe], dim=-1)  # [C, N, 3]

    with torch.no_grad():
        b = 0.5 * (c00 + c11)
        v1 = b + torch.sqrt(torch.clamp(b * b - det, min=0.01))
        radius = torch.ceil(3.0 * torch.sqrt(v1))
        valid = valid & (radius > radius_clip)
        mx, my = means2d[..., 0], means2d[..., 1]
        valid = (
            valid & (mx + radius > 0) & (mx - radius < width) & (my + radius > 0) & (my - radius < height)
        )
        radii = torch.where(valid, radius, torch.zeros_like(radius)).to(torch.int32)

    v3 = valid[..., None]
    compensations = None
    if calc_compensations:
        compensations = torch.where(valid, torch.sqrt(torch.clamp(det_orig / det_safe, min=0.0)), zero)
    return Projection(
        means2d=torch.where(v3, means2d, torch.zeros_like(means2d)),
        conics=torch.where(v3, conics, torch.zeros_like(conics)),
        depths=torch.where(valid, z, zero),
        radii=radii,
        compensations=compensations,
    )


def spherical_harmonics(degree: int, dirs: Tensor, coeffs: Tensor) -> Tensor:
    """Evaluate real spherical harmonics (degree 0-3) along view directions.

    Args:
        degree: SH degree to use; coefficients beyond (degree + 1)^2 are ignored.
        dirs: [..., 3] view directions (normalised inside, not needed for degree 0).
        coeffs: [..., K, 3] SH coefficients, K >= (degree + 1)^2.

    Returns:
        [..., 3] the raw SH value (no +0.5 offset, no clamp).
    """
    assert 0 <= degree <= 3, f"SH degree {degree} is not supported (0-3)"
    assert coeffs.shape[-1] == 3 and coeffs.shape[-2] >= (degree + 1) ** 2, coeffs.shape
    assert dirs.shape[-1] == 3 and dirs.shape[:-1] == coeffs.shape[:-2], (dirs.shape, coeffs.shape)
    n_bases = (degree + 1) ** 2
    if degree == 0:
        return _SH_C0 * coeffs[..., 0, :]
    d = dirs / dirs.norm(dim=-1, keepdim=True)
    x, y, z = d.unbind(-1)
    bases = [torch.full_like(x, _SH_C0), -_SH_C1 * y, _SH_C1 * z, -_SH_C1 * x]
    if degree >= 2:
        z2 = z * z
        f_tmp0b = -1.092548430592079 * z
        f_c1 = x * x - y * y
        f_s1 = 2.0 * x * y
        bases += [
            0.5462742152960395 * f_s1,
            f_tmp0b * y,
            0.9461746957575601 * z2 - 0.3153915652525201,
            f_tmp0b * x,
            0.5462742152960395 * f_c1,
        ]
    if degree >= 3:
        f_tmp0c = -2.285228997322329 * z2 + 0.4570457994644658
        f_tmp1b = 1.445305721320277 * z
        f_c2 = x * f_c1 - y * f_s1
        f_s2 = x * f_s1 + y * f_c1
        bases += [
            -0.5900435899266435 * f_s2,
            f_tmp1b * f_s1,
            f_tmp0c * y,
            z * (1.865881662950577 * z2 - 1.119528997770346),
            f_tmp0c * x,
            f_tmp1b * f_c1,
            -0.5900435899266435 * f_c2,
        ]
    # One stacked contraction (rather than a sum of per-coefficient slices) keeps the backward pass cheap.
    basis = torch.stack(bases, dim=-1)  # [..., n_bases]
    return torch.einsum("...k,...kc->...c", basis, coeffs[..., :n_bases, :])


def world_to_camera(c2w: Tensor) -> Tensor:
    """gsplat's world-to-camera matrices (OpenCV axes) from nerfstudio camera-to-world poses (OpenGL axes).

    The same maths as splatfacto's ``get_viewmat`` in plain eager ops: that one is ``torch.compile``d, which costs
    seconds of compilation per process and per new batch size for a handful of tiny ops. Nothing is copied from the
    host, so on CUDA it never waits for the GPU.

    Args:
        c2w: [C, 3, 4] (or [C, 4, 4]) camera-to-world.

    Returns:
        [C, 4, 4] world-to-camera.
    """
    assert c2w.dim() == 3 and c2w.shape[1] in (3, 4) and c2w.shape[2] == 4, tuple(c2w.shape)
    # OpenGL -> OpenCV: the y and z axes negated (the values of a product with (1, -1, -1), without copying that
    # vector from the host, which waits for the GPU)
    R = torch.cat([c2w[:, :3, :1], -c2w[:, :3, 1:3]], dim=2)
    R_inv = R.transpose(1, 2)
    viewmat = torch.zeros(c2w.shape[0], 4, 4, device=c2w.device, dtype=c2w.dtype)
    viewmat[:, :3, :3] = R_inv
    viewmat[:, :3, 3:4] = -torch.bmm(R_inv, c2w[:, :3, 3:4])
    viewmat[:, 3, 3] = 1.0
    return viewmat


def camera_centres(viewmats: Tensor) -> Tensor:
    """Camera centres in world space from world-to-camera matrices.

    Args:
        viewmats: [C, 4, 4] world-to-camera.

    Returns:
        [C, 3] centres.
    """
    assert viewmats.dim() == 3 and viewmats.shape[1:] == (4, 4), viewmats.shape
    # The full inverse, like gsplat, so that non-rigid view matrices give the same directions.
    return torch.inverse(viewmats)[:, :3, 3]

