"""Optional SAM refinement of the reference-view masks (paper, "with SAM"; docs/method.md#sam).

On a reference (dataset) view the instance's pixel mask is the projection of its depth-validated 3D points
(:func:`nvsmask3d.nvs.prompts.object_pixel_masks`): sparse and noisy at the borders. With SAM, the mask used for
the crops is instead SAM's, prompted with ``points_per_round`` positive points sampled from that projected mask,
over ``rounds`` rounds of fresh random points, keeping the mask SAM scores best (its predicted IoU): 10 rounds of 5
points, as OpenMask3D (``num_random_rounds: 10``, ``num_selected_points: 5``) and the authors run it. The caller then
takes :func:`~nvsmask3d.nvs.prompts.mask_boxes` of the refined masks and the 3-level crops
(:func:`~nvsmask3d.nvs.prompts.multi_level_boxes`), as OpenMask3D does.

Needs Meta's ``segment-anything`` package (``pip install nvsmask3d[sam]``), imported only when a
:class:`SamRefiner` is made, and a checkpoint (``sam_vit_h_4b8939.pth``, ``sam_vit_l_0b3195.pth`` or
``sam_vit_b_01ec64.pth`` from the segment-anything repository's model list).

Decisions:
    * The image embedding (the ViT encoder at 1024 × 1024) is the cost, so it is computed once per view and
      batched over views (``encoder_batch`` views per forward); images are resized exactly as
      ``SamPredictor.set_image`` does (its ``ResizeLongestSide.apply_image`` on the uint8 image). The embedding
      is then handed to the real ``SamPredictor`` (the state ``set_torch_image`` would leave: ``features``,
      ``original_size``, ``input_size``, ``is_image_set``), and all rounds of a view go through one
      ``SamPredictor.predict_torch`` call, one prompt per round in the prompt batch (SAM's decoder batches
      prompts over one image embedding).
    * Points: ``min(points_per_round, mask pixels)`` distinct pixels per round, uniformly among the mask's pixels,
      all labelled foreground, passed to SAM in SAM's own convention: pixel (i, j) is the point (x, y) = (j, i),
      and SAM's prompt encoder adds the half pixel itself (``PromptEncoder._embed_points``: ``points + 0.5``,
      "shift to center of pixel") after scaling the point to its resized frame, so SAM encodes the pixel's
      centre — exactly (j + 0.5, i + 0.5), the project's convention (docs/method.md#conventions), when it does
      not rescale the image. Adding 0.5 here as well would move every prompt half a pixel right and down.
      (OpenMask3D and the authors pass the same integer pixel indices.) One ``torch.Generator`` seeded with
      ``seed`` per :meth:`SamRefiner.refine` call, drawn view after view in order: the same call gives the same masks,
      independent of ``encoder_batch`` and of the device.
    * Best mask: the highest predicted IoU over rounds (and over SAM's three outputs with
      ``multimask_output``); ties go to the earliest round / output.
    * A view whose projected mask is empty is not embedded; it gets an empty mask and score 0.0. A SAM mask
      that comes out empty is returned as it is (``mask_boxes`` flags it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, List, Literal, Optional, Tuple, Union

import numpy as np
import torch
from jaxtyping import Bool, Float, Shaped
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.untrusted import load_torch_file
from nvsmask3d.settings.run import RunSettings

if TYPE_CHECKING:  # pragma: no cover
    from segment_anything.modeling import Sam

INSTALL_HINT = "pip install nvsmask3d[sam]"

#: The official checkpoint file of each model type (for messages only; any file name is accepted).
CHECKPOINT_NAMES = {
    "vit_h": "sam_vit_h_4b8939.pth",
    "vit_l": "sam_vit_l_0b3195.pth",
    "vit_b": "sam_vit_b_01ec64.pth",
}


@dataclass
class SamConfig:
    """SAM refinement of the reference-view masks."""

    checkpoint: Optional[Path] = None
    """SAM weights (a state dict saved with ``torch.save``, like the official ``sam_vit_h_4b8939.pth``).
    Required unless ``random_weights``."""
    model_type: Literal["vit_h", "vit_l", "vit_b"] = "vit_h"
    """SAM architecture of the checkpoint."""
    points_per_round: int = 5
    """Positive point prompts per round, sampled from the projected 3D mask (fewer if the mask has fewer pixels).
    5, as OpenMask3D (``num_selected_points``) and the paper's authors."""
    rounds: int = 10
    """Rounds of fresh random points per view; the mask SAM scores best over the rounds is kept. 10, as OpenMask3D
    (``num_random_rounds``) and the paper's authors; fewer rounds are cheaper (one prompt each in SAM's decoder
    batch) but keep a worse mask more often."""
    multimask_output: bool = False
    """Ask SAM for its three masks per prompt and keep the best of them too (SAM advises False for
    multi-point prompts)."""
    seed: int = 0
    """Seed of the point sampling (one generator per ``refine`` call)."""
    device: Optional[str] = None
    """Device of the model; None: CUDA when available, else CPU."""
    encoder_batch: int = 4
    """Views per image-encoder forward (activation memory grows with it; lower it if the encoder runs out of
    memory)."""
    random_weights: bool = False
    """Build ``model_type`` with random weights instead of loading ``checkpoint`` (tests and offline plumbing
    runs only: the masks are then meaningless)."""

    def __post_init__(self) -> None:
        if self.model_type not in CHECKPOINT_NAMES:
            raise UserInputError(f"SAM model_type must be one of {sorted(CHECKPOINT_NAMES)}, got {self.model_type!r}")
        if self.encoder_batch < 1:
            raise UserInputError(f"SAM encoder_batch must be >= 1, got {self.encoder_batch}")
        if self.checkpoint is not None:
            self.checkpoint = Path(self.checkpoint)


