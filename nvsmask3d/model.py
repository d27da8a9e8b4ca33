"""The NVSMask3D scene representation: splatfacto with one frozen Gaussian per input point.

Gaussian i is point i of the dataparser's point cloud (file order) and therefore row i of every instance mask,
so the same masks that select points select Gaussians. Means are never optimised, and nothing densifies, culls,
prunes or resets opacities, so the Gaussian count and order never change.

Differences from ``SplatfactoModel`` are all made through its hooks:
- ``populate_modules``: our own initialisation (no hard-coded CUDA, colours from the points unpermuted, means
  frozen, no densification strategy, LPIPS built lazily so training works offline);
- ``get_gaussian_param_groups``: leaves out ``means``;
- ``get_training_callbacks``: drops the strategy's post-backward refinement;
- ``get_outputs``: renders through an injectable rasterizer (gsplat on CUDA, our torch reference elsewhere), and
  reads a training camera's image size from the GPU only once (no per-step host sync);
- ``get_metrics_dict``: the training PSNR as plain tensor arithmetic;
- ``get_loss_dict``: splatfacto's losses, the image loss as one fused function
  (:func:`nvsmask3d.render.image_loss.l1_ssim_loss`, the same values) and nothing copied from the host per step;
- the SSIM of the metrics is pytorch_msssim's, with its filterings stacked (:class:`StackedSSIM`);
- the initial scales come from a multi-threaded k-d tree (:func:`knn_distances`, the same distances as
  splatfacto's scikit-learn k-NN).

A training step on CUDA waits for the GPU only inside gsplat (its intersection count, and the camera inverse of its
SH evaluation): a training camera's intrinsics, view matrix and image size are made on the GPU once and reused.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Literal, Optional, Tuple, Type, Union
from urllib.parse import urlparse

import torch
from nerfstudio.cameras.cameras import Cameras
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes, TrainingCallbackLocation
from nerfstudio.models.splatfacto import RGB2SH, SplatfactoModel, SplatfactoModelConfig
from rich.markup import escape
from torch import Tensor, nn
from torch.nn import Parameter

from nvsmask3d.console import CONSOLE, UserInputError, exception_line
from nvsmask3d.offline import host_unreachable
from nvsmask3d.render.image_loss import L1SSIMLoss
from nvsmask3d.render.projection import world_to_camera

# splatfacto's eval background (viser's default background colour); also used for segmented-Gaussian prompts.
EVAL_BACKGROUND = (0.1490, 0.1647, 0.2157)


@dataclass
class NVSMask3DModelConfig(SplatfactoModelConfig):
    """Splatfacto with anchored Gaussians: one Gaussian per input point, means frozen, no densification."""

    _target: Type = field(default_factory=lambda: NVSMask3DModel)
    rasterizer: Literal["auto", "gsplat", "torch"] = "auto"
    """Render backend: gsplat's CUDA rasterizer, our torch reference rasterizer (CPU or GPU), or auto (gsplat when
    CUDA is available, torch otherwise)."""
    stop_split_at: int = 0
    """Refinement is off: no split, duplicate, cull or opacity reset, so Gaussian i stays point i."""
    use_scale_regularization: bool = True
    """Penalise needle-like Gaussians (as the NVSMask3D authors train)."""
    init_opacity: float = 0.1
    """Initial opacity of every Gaussian (stored as its logit)."""
    min_init_scale: float = 1e-4
    """Lower bound (metres) for the initial scale, so duplicate points do not start with log(0)."""
    tile_size: int = 8
    """Rasterizer tile size in pixels (gsplat's, and the torch rasterizer's same tile rule); 8 trains about 10 %
    faster than gsplat's default 16 on an H100."""
    fused_loss: bool = True
    """The image loss as one function with a written-out backward (:mod:`nvsmask3d.render.image_loss`, the same
    values, no host sync); False: splatfacto's expression through autograd with the stacked SSIM (faster alone, 2.9
    against 3.7 ms forward and backward at 1200x680 on an H100, but it waits for the GPU once a step)."""
    compile_loss: bool = False
    """On CUDA, ``torch.compile`` the fused image loss's elementwise parts (the same function; eager when compiling
    is unavailable). Off by default: it measured no faster on an H100 and costs a few seconds of compiling."""

    def validate(self) -> None:
        """One line for an option outside its range (the opacity is stored as its logit, the scale as its log)."""
        if not 0.0 < self.init_opacity < 1.0:
            raise UserInputError(f"--pipeline.model.init-opacity must be in (0, 1), got {self.init_opacity}")
        if not self.min_init_scale > 0.0:
            raise UserInputError(f"--pipeline.model.min-init-scale must be > 0, got {self.min_init_scale}")
    compute_lpips: bool = True
    """Report LPIPS in image metrics. Its AlexNet weights come from the PyTorch hub; when they cannot be loaded
    (offline), LPIPS is reported as NaN with one notice instead of failing."""


