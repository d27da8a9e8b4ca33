"""The cameras of one proposal as viewer frustums: plain functions from the evaluation's views to frustum specs.

Frames: the package's poses are nerfstudio camera-to-world matrices with OpenGL axes in the dataparser's world
frame, which is the frame nerfstudio's viewer draws in (its training-camera frustums use the same matrices). viser
cameras use OpenCV axes, so the rotation is turned by π about the camera's x axis, and viser's scene is
nerfstudio's scaled by ``VISER_NERFSTUDIO_SCALE_RATIO`` (positions only; rotations are unchanged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Literal, Tuple

import numpy as np
import torch
import viser.transforms as vtf
from jaxtyping import Float
from nerfstudio.viewer.viewer import VISER_NERFSTUDIO_SCALE_RATIO
from torch import Tensor

FrustumKind = Literal["reference", "interpolated"]

#: OpenGL camera axes (y up, looking down −z) to OpenCV ones (y down, looking down +z): π about x.
_GL_TO_CV = vtf.SO3.from_x_radians(np.pi)


@dataclass
class FrustumStyle:
    """How the frustums of a proposal are drawn."""

    reference_color: Tuple[int, int, int] = (255, 140, 0)
    """RGB of the top-k reference (dataset) cameras."""
    interpolated_color: Tuple[int, int, int] = (0, 190, 255)
    """RGB of the interpolated (novel) cameras."""
    scale: float = 0.3
    """Frustum size in metres of the scene (our dataparsers keep metres; viser draws them ×10)."""


@dataclass
class FrustumSpec:
    """One camera of a proposal, ready for ``viser`` ``scene.add_camera_frustum``."""

    name: str
    """Scene-tree name of the node."""
    kind: FrustumKind
    """A reference (dataset) view or an interpolated (rendered) one."""
    index: int
    """Position among the proposal's views of this kind (reference: top-k order; interpolated: pose order)."""
    camera: int
    """Reference: the dataset camera index. Interpolated: the row in ``ObjectViews.interpolated.poses``."""
    fov: float
    """Vertical field of view in radians, 2·atan(H / (2·fy))."""
    aspect: float
    """Width over height of the image."""
    wxyz: np.ndarray
    """[4] viser orientation (OpenCV camera axes)."""
    position: np.ndarray
    """[3] viser position (nerfstudio world × VISER_NERFSTUDIO_SCALE_RATIO)."""
    color: Tuple[int, int, int]
    """RGB of the frustum."""
    c2w: np.ndarray
    """[3, 4] the pose it shows: OpenGL camera-to-world, nerfstudio world frame."""


def c2w_to_viser(c2w: Float[Tensor, "3 4"]) -> Tuple[np.ndarray, np.ndarray]:
    """(wxyz [4], position [3]) of a viser camera node showing an OpenGL camera-to-world pose ([3, 4] or [4, 4])."""
    c2w = np.asarray(torch.as_tensor(c2w).detach().cpu().double(), dtype=np.float64)
    assert c2w.shape in ((3, 4), (4, 4)), c2w.shape
    rotation = vtf.SO3.from_matrix(c2w[:3, :3]) @ _GL_TO_CV
    return rotation.wxyz, c2w[:3, 3] * VISER_NERFSTUDIO_SCALE_RATIO


def viser_to_c2w(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
    """[3, 4] OpenGL camera-to-world (nerfstudio world) of a viser camera node; inverse of :func:`c2w_to_viser`."""
    rotation = (vtf.SO3(np.asarray(wxyz, dtype=np.float64)) @ _GL_TO_CV.inverse()).as_matrix()
    return np.concatenate([rotation, np.asarray(position, dtype=np.float64)[:, None] / VISER_NERFSTUDIO_SCALE_RATIO], 1)


def vertical_fov(K: Float[Tensor, "3 3"], height: int) -> float:
    """Vertical field of view 2·atan(H / (2·fy)) in radians of intrinsics K at image height H."""
    return float(2.0 * math.atan(float(height) / (2.0 * float(K[1, 1]))))


def proposal_frustums(
    scene,
    views,
    instance: int,
    style: FrustumStyle,
    prefix: str = "/nvsmask3d/cameras",
) -> List[FrustumSpec]:
    """The reference cameras (top-k, frame order) and interpolated cameras of one proposal, as frustum specs.

    Args:
        scene: ``nvsmask3d.nvs.views.SceneCameras`` (dataset poses [C, 3, 4], intrinsics [C, 3, 3], (W, H)).
        views: ``nvsmask3d.nvs.views.ObjectViews`` from ``select_views`` (any set of proposals).
        instance: row of the proposal in ``views``.
        style: colours and size.
        prefix: scene-tree folder of the nodes.

    Returns:
        k_m reference specs then λ_m interpolated specs (k_m = the proposal's valid views,
        λ_m = N_interp·(k_m − 1)); empty when no camera sees the proposal.
    """
    W, H = int(scene.image_size[0]), int(scene.image_size[1])
    aspect = W / H
    specs: List[FrustumSpec] = []
    refs = views.top_k.views[instance][views.top_k.valid[instance]].tolist()
    for i, cam in enumerate(refs):
        specs.append(_spec(f"{prefix}/reference_{i:03d}", "reference", i, int(cam), scene.c2w[cam], scene.K[cam],
                           H, aspect, style.reference_color))
    rows = torch.nonzero(views.interpolated.instance == instance).flatten().tolist()
    for j, row in enumerate(rows):
        specs.append(_spec(f"{prefix}/interpolated_{j:03d}", "interpolated", j, int(row),
                           views.interpolated.poses[row], views.interpolated_K[row], H, aspect,
                           style.interpolated_color))
    return specs


def median_position(views, instance: int) -> np.ndarray:
    """[3] viser position of a proposal's geometric median (NaN when no camera sees it)."""
    return views.medians[instance].detach().cpu().double().numpy() * VISER_NERFSTUDIO_SCALE_RATIO


def _spec(name, kind, index, camera, c2w, K, H, aspect, color) -> FrustumSpec:
    wxyz, position = c2w_to_viser(c2w)
    return FrustumSpec(
        name=name, kind=kind, index=index, camera=camera, fov=vertical_fov(K, H), aspect=aspect, wxyz=wxyz,
        position=position, color=tuple(color), c2w=np.asarray(torch.as_tensor(c2w)[:3, :4].detach().cpu().double()),
    )
