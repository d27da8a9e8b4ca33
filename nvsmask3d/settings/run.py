"""One evaluation's settings, every value concrete: :class:`RunSettings` and :func:`resolve_run_settings`.

The command's options (:class:`~nvsmask3d.settings.eval_options.EvalConfig`) leave some values to the protocol
(``None``: "the protocol's", :mod:`nvsmask3d.settings.protocols`) and the protocol leaves some to the scene's
dataset (e.g. the paper's top-k 15 and δ 0.4 m on Replica, 5 and 0.05 m on ScanNet++). Everything that labels a
scene reads a :class:`RunSettings` instead, so what ran is what is recorded: ``results.json``, the benchmark's
summary and the caches take :meth:`RunSettings.record`, which says for each of those values whether it came from
an option, the protocol or the dataset profile.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Literal, Mapping, Optional, Tuple

from nvsmask3d.settings.confidence import UNSCORED_CONFIDENCE
from nvsmask3d.settings.headline import DEFAULT_HEADLINE, Headline
from nvsmask3d.settings.proposal_filter import ProposalFilterConfig
from nvsmask3d.settings.protocols import with_protocol

Source = Literal["option", "protocol", "dataset", "scene", "no-ap"]
"""Where a resolved value came from: the command's option, the protocol, the scene's dataset profile, the scene
itself (a length in metres of the protocol or the dataset, scaled to a scene whose unit is not metres), or (for
``confidence`` alone) the rule for scenes no AP is computed for: their scores are CLIP's class probability
(:data:`~nvsmask3d.settings.confidence.UNSCORED_CONFIDENCE`) unless ``--confidence`` is given."""

SCENE_SCALED_FIELDS: Tuple[str, ...] = ("depth_threshold", "proposal_dbscan_eps")
"""Lengths the protocol or the dataset gives in metres; for a scene whose unit is not metres (``unit_scale``) they
are multiplied by its units per metre (source 'scene'). A value given as an option is used as is."""

DATASET_FIELDS: Mapping[str, str] = {"top_k": "top_k", "depth_threshold": "depth_tolerance"}
"""Options that default to the scene's dataset (``None`` in the options) → the ``DatasetDefaults`` field that
supplies them."""


@dataclass(frozen=True)
class RunSettings:
    """Every setting one scene's evaluation ran with, resolved (no ``None`` for "the dataset's default")."""

    dataset: str
    """The scene's dataset profile."""
    protocol: str
    """The named protocol whose values fill the options not given (docs/protocols.md)."""
    prompt: str
    """Prompt of the interpolated views."""
    n_interp: int
    """Novel views between consecutive top-k views."""
    top_k: int
    """Reference views per proposal."""
    depth_threshold: float
    """Visibility depth tolerance δ, in the scene's units (metres for every packaged dataset; for a capture whose
    unit is not metres, the protocol's or dataset's metres × ``unit_scale``, source 'scene')."""
    depth_source: Literal["sensor", "rendered"]
    """Depth the visibility test reads: the dataset's maps, or rendered from the Gaussians."""
    alpha: float
    """WFB weight of the interpolated views."""
    fusion: str
    """'wfb' or 'average'."""
    proposals: str
    """'file' (the proposals file) or 'gt' (the ground-truth instances)."""
    proposal_score_min: Optional[float]
    """Proposals scored below this are dropped (None: off)."""
    proposal_min_points: int
    """Proposals with fewer points are dropped (0: off)."""
    proposal_nms_iou: Optional[float]
    """Mask NMS of the proposals at this IoU (None: off)."""
    proposal_max_count: Optional[int]
    """At most this many proposals, by score, after the other filters (None: no limit)."""
    proposal_dbscan_eps: Optional[float]
    """DBSCAN split of each proposal at this radius, before the other filters (None: off)."""
    multi_level: bool
    """3-level crops for the crop prompts (always with SAM)."""
    sam: bool
    """SAM refinement of the reference views."""
    sam_checkpoint: Optional[str]
    """SAM weights file (None without SAM)."""
    sam_model_type: str
    """SAM architecture."""
    sam_rounds: int
    """SAM rounds per reference view."""
    sam_points_per_round: int
    """SAM points per round."""
    template: Optional[str]
    """Text template of the class names (None: the bare names)."""
    query_names: str
    """'evaluated' (the classes AP scores are queried) or 'all' (every name of the class list)."""
    confidence: str
    """How each prediction's confidence is computed: the option, else the protocol's (the paper: 'one') where AP is
    computed, 'softmax' where it is not (source 'no-ap')."""
    drop_occluded_views: bool
    """Interpolated views cut by the occlusion test and dropped when too small."""
    min_mask_pixels: int
    """Fewest object pixels that keep a view."""
    view_score: str
    """'points' (visible points per camera, the paper) or 'pixels' (distinct pixels they hit, OpenMask3D)."""
    clip_input: str
    """'stretch' (crop stretched to CLIP's square) or 'center-crop' (its centred square, CLIP's preprocess)."""
    unseen: str
    """'drop' (proposals with no usable view are dropped) or 'class0' (given the list's first class)."""
    sam_reference_crops: str
    """With SAM: 'all' reference crops weigh as reference views, or only the 'last-k' (the authors' code)."""
    class_list: str
    """The dataset's class list the labels are scored against (or 'vocabulary')."""
    vocabulary: Optional[Tuple[str, ...]]
    """The user's class names, when labelling with a vocabulary (None: the dataset's class list)."""
    headline: Headline
    """Which AP leads the scene's reports: 'scene-mean' or 'pooled' (:mod:`nvsmask3d.settings.headline`)."""
    batched: bool
    """The batched prompt path (same prompts as the one-by-one path)."""
    use_cache: bool
    """Cached prompt features reused."""
    hash_inputs: bool
    """Input files keyed by content instead of size and time."""
    unit_scale: float = 1.0
    """Scene units per metre the metre lengths were scaled by (δ, the DBSCAN radius and the occlusion test's
    absolute tolerance): 1.0 for a scene in metres, else derived from the scene's points and cameras
    (:mod:`nvsmask3d.data.scene_scale`; the scaled values have source 'scene')."""
    sources: Mapping[str, Source] = field(default_factory=dict)
    """For each value an option may leave unset (the protocol's fields, ``depth_source``, ``class_list``,
    ``headline``): 'option', 'protocol', 'dataset', 'scene' or, for ``confidence``, 'no-ap'."""

    @property
    def proposal_filter(self) -> ProposalFilterConfig:
        """The proposal filters these settings ask for."""
        return ProposalFilterConfig(self.proposal_score_min, self.proposal_min_points, self.proposal_nms_iou,
                                    self.proposal_max_count, self.proposal_dbscan_eps)

    def record(self) -> Dict[str, Any]:
        """The JSON record of what ran (``results.json``'s ``config.settings``)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "sources"}
        out["vocabulary"] = list(self.vocabulary) if self.vocabulary is not None else None
        out["sources"] = dict(self.sources)
        return out


def resolve_run_settings(options: Any, defaults: Any, dataset: str, has_sensor_depth: bool,
                         vocabulary: Optional[Tuple[str, ...]] = None, scored: bool = True,
                         unit_scale: Optional[float] = None) -> RunSettings:
    """The :class:`RunSettings` of one scene: ``options`` (an ``EvalConfig``, already validated) with every
    ``None`` replaced by its protocol's value, and those the protocol leaves to the dataset by the scene's
    ``defaults`` (its ``DatasetDefaults``).

    Args:
        options: the command's evaluation options.
        defaults: the scene's dataset defaults (top-k, depth tolerance, class list).
        dataset: the scene's dataset profile name.
        has_sensor_depth: whether the scene lists depth maps (else depth is rendered).
        vocabulary: the parsed vocabulary names, when ``options.vocabulary`` is given.
        scored: whether AP is computed for the scene (it has ground truth that can score every class it is
            labelled with). Unscored, the confidence the options leave to the protocol is 'softmax' (source
            'no-ap'): with no AP to compare with the paper's, a score says how sure CLIP is, not 1.0 for all.
        unit_scale: the scene's units per metre when its unit is not metres (``SceneMetadata.unit_scale``); the
            lengths of :data:`SCENE_SCALED_FIELDS` not given as options are scaled by it. None: metres.
    """
    options, protocol_sources = with_protocol(options)
    sources: Dict[str, Source] = dict(protocol_sources)  # type: ignore[arg-type]
    resolved: Dict[str, Any] = {}
    for name, default_field in DATASET_FIELDS.items():
        value = getattr(options, name)
        resolved[name] = getattr(defaults, default_field) if value is None else value
    depth_source = options.depth_source
    sources["depth_source"] = "dataset" if depth_source is None else "option"
    if depth_source is None:
        depth_source = "sensor" if has_sensor_depth else "rendered"
    sources["class_list"] = "dataset" if options.vocabulary is None else "option"
    headline = getattr(options, "headline", None)
    sources["headline"] = "dataset" if headline is None else "option"
    if headline is None:  # defaults no profile filled in (a hand-made DatasetDefaults): the scene mean
        headline = getattr(defaults, "headline", None) or DEFAULT_HEADLINE
    dbscan_eps = float(options.proposal_dbscan_eps) if options.proposal_dbscan_eps else None  # 0: off
    resolved["proposal_dbscan_eps"] = dbscan_eps
    if unit_scale is not None:
        for name in SCENE_SCALED_FIELDS:
            if sources.get(name) != "option" and resolved[name] is not None:
                resolved[name] = float(resolved[name]) * float(unit_scale)
                sources[name] = "scene"
    sam_checkpoint = options.sam_checkpoint if options.sam else None
    confidence = options.confidence
    if not scored and sources.get("confidence") != "option":
        confidence, sources["confidence"] = UNSCORED_CONFIDENCE, "no-ap"
    return RunSettings(
        dataset=dataset,
        protocol=options.protocol,
        prompt=options.prompt,
        n_interp=int(options.n_interp),
        top_k=int(resolved["top_k"]),
        depth_threshold=float(resolved["depth_threshold"]),
        depth_source=depth_source,
        alpha=float(options.alpha),
        fusion=options.fusion,
        proposals=options.proposals,
        proposal_score_min=None if options.proposal_score_min is None else float(options.proposal_score_min),
        proposal_min_points=int(options.proposal_min_points),
        proposal_nms_iou=None if options.proposal_nms_iou is None else float(options.proposal_nms_iou),
        proposal_max_count=None if options.proposal_max_count is None else int(options.proposal_max_count),
        proposal_dbscan_eps=resolved["proposal_dbscan_eps"],
        multi_level=bool(options.multi_level or options.sam),
        sam=bool(options.sam),
        sam_checkpoint=str(Path(sam_checkpoint)) if sam_checkpoint else None,
        sam_model_type=options.sam_model_type,
        sam_rounds=int(options.sam_rounds),
        sam_points_per_round=int(options.sam_points_per_round),
        template=options.template,
        query_names=options.query_names,
        confidence=confidence,
        drop_occluded_views=bool(options.drop_occluded_views),
        min_mask_pixels=int(options.min_mask_pixels),
        view_score=options.view_score,
        clip_input=options.clip_input,
        unseen=options.unseen,
        sam_reference_crops=options.sam_reference_crops,
        class_list="vocabulary" if options.vocabulary is not None else defaults.class_list,
        vocabulary=tuple(vocabulary) if vocabulary is not None else None,
        headline=headline,
        batched=bool(options.batched),
        use_cache=bool(options.use_cache),
        hash_inputs=bool(options.hash_inputs),
        unit_scale=1.0 if unit_scale is None else float(unit_scale),
        sources=sources,
    )