def sam_config(settings: RunSettings) -> SamConfig:
    """The SAM settings of one scene's evaluation, from its resolved settings (docs/method.md#sam)."""
    return SamConfig(
        checkpoint=Path(settings.sam_checkpoint) if settings.sam_checkpoint else None,
        model_type=settings.sam_model_type,
        rounds=settings.sam_rounds,
        points_per_round=settings.sam_points_per_round,
    )


def import_segment_anything():
    """The ``segment_anything`` module, or a one-line :class:`UserInputError` with the install hint."""
    try:
        import segment_anything  # noqa: PLC0415
    except ImportError as e:
        raise UserInputError(f"SAM refinement needs the segment-anything package: {INSTALL_HINT}") from e
    return segment_anything


def load_sam(config: SamConfig) -> "Sam":
    """Build ``config.model_type`` and load ``config.checkpoint`` into it (on CPU; the caller moves it)."""
    sa = import_segment_anything()
    build = sa.sam_model_registry[config.model_type]
    if config.random_weights:
        CONSOLE.print(f"[yellow]SAM {config.model_type} with random weights: its masks are meaningless[/yellow]")
        model = build(checkpoint=None)
    else:
        path = config.checkpoint
        if path is None:
            raise UserInputError(
                f"SAM needs a checkpoint: pass --sam-checkpoint PATH (e.g. {CHECKPOINT_NAMES[config.model_type]})"
            )
        if not path.is_file():
            raise UserInputError(
                f"SAM checkpoint not found: {path} (the {config.model_type} weights, "
                f"{CHECKPOINT_NAMES[config.model_type]}, from the segment-anything model list)"
            )
        # Built without weights, then loaded here: on CPU (the official files load on CPU-only hosts) and as data
        # only (a state dict needs no pickled code; a file with pickled objects is refused, never unpickled).
        model = build(checkpoint=None)
        try:
            state = load_torch_file(path, "SAM checkpoint",
                                    f"pass a state dict of tensors, such as {CHECKPOINT_NAMES[config.model_type]}")
            if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
                state = state["model"]
            model.load_state_dict(state)
        except UserInputError:
            raise
        except Exception as e:  # noqa: BLE001 - any failure here means a wrong or corrupt file
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise UserInputError(
                f"SAM checkpoint {path} does not load as a {config.model_type} model ({first[:200]})"
            ) from e
    return model.eval()


def _default_device(device: Optional[str]) -> torch.device:
    if device is not None:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _to_uint8(images: Tensor) -> np.ndarray:
    if images.dtype == torch.uint8:
        out = images
    elif images.is_floating_point():
        out = (images.float() * 255.0).round().clamp(0, 255).to(torch.uint8)
    else:
        raise ValueError(f"images must be uint8 or float in 0..1, got {images.dtype}")
    return out.cpu().numpy()


def sample_points(
    mask: Bool[Tensor, "h w"], points_per_round: int, rounds: int, generator: torch.Generator
) -> Float[Tensor, "rounds n 2"]:
    """``rounds`` sets of ``min(points_per_round, mask.sum())`` distinct mask pixels, as SAM point prompts.

    A pixel (i, j) is the point (x, y) = (j, i): SAM's prompt encoder adds 0.5 to reach its centre
    (see the module docstring), so nothing is added here.

    Returns:
        [rounds, n, 2] float32 (x, y) on CPU, integer-valued (n = 0 for an empty mask).
    """
    ij = torch.nonzero(mask.cpu(), as_tuple=False)  # [P, 2] (row, col), row-major order
    n = min(int(points_per_round), ij.shape[0])
    if n == 0:
        return torch.zeros((rounds, 0, 2), dtype=torch.float32)
    picks = torch.stack([torch.randperm(ij.shape[0], generator=generator)[:n] for _ in range(rounds)])
    chosen = ij[picks]  # [R, n, 2]
    return torch.stack([chosen[..., 1], chosen[..., 0]], dim=-1).to(torch.float32)