class StackedSSIM(nn.Module):
    """pytorch_msssim's ``SSIM(data_range=1, size_average=True, win_size=11, win_sigma=1.5, K=(0.01, 0.03))``, the
    same function: its five Gaussian filterings (of X, Y, X², Y², XY) run as one grouped filtering of the stacked
    maps, two convolution launches instead of ten (forward and backward), through pytorch_msssim's own window and
    filter. Inputs [B, C, H, W]; returns the mean SSIM over images, channels and valid pixels."""

    def __init__(self, channel: int = 3, data_range: float = 1.0, win_size: int = 11, win_sigma: float = 1.5,
                 K=(0.01, 0.03)) -> None:
        super().__init__()
        from pytorch_msssim.ssim import _fspecial_gauss_1d

        self.channel, self.data_range, self.K = channel, data_range, K
        # [5C, 1, 1, win]: the window of every stacked map
        self.win = _fspecial_gauss_1d(win_size, win_sigma).repeat([5 * channel, 1, 1, 1])

    def forward(self, X: Tensor, Y: Tensor) -> Tensor:
        from pytorch_msssim.ssim import gaussian_filter

        assert X.shape == Y.shape and X.ndim == 4 and X.shape[1] == self.channel, (X.shape, Y.shape)
        C = self.channel
        C1 = (self.K[0] * self.data_range) ** 2
        C2 = (self.K[1] * self.data_range) ** 2
        filtered = gaussian_filter(torch.cat([X, Y, X * X, Y * Y, X * Y], dim=1), self.win.to(X.device, X.dtype))
        mu1, mu2, xx, yy, xy = filtered.split(C, dim=1)
        mu1_sq, mu2_sq, mu1_mu2 = mu1.pow(2), mu2.pow(2), mu1 * mu2
        sigma1_sq, sigma2_sq, sigma12 = xx - mu1_sq, yy - mu2_sq, xy - mu1_mu2
        cs_map = (2 * sigma12 + C2) / (sigma1_sq + sigma2_sq + C2)
        ssim_map = ((2 * mu1_mu2 + C1) / (mu1_sq + mu2_sq + C1)) * cs_map
        return torch.flatten(ssim_map, 2).mean(-1).mean()


def knn_distances(points: Tensor, k: int) -> Tensor:
    """[N, k] float32 distances from each point to its k nearest other points, nearest first: splatfacto's
    ``k_nearest_sklearn`` distances, from scipy's k-d tree on every core.

    Args:
        points: [N, 3] points (N > k).
        k: Neighbours per point.
    """
    import numpy as np
    from scipy.spatial import cKDTree

    x = points.detach().cpu().numpy()
    assert x.ndim == 2 and x.shape[0] > k >= 1, (x.shape, k)
    # Neighbour ranks 2..k+1: rank 1 is the point itself (or a duplicate of it, at the same distance 0).
    distances, _ = cKDTree(x).query(x, k=list(range(2, k + 2)), workers=-1)
    return torch.from_numpy(np.asarray(distances, dtype=np.float32))


def lpips_backbone_weights() -> Tuple[str, Path]:
    """(URL, file in the torch hub cache) of the torchvision AlexNet weights behind torchmetrics' LPIPS."""
    from torchvision.models import AlexNet_Weights

    url = AlexNet_Weights.DEFAULT.url
    return url, Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(urlparse(url).path)


def _notice(line: str) -> None:
    """One yellow line, printed as it is (no markup, no wrapping)."""
    CONSOLE.print(f"[yellow]{escape(line)}[/yellow]", soft_wrap=True, highlight=False)


