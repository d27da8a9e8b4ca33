"""Synthetic Gaussian scenes for benchmarks and parity checks (no data files needed)."""

from __future__ import annotations

import math
from typing import Dict

import torch


def box_room_scene(
    n: int,
    width: int,
    height: int,
    n_cams: int = 1,
    sh_degree: int = 3,
    seed: int = 0,
    device: str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> Dict[str, torch.Tensor]:
    """Gaussians spread uniformly over the six walls of a 6 x 3 x 5 m room, cameras near its centre.

    Scales are about the point spacing (so neighbouring splats overlap like a trained scene), opacities 0.5-0.9,
    random SH colours; camera c looks at a different part of the room.

    Args:
        n: Number of Gaussians.
        width: Image width (sets the focal length, 0.8 * width).
        height: Image height.
        n_cams: Number of cameras.
        sh_degree: SH degree of the colours.
        seed: Random seed.
        device: Device of the returned tensors.
        dtype: Floating dtype of the returned tensors.

    Returns:
        The keyword arguments of ``rasterization`` without width, height and sh_degree: means [N, 3],
        quats [N, 4], scales [N, 3], opacities [N], colors [N, (sh_degree + 1)^2, 3], viewmats [C, 4, 4], Ks [C, 3, 3].
    """
    assert n > 0 and n_cams > 0 and 0 <= sh_degree <= 3, (n, n_cams, sh_degree)
    g = torch.Generator().manual_seed(seed)
    half = torch.tensor([3.0, 1.5, 2.5])
    # faces: (axis, sign); area of a face normal to axis k is the product of the other two extents
    faces = [(k, s) for k in range(3) for s in (-1.0, 1.0)]
    areas = torch.tensor([4 * float(half[[i for i in range(3) if i != k]].prod()) for k, _ in faces])
    face = torch.multinomial(areas / areas.sum(), n, replacement=True, generator=g)
    u = (torch.rand(n, 3, generator=g) * 2 - 1) * half
    axis = torch.tensor([faces[int(f)][0] for f in range(6)])[face]
    sign = torch.tensor([faces[int(f)][1] for f in range(6)])[face]
    u[torch.arange(n), axis] = sign * half[axis]
    spacing = math.sqrt(float(areas.sum()) / n)
    scales = spacing * (0.6 + 0.6 * torch.rand(n, 3, generator=g))
    quats = torch.randn(n, 4, generator=g)
    opacities = 0.5 + 0.4 * torch.rand(n, generator=g)
    k = (sh_degree + 1) ** 2
    colors = torch.zeros(n, k, 3)
    colors[:, 0] = (torch.rand(n, 3, generator=g) - 0.5) / 0.2820947917738781
    if k > 1:
        colors[:, 1:] = 0.1 * torch.randn(n, k - 1, 3, generator=g)
    viewmats, Ks = [], []
    for c in range(n_cams):
        yaw = 0.6 + 1.1 * c
        pitch = 0.15
        eye = torch.tensor([0.3 * c - 0.2, 0.1, -0.3])
        fwd = torch.tensor([math.sin(yaw) * math.cos(pitch), math.sin(pitch), math.cos(yaw) * math.cos(pitch)])
        right = torch.linalg.cross(torch.tensor([0.0, 1.0, 0.0]), fwd)
        right = right / right.norm()
        down = torch.linalg.cross(fwd, right)
        R = torch.stack([right, down, fwd])  # rows: camera axes in world (OpenCV: x right, y down, z forward)
        vm = torch.eye(4)
        vm[:3, :3] = R
        vm[:3, 3] = -R @ eye
        viewmats.append(vm)
        f = 0.8 * width
        Ks.append(torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]]))
    out = dict(
        means=u,
        quats=quats,
        scales=scales,
        opacities=opacities,
        colors=colors,
        viewmats=torch.stack(viewmats),
        Ks=torch.stack(Ks),
    )
    return {k_: v.to(device=device, dtype=dtype) for k_, v in out.items()}


def random_cloud_scene(
    n: int,
    width: int,
    height: int,
    n_cams: int = 2,
    sh_degree: int = 3,
    seed: int = 0,
    device: str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> Dict[str, torch.Tensor]:
    """Random anisotropic Gaussians in front of slightly different cameras, a few behind them or off-screen.

    Opacities span 0.02-1 (a sixth at 0.9995, so the 0.999 alpha clamp and early stopping are exercised).

    Args:
        n: Number of Gaussians.
        width: Image width (focal length about 0.9 * width).
        height: Image height.
        n_cams: Number of cameras.
        sh_degree: SH degree of the colours.
        seed: Random seed.
        device: Device of the returned tensors.
        dtype: Floating dtype of the returned tensors.

    Returns:
        The same keys as :func:`box_room_scene`.
    """
    assert n > 0 and n_cams > 0 and 0 <= sh_degree <= 3, (n, n_cams, sh_degree)
    g = torch.Generator().manual_seed(seed)
    z = 1.0 + 5.0 * torch.rand(n, generator=g)
    z[: max(1, n // 20)] *= -1.0
    means = torch.stack(
        [(torch.rand(n, generator=g) - 0.5) * 1.3 * z, (torch.rand(n, generator=g) - 0.5) * 1.0 * z, z], -1
    )
    quats = torch.randn(n, 4, generator=g)
    scales = 0.005 + 0.12 * torch.rand(n, 3, generator=g) ** 2
    opacities = 0.02 + 0.98 * torch.rand(n, generator=g)
    opacities[: n // 6] = 0.9995
    k = (sh_degree + 1) ** 2
    colors = 0.4 * torch.randn(n, k, 3, generator=g)
    viewmats, Ks = [], []
    for c in range(n_cams):
        ang = 0.1 * (torch.rand(3, generator=g) - 0.5)
        skew = torch.tensor([[0.0, -ang[2], ang[1]], [ang[2], 0.0, -ang[0]], [-ang[1], ang[0], 0.0]])
        vm = torch.eye(4)
        vm[:3, :3] = torch.linalg.matrix_exp(skew)
        vm[:3, 3] = 0.3 * (torch.rand(3, generator=g) - 0.5)
        viewmats.append(vm)
        f = width * (0.8 + 0.2 * float(torch.rand(1, generator=g)))
        Ks.append(torch.tensor([[f, 0.0, width / 2 + 2.3 * c], [0.0, f, height / 2 - 1.1 * c], [0.0, 0.0, 1.0]]))
    out = dict(
        means=means,
        quats=quats,
        scales=scales,
        opacities=opacities,
        colors=colors,
        viewmats=torch.stack(viewmats),
        Ks=torch.stack(Ks),
    )
    return {k_: v.to(device=device, dtype=dtype) for k_, v in out.items()}
