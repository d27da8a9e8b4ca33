"""Gaussian rasterization backends: gsplat's CUDA ``rasterization`` or the plain-torch twin.

Both take the same keyword arguments and return ``(render_colors, render_alphas, meta)``, so the model can swap
one for the other. gsplat is imported only when it is asked for.
"""

from __future__ import annotations

from typing import Callable, Literal

import torch

from nvsmask3d.render.torch_ref import rasterization_torch

__all__ = ["rasterization_torch", "get_rasterizer"]


def get_rasterizer(name: Literal["auto", "gsplat", "torch"] = "auto") -> Callable:
    """Pick a rasterization function.

    Args:
        name: "gsplat" for gsplat's CUDA kernels (needs a CUDA device), "torch" for :func:`rasterization_torch`,
            "auto" for gsplat when CUDA is available and the torch one otherwise.

    Returns:
        A callable with ``gsplat.rasterization``'s signature.

    Raises:
        RuntimeError: "gsplat" was asked for without CUDA.
        ValueError: An unknown name.
    """
    if name == "torch":
        return rasterization_torch
    if name == "auto":
        name = "gsplat" if torch.cuda.is_available() else "torch"
        if name == "torch":
            return rasterization_torch
    if name == "gsplat":
        if not torch.cuda.is_available():
            raise RuntimeError(
                "The gsplat rasterizer needs a CUDA device and none is available; "
                "use the 'torch' (or 'auto') rasterizer on this machine."
            )
        from gsplat import rasterization

        return rasterization
    raise ValueError(f"unknown rasterizer {name!r}; expected 'auto', 'gsplat' or 'torch'")