class LazyLPIPS(nn.Module):
    """LPIPS that is only built when first used, and degrades to NaN when its weights are unavailable.

    Offline is detected once: when the AlexNet weights are not in the torch hub cache and their host cannot be
    reached (:func:`nvsmask3d.offline.host_unreachable`: ``HF_HUB_OFFLINE``, or one short connection attempt), it
    prints one line and reports NaN without trying to download."""

    def __init__(self, enabled: bool = True) -> None:
        super().__init__()
        # A plain dict keeps the metric out of the state dict, so checkpoints do not depend on it.
        self._cache: Dict[str, Optional[nn.Module]] = {}
        self.enabled = enabled

    @staticmethod
    def _build(device: torch.device) -> Optional[nn.Module]:
        url, weights = lpips_backbone_weights()
        if not weights.is_file() and host_unreachable(url):
            _notice(f"LPIPS is unavailable: the AlexNet weights are not in the torch hub cache ({weights}) and "
                    f"{urlparse(url).hostname} cannot be reached (offline); reporting NaN. Put the weights there to "
                    "enable it.")
            return None
        try:
            from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

            return LearnedPerceptualImagePatchSimilarity(normalize=True).to(device)
        except Exception as err:  # a failed download, or an unreadable weights file
            _notice(f"LPIPS is unavailable ({exception_line(err, 120)}); reporting NaN. Put the AlexNet weights in the torch hub cache "
                    f"({weights}) to enable it.")
            return None

    def forward(self, a: Tensor, b: Tensor) -> Tensor:
        if not self.enabled:
            return torch.tensor(float("nan"))
        if "metric" not in self._cache:
            self._cache["metric"] = self._build(a.device)
        metric = self._cache["metric"]
        if metric is None:
            return torch.tensor(float("nan"))
        return metric.to(a.device)(a, b)


