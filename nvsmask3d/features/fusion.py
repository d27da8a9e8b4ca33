"""Per-proposal fusion of view features: Weighted Feature Balancing (paper, "Weighted Feature Balancing") and the
plain average (the ablation / OpenMask3D's multi-view averaging).

WFB, the paper's equation, on features (not on per-view class similarities)::

    F = Normalize( Σ_{i ≤ k} f_i  +  (α / N_interp) · Σ_{j ≤ λ} f̂_j )

with f_i the CLIP features of the reference (top-k dataset) views and f̂_j those of the interpolated (rendered)
views of the proposal, λ = N_interp·(k − 1) when every view survives.

Decisions:
    * Membership comes only from the flags carried with each image (``is_interpolated``, ``instance``), never
      from positions in a list; the sums run over whatever views survived (dropped views simply are absent).
    * One view, several images (OpenMask3D's multi-level crops): when ``view`` ids are given, the images sharing
      (instance, is_interpolated, view) are one view: their unit features are averaged and re-normalised into that
      view's unit feature f_i, which then enters the equation once. So k and λ count poses as in the paper, and
      the reference / interpolated balance does not change with the number of crop levels (reference views may
      have 3 levels while segmented-Gaussian interpolated views have one). Without ``view`` every image is a view.
      :func:`fuse_prompt_features` passes ``PromptBatch.camera`` as the view id. This grouping is WFB's; the plain
      average is OpenMask3D's mean over every image (each of the k × 3 crops once), so it does not group.
    * The authors' SAM path (``reference`` from :func:`last_k_reference`): their code sums per-crop similarities
      with the weight 1 on the last k rows and 1 / N_interp on all others, so of the 3k reference crops only the
      last k weigh as reference views. Given ``reference``, every image is a term of its own with weight 1 where
      ``reference`` holds and α / N_interp elsewhere.
    * ``n_interp = 0`` (or ``alpha = 0``): the interpolated term is absent (weight 0); interpolated views are still
      counted in ``num_interpolated``.
    * A proposal whose weighted sum is empty (no view with non-zero weight) or zero gets a row of NaN and
      ``has_features = False``: never zeros passed on as if they were a feature. Labelling drops those rows.
    * Vectorised: weights per image, ``index_add_`` per view then per proposal; features are accumulated in
      float32 (float64 inputs stay float64).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional, Tuple

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor

FusionMethod = Literal["wfb", "average"]


@dataclass
class FusedFeatures:
    """Fused per-proposal features and how many views made them."""

    features: Float[Tensor, "m d"]
    """L2-normalised feature per proposal; NaN rows where ``has_features`` is False."""
    has_features: Bool[Tensor, " m"]
    """True where the proposal got a feature."""
    num_reference: Int[Tensor, " m"]
    """Reference (dataset) views per proposal (a multi-level view counts once when view ids are given)."""
    num_interpolated: Int[Tensor, " m"]
    """Interpolated (rendered) views per proposal (same counting)."""

    @property
    def num_instances(self) -> int:
        return int(self.features.shape[0])

    @property
    def num_without_features(self) -> int:
        """Proposals with no usable view."""
        return int((~self.has_features).sum())


def _check(features: Tensor, is_interpolated: Tensor, instance: Tensor, num_instances: int, view: Optional[Tensor]):
    if features.ndim != 2:
        raise ValueError(f"features must be [P, D], got {tuple(features.shape)}")
    p = features.shape[0]
    if is_interpolated.shape != (p,) or instance.shape != (p,):
        raise ValueError(
            f"is_interpolated {tuple(is_interpolated.shape)} and instance {tuple(instance.shape)} must be [{p}]"
        )
    if view is not None and view.shape != (p,):
        raise ValueError(f"view must be [{p}], got {tuple(view.shape)}")
    if num_instances < 0:
        raise ValueError(f"num_instances must be >= 0, got {num_instances}")
    if p and (int(instance.min()) < 0 or int(instance.max()) >= num_instances):
        raise ValueError(f"instance ids must lie in [0, {num_instances}), got [{int(instance.min())}, {int(instance.max())}]")


def _views(
    features: Tensor, is_interpolated: Tensor, instance: Tensor, view: Optional[Tensor]
) -> Tuple[Tensor, Tensor, Tensor]:
    """Collapse images into views: (view features [V, D] unit, view is_interpolated [V], view instance [V])."""
    if view is None:
        return features, is_interpolated, instance
    view = view.to(features.device, torch.long)
    vmin = view.min() if view.numel() else torch.zeros((), dtype=torch.long, device=features.device)
    v = view - vmin
    span = int(v.max()) + 1 if v.numel() else 1
    key = (instance * 2 + is_interpolated.long()) * span + v
    uniq, inverse = torch.unique(key, return_inverse=True)
    sums = torch.zeros(uniq.shape[0], features.shape[1], dtype=features.dtype, device=features.device)
    sums.index_add_(0, inverse, features)
    view_features = F.normalize(sums, dim=-1)
    pair = torch.div(uniq, span, rounding_mode="floor")
    return view_features, (pair % 2).bool(), torch.div(pair, 2, rounding_mode="floor")


def _counts(is_interpolated: Tensor, instance: Tensor, num_instances: int) -> Tuple[Tensor, Tensor]:
    """(reference, interpolated) views per proposal, [M] each."""
    device = instance.device
    num_interp = torch.zeros(num_instances, dtype=torch.long, device=device).index_add_(0, instance, is_interpolated.long())
    num_total = torch.zeros(num_instances, dtype=torch.long, device=device).index_add_(
        0, instance, torch.ones_like(instance))
    return num_total - num_interp, num_interp


def _fuse(
    features: Tensor,
    is_interpolated: Tensor,
    instance: Tensor,
    num_instances: int,
    ref_weight: float,
    interp_weight: float,
    view: Optional[Tensor],
    per_image: bool = False,
    reference: Optional[Tensor] = None,
) -> FusedFeatures:
    """The weighted sum of the (view or image) features per proposal, normalised.

    ``per_image``: every image is a term of its own (the view ids only count views). ``reference``: [P] bool, the
    images weighed ``ref_weight`` (the others ``interp_weight``), each a term of its own; None: the reference
    views (not ``is_interpolated``)."""
    _check(features, is_interpolated, instance, num_instances, view)
    if reference is not None and reference.shape != is_interpolated.shape:
        raise ValueError(f"reference must be [{is_interpolated.shape[0]}], got {tuple(reference.shape)}")
    device = features.device
    dtype = features.dtype if features.dtype in (torch.float32, torch.float64) else torch.float32
    feats = features.to(dtype)
    interp = is_interpolated.to(device, torch.bool)
    inst = instance.to(device, torch.long)
    grouped = _views(feats, interp, inst, view)
    num_ref, num_interp = _counts(grouped[1], grouped[2], num_instances)
    if reference is not None:
        weighed_ref = reference.to(device, torch.bool)
    elif per_image:
        weighed_ref = ~interp
    else:
        feats, interp, inst = grouped
        weighed_ref = ~interp
    w = torch.where(
        weighed_ref, torch.tensor(ref_weight, dtype=dtype, device=device),
        torch.tensor(interp_weight, dtype=dtype, device=device),
    )
    sums = torch.zeros(num_instances, feats.shape[1], dtype=dtype, device=device)
    sums.index_add_(0, inst, feats * w[:, None])
    weight = torch.zeros(num_instances, dtype=dtype, device=device).index_add_(0, inst, w)
    norm = sums.norm(dim=-1)
    has = (weight > 0) & (norm > 0) & torch.isfinite(norm)
    out = sums / norm.clamp_min(torch.finfo(dtype).tiny)[:, None]
    out[~has] = float("nan")
    return FusedFeatures(features=out, has_features=has, num_reference=num_ref, num_interpolated=num_interp)


def last_k_reference(
    is_interpolated: Bool[Tensor, " p"], instance: Int[Tensor, " p"], k: int
) -> Bool[Tensor, " p"]:
    """The reference images that the authors' code weighs as reference views: of each proposal's reference images
    (in batch order: views in frame order, then crop level), only the last ``k``.

    Returns:
        [P] bool, True at those images (never at an interpolated one).
    """
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    p = is_interpolated.shape[0]
    ref = ~is_interpolated.to(torch.bool)
    inst = instance.to(torch.long)
    out = torch.zeros(p, dtype=torch.bool, device=inst.device)
    if p == 0 or not bool(ref.any()):
        return out
    rows = torch.nonzero(ref).flatten()  # batch order
    owner = inst[rows]
    order = torch.argsort(owner, stable=True)  # grouped by proposal, batch order inside
    sorted_owner = owner[order]
    total = torch.bincount(sorted_owner)
    first = torch.cumsum(total, 0) - total
    rank = torch.arange(rows.numel(), device=inst.device) - first[sorted_owner]  # 0 = first reference image
    from_end = total[sorted_owner] - rank  # 1 = last reference image
    out[rows[order[from_end <= k]]] = True
    return out


def wfb(
    features: Float[Tensor, "p d"],
    is_interpolated: Bool[Tensor, " p"],
    instance: Int[Tensor, " p"],
    num_instances: int,
    alpha: float = 0.5,
    n_interp: int = 1,
    view: Optional[Int[Tensor, " p"]] = None,
    reference: Optional[Bool[Tensor, " p"]] = None,
) -> FusedFeatures:
    """Weighted Feature Balancing: F = normalise(Σ_ref f + (α / N_interp)·Σ_interp f̂) per proposal.

    Args:
        features: [P, D] unit features, one per image.
        is_interpolated: [P] True for rendered (interpolated) views.
        instance: [P] proposal index of every image, in [0, num_instances).
        num_instances: M, the number of proposals (rows of the output).
        alpha: α, the paper's weight of the interpolated views (paper: α ∈ (0, 1], best 0.5); α ≥ 0 accepted.
        n_interp: N_interp, interpolated poses per pair of consecutive reference poses; 0: no interpolated term.
        view: optional [P] view id; images with equal (instance, is_interpolated, view) are the levels of one view,
            averaged into one unit feature first (see the module's decisions).
        reference: optional [P] bool, the images weighed 1 (the rest α / N_interp), every image a term of its own
            (the authors' SAM path: :func:`last_k_reference`); None: the reference views.

    Returns:
        :class:`FusedFeatures` with M rows.
    """
    if alpha < 0:
        raise ValueError(f"alpha must be >= 0, got {alpha}")
    if n_interp < 0:
        raise ValueError(f"n_interp must be >= 0, got {n_interp}")
    interp_weight = 0.0 if n_interp == 0 else float(alpha) / float(n_interp)
    return _fuse(features, is_interpolated, instance, num_instances, 1.0, interp_weight, view, reference=reference)


def average(
    features: Float[Tensor, "p d"],
    is_interpolated: Bool[Tensor, " p"],
    instance: Int[Tensor, " p"],
    num_instances: int,
    view: Optional[Int[Tensor, " p"]] = None,
) -> FusedFeatures:
    """Plain average (the ablation, OpenMask3D's fusion): F = normalise(mean of all image features), every image
    weighted equally, reference or interpolated, so the k × 3 multi-level crops of OpenMask3D each count once
    (its ``mean`` over the crops of the top-k views). ``view`` only counts the views (``num_reference`` /
    ``num_interpolated``); it does not group the levels."""
    return _fuse(features, is_interpolated, instance, num_instances, 1.0, 1.0, view, per_image=True)


def fuse(
    features: Float[Tensor, "p d"],
    is_interpolated: Bool[Tensor, " p"],
    instance: Int[Tensor, " p"],
    num_instances: int,
    method: FusionMethod = "wfb",
    alpha: float = 0.5,
    n_interp: int = 1,
    view: Optional[Int[Tensor, " p"]] = None,
    reference: Optional[Bool[Tensor, " p"]] = None,
) -> FusedFeatures:
    """:func:`wfb` or :func:`average` by name (``reference``: WFB's, ignored by the average)."""
    if method == "wfb":
        return wfb(features, is_interpolated, instance, num_instances, alpha=alpha, n_interp=n_interp, view=view,
                   reference=reference)
    if method == "average":
        return average(features, is_interpolated, instance, num_instances, view=view)
    raise ValueError(f"fusion method must be 'wfb' or 'average', got {method!r}")


def fuse_prompt_features(
    features: Float[Tensor, "p d"],
    batch,
    num_instances: int,
    method: FusionMethod = "wfb",
    alpha: float = 0.5,
    n_interp: int = 1,
) -> FusedFeatures:
    """Fuse the features of a :class:`~nvsmask3d.nvs.prompts.PromptBatch` (one feature per ``batch.images`` row):
    membership from ``batch.is_interpolated`` / ``batch.instance``, multi-level crops of one camera grouped into one
    view with ``batch.camera`` as the view id (camera indices must be those of one camera list per flag, as one
    ``build_prompts`` call gives)."""
    device = features.device
    return fuse(
        features,
        batch.is_interpolated.to(device),
        batch.instance.to(device),
        num_instances,
        method=method,
        alpha=alpha,
        n_interp=n_interp,
        view=batch.camera.to(device),
    )