class SamRefiner:
    """SAM loaded once; :meth:`refine` turns projected 3D masks of reference views into SAM masks.

    Args:
        config: the settings.
        model: an already built ``segment_anything`` ``Sam`` to use instead of loading ``config.checkpoint``
            (tests build a tiny one).
    """

    def __init__(self, config: Optional[SamConfig] = None, model: Optional["Sam"] = None) -> None:
        self.config = config if config is not None else SamConfig()
        sa = import_segment_anything()
        self.device = _default_device(self.config.device)
        self.model = (model if model is not None else load_sam(self.config)).eval().to(self.device)
        self.predictor = sa.SamPredictor(self.model)

    # -- image embeddings ------------------------------------------------------------------------------------

    def _embed(self, images: np.ndarray) -> Tuple[Tensor, Tuple[int, int]]:
        """Embeddings of uint8 [B, H, W, 3] RGB images (one size), resized as ``SamPredictor.set_image`` does."""
        transform = self.predictor.transform
        if self.model.image_format != "RGB":
            images = images[..., ::-1]
        x = np.stack([transform.apply_image(np.ascontiguousarray(im)) for im in images])  # [B, h, w, 3]
        t = torch.as_tensor(x, device=self.device).permute(0, 3, 1, 2).contiguous()
        input_size = (int(t.shape[-2]), int(t.shape[-1]))
        with torch.inference_mode():
            feats = self.model.image_encoder(self.model.preprocess(t))
        return feats, input_size

    def _set_embedding(self, features: Tensor, original_size: Tuple[int, int], input_size: Tuple[int, int]) -> None:
        """Leave the predictor in the state ``SamPredictor.set_torch_image`` would."""
        p = self.predictor
        p.reset_image()
        p.original_size = original_size
        p.input_size = input_size
        p.features = features
        p.is_image_set = True

    # -- prediction ------------------------------------------------------------------------------------------

    def _predict_view(self, points: Tensor) -> Tuple[Tensor, Tensor]:
        """Best mask [H, W] bool and its score over the rounds of one view (embedding already set)."""
        p = self.predictor
        coords = p.transform.apply_coords_torch(points.to(self.device), p.original_size)
        labels = torch.ones(coords.shape[:2], dtype=torch.int, device=self.device)
        masks, scores, _ = p.predict_torch(coords, labels, multimask_output=self.config.multimask_output)
        # masks [R, C, H, W] bool, scores [R, C]; the first maximum in round-major order.
        flat = scores.reshape(-1)
        best = int(torch.argmax(flat))
        return masks.reshape(-1, *masks.shape[-2:])[best], flat[best]

    def refine(
        self,
        images: Union[Shaped[Tensor, "v h w 3"], np.ndarray],
        point_masks: Bool[Tensor, "v h w"],
    ) -> Tuple[Bool[Tensor, "v h w"], Float[Tensor, " v"]]:
        """SAM masks of the reference views.

        Args:
            images: the reference views' images, uint8 or float in 0..1, RGB channels-last.
            point_masks: each view's projected 3D mask (the pixels the prompts are sampled from).

        Returns:
            masks [V, H, W] bool and scores [V] float32 (SAM's predicted IoU of the kept mask; 0.0 for a view
            with an empty point mask, whose mask is empty), on ``point_masks``' device.
        """
        if isinstance(images, np.ndarray):
            images = torch.from_numpy(images)
        point_masks = torch.as_tensor(point_masks)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images must be [V, H, W, 3], got {tuple(images.shape)}")
        if point_masks.dtype != torch.bool or tuple(point_masks.shape) != tuple(images.shape[:3]):
            raise ValueError(
                f"point_masks must be bool [V, H, W] = {tuple(images.shape[:3])}, got "
                f"{point_masks.dtype} {tuple(point_masks.shape)}"
            )
        V, H, W = point_masks.shape
        out_dev = point_masks.device
        out_masks = torch.zeros((V, H, W), dtype=torch.bool, device=out_dev)
        out_scores = torch.zeros(V, dtype=torch.float32, device=out_dev)
        cfg = self.config

        gen = torch.Generator().manual_seed(int(cfg.seed))
        points: List[Optional[Tensor]] = []
        for v in range(V):
            pts = sample_points(point_masks[v], cfg.points_per_round, cfg.rounds, gen)
            points.append(pts if pts.shape[1] > 0 else None)
        todo = [v for v in range(V) if points[v] is not None]
        if not todo:
            return out_masks, out_scores

        try:
            for c0 in range(0, len(todo), cfg.encoder_batch):
                chunk = todo[c0 : c0 + cfg.encoder_batch]
                feats, input_size = self._embed(_to_uint8(images[chunk]))
                for i, v in enumerate(chunk):
                    self._set_embedding(feats[i : i + 1], (H, W), input_size)
                    mask, score = self._predict_view(points[v])  # type: ignore[arg-type]
                    out_masks[v] = mask.to(out_dev)
                    out_scores[v] = score.float().to(out_dev)
                del feats
        finally:
            self.predictor.reset_image()
        return out_masks, out_scores


__all__ = ["SamConfig", "SamRefiner", "load_sam", "sample_points", "import_segment_anything", "INSTALL_HINT"]