class NVSMask3DModel(SplatfactoModel):
    """Splatfacto with Gaussian i anchored at point i (see the module docstring)."""

    config: NVSMask3DModelConfig
    highlight_mask: Optional[Tensor] = None
    """[N] bool over the Gaussians, or None (default). When set, renders outside training (the viewer) show only
    these Gaussians: the viewer panel's text-query highlight. Never applied while training."""
    colour_override: Optional[Tensor] = None
    """[N, 3] RGB in [0, 1] per Gaussian, or None (default). When set, renders outside training (the viewer) draw
    each Gaussian in this colour, the same from every side: the viewer panel's "Colour by". Never applied while
    training."""

    def __init__(self, *args, rasterize_fn: Optional[Callable] = None, **kwargs) -> None:
        self._injected_rasterize_fn = rasterize_fn
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ set-up
    def populate_modules(self) -> None:
        if self.seed_points is None or self.seed_points[0].shape[0] == 0:
            raise ValueError(
                "nvsmask3d needs the scene's point cloud (one Gaussian per point): the dataparser gave no "
                "points3D_xyz. Use an nvsmask3d-* dataparser."
            )
        if self.config.use_bilateral_grid:
            raise ValueError("nvsmask3d does not support the bilateral grid (use_bilateral_grid must be False).")
        points = self.seed_points[0].detach().float().cpu()
        colors = self.seed_points[1].detach().cpu()
        assert points.ndim == 2 and points.shape[1] == 3, points.shape
        assert colors.shape == points.shape, (colors.shape, points.shape)
        num_points = points.shape[0]

        # Means are a Parameter (so checkpoints, exporters and the viewer see splatfacto's layout) that never
        # receives gradients and has no optimizer.
        means = Parameter(points.clone(), requires_grad=False)
        if num_points > 1:
            avg_dist = knn_distances(points, min(3, num_points - 1)).mean(dim=-1, keepdim=True)
        else:
            avg_dist = torch.ones(1, 1) * 0.01
        avg_dist = avg_dist.clamp_min(self.config.min_init_scale)
        scales = Parameter(torch.log(avg_dist.repeat(1, 3)))
        # Isotropic initial scales make the initial rotation irrelevant: identity keeps init deterministic.
        quats = Parameter(torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(num_points, 1))
        dim_sh = (self.config.sh_degree + 1) ** 2
        rgb = colors.float() / 255.0
        shs = torch.zeros(num_points, dim_sh, 3)
        if self.config.sh_degree > 0:
            shs[:, 0, :] = RGB2SH(rgb)
        else:
            shs[:, 0, :] = torch.logit(rgb, eps=1e-10)
        opacities = Parameter(torch.full((num_points, 1), math.log(self.config.init_opacity / (1 - self.config.init_opacity))))
        self.gauss_params = torch.nn.ParameterDict(
            {
                "means": means,
                "scales": scales,
                "quats": quats,
                "features_dc": Parameter(shs[:, 0, :].clone()),
                "features_rest": Parameter(shs[:, 1:, :].clone()),
                "opacities": opacities,
            }
        )
        self.camera_optimizer = self.config.camera_optimizer.setup(num_cameras=self.num_train_data, device="cpu")

        from torchmetrics.image import PeakSignalNoiseRatio

        self.psnr = PeakSignalNoiseRatio(data_range=1.0)
        self.ssim = StackedSSIM(channel=3, data_range=1.0)  # pytorch_msssim's SSIM, fewer convolution launches
        # splatfacto's (1 - λ) L1 + λ (1 - SSIM), fused (the same function)
        self.image_loss = L1SSIMLoss(self.config.ssim_lambda, compile=self.config.compile_loss, notice=_notice)
        self.lpips = LazyLPIPS(enabled=self.config.compute_lpips)
        self.step = 0
        self.crop_box = None
        self.background_color = torch.tensor(EVAL_BACKGROUND)
        if self.config.background_color != "random":
            from nerfstudio.utils.colors import get_color

            self.background_color = get_color(self.config.background_color)
        # No densification strategy: splatfacto's refinement would reorder and resize the Gaussians.
        self.strategy = None
        self.info: Dict = {}
        self._rasterize_fn: Optional[Callable] = self._injected_rasterize_fn
        # (training camera index, downscale factor) -> (W, H): see _camera_size
        self._train_sizes: Dict[Tuple[int, float], Tuple[int, int]] = {}
        # (training camera index, downscale factor) -> [1, 3, 3] K on the model's device; camera index -> [1, 4, 4]
        # view matrix (without a camera optimizer): see _train_camera
        self._train_Ks: Dict[Tuple[int, float], Tensor] = {}
        self._train_viewmats: Dict[int, Tensor] = {}

    @property
    def rasterize_fn(self) -> Callable:
        """The rasterizer in use (``gsplat.rasterization``-compatible), resolved on first use."""
        if self._rasterize_fn is None:
            from nvsmask3d.render import get_rasterizer

            self._rasterize_fn = get_rasterizer(self.config.rasterizer)
        return self._rasterize_fn

    def load_state_dict(self, dict, **kwargs):  # type: ignore[override]
        result = super().load_state_dict(dict, **kwargs)
        # splatfacto's loader recreates every Gaussian parameter as trainable: freeze the means again.
        self.gauss_params["means"].requires_grad_(False)
        return result

    def get_gaussian_param_groups(self) -> Dict[str, List[Parameter]]:
        return {name: [self.gauss_params[name]] for name in ["scales", "quats", "features_dc", "features_rest", "opacities"]}

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        # Only the step bookkeeping; splatfacto's second callback runs the densification strategy.
        return [
            TrainingCallback(
                [TrainingCallbackLocation.BEFORE_TRAIN_ITERATION],
                self.step_cb,
                args=[training_callback_attributes.optimizers],
            )
        ]

    def step_post_backward(self, step):  # pragma: no cover - never registered, kept inert for safety
        return None

    # --------------------------------------------------------------- rendering
    def _sh_degree_now(self) -> Optional[int]:
        if self.config.sh_degree == 0:
            return None
        if not self.training:
            return self.config.sh_degree
        return min(self.step // self.config.sh_degree_interval, self.config.sh_degree)

    def rasterize(
        self,
        camera_to_worlds: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        point_mask: Optional[Tensor] = None,
        render_mode: str = "RGB+ED",
        backgrounds: Optional[Tensor] = None,
        sh_degree: Optional[int] = -1,
        colours: Optional[Tensor] = None,
        viewmats: Optional[Tensor] = None,
    ):
        """Rasterize the Gaussians (or a subset) for a batch of pinhole cameras of one size.

        Args:
            camera_to_worlds: [C, 3, 4] OpenGL camera-to-world (nerfstudio convention).
            Ks: [C, 3, 3] intrinsics at (width, height).
            point_mask: optional [N] bool over the points/Gaussians: render only these.
            render_mode: gsplat render mode ("RGB", "RGB+ED", ...).
            backgrounds: optional [C, 3] colours composited by the rasterizer.
            sh_degree: SH degree to evaluate; -1 means the model's current degree.
            colours: optional [N, 3] RGB in [0, 1] that replace the Gaussians' own colours (no SH).
            viewmats: optional [C, 4, 4] world-to-camera matrices of ``camera_to_worlds`` on the model's device,
                already computed (:func:`world_to_camera`).

        Returns:
            (render [C, H, W, D], alpha [C, H, W, 1], info dict) as gsplat's ``rasterization``.
        """
        assert camera_to_worlds.ndim == 3 and camera_to_worlds.shape[1:] == (3, 4), camera_to_worlds.shape
        assert Ks.shape == (camera_to_worlds.shape[0], 3, 3), Ks.shape
        p = self.gauss_params
        if point_mask is not None:
            assert point_mask.shape == (self.num_points,) and point_mask.dtype == torch.bool, point_mask.shape
            sel = point_mask.to(self.device)
            means, quats, scales = p["means"][sel], p["quats"][sel], p["scales"][sel]
            opacities, dc, rest = p["opacities"][sel], p["features_dc"][sel], p["features_rest"][sel]
        else:
            means, quats, scales = p["means"], p["quats"], p["scales"]
            opacities, dc, rest = p["opacities"], p["features_dc"], p["features_rest"]
        degree = self._sh_degree_now() if sh_degree == -1 else sh_degree
        colors = torch.cat((dc[:, None, :], rest), dim=1)
        if self.config.sh_degree == 0:
            colors = torch.sigmoid(colors).squeeze(1)
            degree = None
        if colours is not None:
            colors = colours.to(self.device).float()
            colors = colors[point_mask.to(self.device)] if point_mask is not None else colors
            degree = None
        if viewmats is None:
            viewmats = world_to_camera(camera_to_worlds.to(self.device))
        return self.rasterize_fn(
            means=means,
            quats=quats,
            scales=torch.exp(scales),
            opacities=torch.sigmoid(opacities).squeeze(-1),
            colors=colors,
            viewmats=viewmats,
            Ks=Ks.to(self.device),
            width=int(width),
            height=int(height),
            packed=False,
            near_plane=0.01,
            far_plane=1e10,
            render_mode=render_mode,
            sh_degree=degree,
            sparse_grad=False,
            absgrad=False,
            rasterize_mode=self.config.rasterize_mode,
            backgrounds=backgrounds,
            tile_size=self.config.tile_size,
        )

    def _camera_size(self, camera: Cameras, scale: float) -> Tuple[int, int]:
        """(W, H) of a one-camera batch (already rescaled by ``1 / scale``) as Python ints.

        Reading them off a camera on the GPU waits for all queued GPU work. A training camera's size never changes,
        so it is read once per (training camera index, downscale factor) and remembered: training steps then
        queue their work without waiting for the previous step to finish."""
        idx = (camera.metadata or {}).get("cam_idx") if self.training else None
        key = None if idx is None else (int(idx), float(scale))
        if key is not None and key in self._train_sizes:
            return self._train_sizes[key]
        size = (int(camera.width.item()), int(camera.height.item()))
        if key is not None:
            self._train_sizes[key] = size
        return size

    def _train_camera(
        self, camera: Cameras, scale: float, camera_to_worlds: Tensor
    ) -> Tuple[Tensor, int, int, Optional[Tensor]]:
        """(K [1, 3, 3] on the model's device, W, H, view matrix [1, 4, 4] or None: computed from
        ``camera_to_worlds``) of a one-camera batch rendered at ``1 / scale`` of its resolution.

        nerfstudio builds K on the CPU from the camera's tensors (a wait for the GPU per value, and a copy back) and
        rescales the camera through a tensor copied from the host. A training camera (``metadata["cam_idx"]``) is
        resolved that way once per downscale factor; its K and size (and, without a camera optimizer, which would
        move its pose, its view matrix) are then reused, so a training step queues its work without waiting."""
        idx = (camera.metadata or {}).get("cam_idx") if self.training else None
        key = None if idx is None else (int(idx), float(scale))
        if key is not None and key in self._train_Ks:
            W, H = self._train_sizes[key]
            return self._train_Ks[key], W, H, self._train_viewmats.get(key[0])
        camera.rescale_output_resolution(1 / scale)
        Ks = camera.get_intrinsics_matrices().reshape(-1, 3, 3)[:1].to(self.device)
        W, H = self._camera_size(camera, scale)
        camera.rescale_output_resolution(scale)
        if key is None:
            return Ks, W, H, None
        self._train_Ks[key] = Ks
        if self.camera_optimizer.config.mode == "off":
            self._train_viewmats[key[0]] = world_to_camera(camera_to_worlds.reshape(-1, 3, 4)[:1].to(self.device))
        return Ks, W, H, self._train_viewmats.get(key[0])

    def autograd_image_loss(self, pred: Tensor, gt: Tensor) -> Tensor:
        """splatfacto's image loss of [H, W, 3] images as splatfacto writes it, through autograd with the stacked
        SSIM (``fused_loss`` False; the fused loss's reference in ``benchmarks/train_step.py``)."""
        l1 = torch.abs(gt - pred).mean()
        ssim = self.ssim(gt.permute(2, 0, 1)[None, ...], pred.permute(2, 0, 1)[None, ...])
        return (1 - self.config.ssim_lambda) * l1 + self.config.ssim_lambda * (1 - ssim)

    def get_loss_dict(self, outputs, batch, metrics_dict=None) -> Dict[str, Tensor]:
        """Splatfacto's losses (``main_loss``, ``scale_reg``, the camera optimizer's), the same values: the image loss
        is the fused :func:`~nvsmask3d.render.image_loss.l1_ssim_loss`, and the steps without scale regularisation
        make their zero on the device rather than copying one from the host (a wait for the GPU)."""
        gt_img = self.composite_with_background(self.get_gt_img(batch["image"]), outputs["background"])
        pred_img = outputs["rgb"]
        # As splatfacto: the masked part of both images is set to black (also inside the SSIM windows).
        if "mask" in batch:
            mask = self._downscale_if_required(batch["mask"]).to(self.device)
            assert mask.shape[:2] == gt_img.shape[:2] == pred_img.shape[:2]
            gt_img = gt_img * mask
            pred_img = pred_img * mask
        image_loss = self.image_loss if self.config.fused_loss else self.autograd_image_loss
        main_loss = image_loss(pred_img, gt_img)
        if self.config.use_scale_regularization and self.step % 10 == 0:
            scale_exp = torch.exp(self.scales)
            # splatfacto's expression; the ratio bound is a CPU scalar tensor, which CUDA kernels take as an argument
            scale_reg = (
                torch.maximum(scale_exp.amax(dim=-1) / scale_exp.amin(dim=-1), torch.tensor(self.config.max_gauss_ratio))
                - self.config.max_gauss_ratio
            )
            scale_reg = 0.1 * scale_reg.mean()
        else:
            scale_reg = torch.zeros((), device=self.device)
        loss_dict = {"main_loss": main_loss, "scale_reg": scale_reg}
        if self.training:
            self.camera_optimizer.get_loss_dict(loss_dict)
        return loss_dict

    def get_metrics_dict(self, outputs, batch) -> Dict[str, Tensor]:
        """Splatfacto's metrics; while training, the PSNR is plain tensor arithmetic (the same value as the
        torchmetrics metric for one image, without its state bookkeeping), since only every few steps are logged."""
        if not self.training:
            return super().get_metrics_dict(outputs, batch)
        gt = self.composite_with_background(self.get_gt_img(batch["image"]), outputs["background"])
        mse = torch.mean((outputs["rgb"].detach() - gt) ** 2)
        metrics: Dict = {"psnr": -10.0 * torch.log10(mse), "gaussian_count": self.num_points}
        self.camera_optimizer.get_metrics_dict(metrics)
        return metrics

    def get_outputs(self, camera: Cameras) -> Dict[str, Union[Tensor, List]]:
        """Render one camera (splatfacto's output dictionary: rgb, depth, accumulation, background)."""
        if not isinstance(camera, Cameras):
            raise TypeError(f"get_outputs expects a Cameras object, got {type(camera).__name__}")
        if self.training:
            assert camera.shape[0] == 1, "Only one camera at a time"
            camera_to_worlds = self.camera_optimizer.apply_to_camera(camera)
        else:
            camera_to_worlds = camera.camera_to_worlds
        point_mask = None
        if not self.training:
            if self.crop_box is not None:
                point_mask = self.crop_box.within(self.means).squeeze(-1)
            if self.highlight_mask is not None:
                highlight = self.highlight_mask.to(self.means.device)
                point_mask = highlight if point_mask is None else point_mask & highlight
            if point_mask is not None and not bool(point_mask.any()):
                return self.get_empty_outputs(int(camera.width.item()), int(camera.height.item()), self.background_color)

        scale = self._get_downscale_factor()
        Ks, W, H, viewmats = self._train_camera(camera, scale, camera_to_worlds)
        self.last_size = (H, W)

        render_mode = "RGB+ED" if (self.config.output_depth_during_training or not self.training) else "RGB"
        render, alpha, self.info = self.rasterize(
            camera_to_worlds.reshape(-1, 3, 4)[:1], Ks.reshape(-1, 3, 3)[:1], W, H, point_mask, render_mode,
            colours=None if self.training else self.colour_override, viewmats=viewmats,
        )
        background = self._get_background_color()
        rgb = torch.clamp(render[..., :3] + (1 - alpha) * background, 0.0, 1.0)
        depth = None
        if render_mode == "RGB+ED":
            depth = render[..., 3:4]
            depth = torch.where(alpha > 0, depth, depth.detach().max()).squeeze(0)
        if not self.training:
            background = background.expand(H, W, 3)
        return {"rgb": rgb.squeeze(0), "depth": depth, "accumulation": alpha.squeeze(0), "background": background}

    @torch.no_grad()
    def render_poses(
        self,
        camera_to_worlds: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        point_mask: Optional[Tensor] = None,
        background: Optional[Tensor] = None,
        depth_only: bool = False,
    ) -> Dict[str, Tensor]:
        """Render C poses of one size from the Gaussians selected by ``point_mask`` (all when None).

        Used for interpolated views, segmented-Gaussian prompts and occlusion tests: the mask is over the input
        points, so an instance mask renders exactly that instance.

        Args:
            camera_to_worlds: [C, 3, 4] OpenGL camera-to-world.
            Ks: [C, 3, 3] intrinsics at (width, height).
            point_mask: [N] bool over the points, or None for the whole scene.
            background: [3] colour behind the Gaussians (default: splatfacto's eval background).
            depth_only: skip the colours (no "rgb" key): depth and alpha only, the same values, less work (what
                occlusion tests need).

        Returns:
            rgb [C, H, W, 3], depth [C, H, W, 1] (expected depth, 0 where nothing was hit), alpha [C, H, W, 1].
        """
        c2w = camera_to_worlds.reshape(-1, 3, 4)
        Ks = Ks.reshape(-1, 3, 3)
        C, W, H = c2w.shape[0], int(width), int(height)
        bg = (self.background_color if background is None else torch.as_tensor(background)).to(self.device).float()
        if point_mask is not None and not bool(point_mask.any()):
            empty = {
                "depth": torch.zeros(C, H, W, 1, device=self.device),
                "alpha": torch.zeros(C, H, W, 1, device=self.device),
            }
            return empty if depth_only else {"rgb": bg.expand(C, H, W, 3).clone(), **empty}
        render, alpha, _ = self.rasterize(c2w, Ks, W, H, point_mask, "ED" if depth_only else "RGB+ED", sh_degree=-1)
        depth = torch.where(alpha > 0, render[..., -1:], torch.zeros_like(alpha))
        if depth_only:
            return {"depth": depth, "alpha": alpha}
        rgb = torch.clamp(render[..., :3] + (1 - alpha) * bg, 0.0, 1.0)
        return {"rgb": rgb, "depth": depth, "alpha": alpha}

    @torch.no_grad()
    def render_subset(
        self,
        cameras: Cameras,
        point_mask: Optional[Tensor] = None,
        background: Optional[Tensor] = None,
    ) -> Dict[str, Tensor]:
        """:meth:`render_poses` for nerfstudio cameras sharing one width and height."""
        widths, heights = cameras.width.reshape(-1), cameras.height.reshape(-1)
        if not (bool((widths == widths[0]).all()) and bool((heights == heights[0]).all())):
            raise ValueError("render_subset renders cameras of one size at a time")
        return self.render_poses(
            cameras.camera_to_worlds,
            cameras.get_intrinsics_matrices(),
            int(widths[0]),
            int(heights[0]),
            point_mask,
            background,
        )
