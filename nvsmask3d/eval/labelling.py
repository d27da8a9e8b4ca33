"""The labelling of trained scenes: views → prompts → CLIP features → fusion → labels → AP
(docs/method.md#prompts, #clip, #fusion, #labels, #evaluation-protocol).

``evaluate_scene`` labels one scene's proposals; ``score_results`` scores several scenes together (pooled, as the
benchmark does, and per scene, as the paper reports). Per-scene prompt features are cached next to the checkpoint,
keyed by everything that produced them.

The evaluation is streamed: the prompts are built group by group (:func:`nvsmask3d.nvs.views.iter_view_prompts`) and
handed to CLIP as they come (:class:`PromptStream`), so only one group's prompts (and fewer than
:data:`STREAM_IMAGES` waiting ones) are held at a time, whatever the number of proposals. The features are those of
one call over all prompts, in the same order: the encoder is called on runs of a multiple of :data:`STREAM_IMAGES`
prompts, so its own chunks of ``batch_size`` prompts are those of that one call. On CUDA the encoder runs on a
stream of its own, so the CLIP of one group overlaps the building of the next.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

import torch
from rich.markup import escape
from torch import Tensor

from nvsmask3d.console import CONSOLE, print_warning
from nvsmask3d.data.benchmark_io import read_ground_truth, read_ignore
from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.ownership import PROMPTS, mark_folder
from nvsmask3d.data.proposal_features import write_scene_features
from nvsmask3d.data.proposals import Proposals
from nvsmask3d.eval import feature_cache
from nvsmask3d.eval.ap import ScenePredictions, evaluate_instances
from nvsmask3d.features.encoder import EncoderProtocol
from nvsmask3d.features.fusion import FusedFeatures, fuse, last_k_reference
from nvsmask3d.features.labels import classify, text_features_for_classes, unseen_as_class0
from nvsmask3d.nvs.contact_sheet import save_contact_sheets
from nvsmask3d.nvs.prompts import PromptBatch
from nvsmask3d.nvs.sam import SamRefiner, sam_config
from nvsmask3d.nvs.views import ViewsConfig, build_view_prompts, iter_view_prompts, select_views
from nvsmask3d.nvs.views import views_config as views_config_of
from nvsmask3d.scene import TrainedScene, load_scene_proposals, run_settings
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.headline import MIXED_NOTE, leading_headline
from nvsmask3d.settings.identity import clip_weights_identity, file_stamp
from nvsmask3d.settings.run import RunSettings


@dataclass
class SceneResult:
    """One scene's labelled proposals."""

    name: str
    dataset: str
    masks: Tensor
    """[M, N] bool proposals that got a label."""
    label_ids: Tensor
    """[M] label ids."""
    scores: Tensor
    """[M] confidences."""
    num_proposals: int
    """Proposals before dropping those without views."""
    dropped_no_view: int
    """Proposals no camera sees (dropped, never given a class; 0 with ``unseen`` 'class0')."""
    gt_ids: Optional[Tensor]
    """[N] ground truth (label_id * 1000 + instance) when the dataset has it."""
    ignore_path: Optional[str]
    """ScanNet++ vertices the evaluation ignores."""
    timings: Dict[str, float] = field(default_factory=dict)
    """Seconds per stage."""
    cached_features: bool = False
    """Whether the prompt features came from the cache."""
    proposal_ids: Optional[Tensor] = None
    """[M] the labelled proposals' columns in the proposals file (their ids across runs)."""
    proposal_rows: Optional[Tensor] = None
    """[M] the rows of the scene's proposals (``load_scene_proposals``) that ``masks`` are (the label cache)."""
    settings: Optional[RunSettings] = None
    """What the scene was labelled with, every value resolved."""
    unseen_class0: int = 0
    """Proposals no camera sees that were given the list's first class (``unseen`` 'class0')."""
    fused: Optional[FusedFeatures] = None
    """[P, D] the fused CLIP feature of every proposal of the scene (the rows of ``load_scene_proposals``, labelled
    or not; NaN rows where ``has_features`` is False) and its view counts: what ``--export-features`` writes."""
    scene_proposal_ids: Optional[Tensor] = None
    """[P] every proposal's column in the proposals file (the rows of ``fused``)."""
    scene_proposal_points: Optional[Tensor] = None
    """[P] points of every proposal (the rows of ``fused``)."""

    @property
    def features(self) -> Optional[Tensor]:
        """[M, D] the fused feature of each labelled proposal (NaN rows for those given a class without a view,
        ``unseen`` 'class0'); None when the result carries no features."""
        return None if self.fused is None else self.fused.features[self.proposal_rows]

    @property
    def reference_views(self) -> Optional[Tensor]:
        """[M] the reference (dataset) views that fed each labelled proposal's feature."""
        return None if self.fused is None else self.fused.num_reference[self.proposal_rows]

    @property
    def interpolated_views(self) -> Optional[Tensor]:
        """[M] the interpolated (rendered) views that fed each labelled proposal's feature."""
        return None if self.fused is None else self.fused.num_interpolated[self.proposal_rows]

    @property
    def points(self) -> Tensor:
        """[M] points of each labelled proposal."""
        return self.masks.sum(dim=1)


def features_cache_key(trained: TrainedScene, settings: RunSettings, views_config: ViewsConfig,
                       clip_key: Dict[str, Any]) -> str:
    """A digest of everything that determines a scene's prompt features (see :mod:`nvsmask3d.eval.feature_cache`):
    its input files, its resolved settings (:class:`~nvsmask3d.settings.run.RunSettings`), views and encoder."""
    ckpt_dir = trained.checkpoint_dir
    ckpts = sorted(Path(ckpt_dir).glob("*.ckpt")) if ckpt_dir and Path(ckpt_dir).exists() else []
    meta = trained.metadata
    source = meta.proposals_path if settings.proposals == "file" else meta.gt_path
    inputs = feature_cache.scene_inputs_key(
        ckpts, trained.image_filenames, meta.points_path, source, trained.depth_source, meta.depth_filenames,
        hash_contents=settings.hash_inputs,
    )
    return feature_cache.digest({
        "inputs": inputs,
        "eval": feature_cache.config_key(settings, feature_cache.NOT_FEATURE_FIELDS),
        "views": feature_cache.views_key(views_config),
        "clip": clip_key,
    })


@dataclass
class SceneFeatures:
    """The fused CLIP feature of every proposal of a scene."""

    proposals: Proposals
    """The scene's proposals."""
    fused: FusedFeatures
    """[M, D] fused features, which proposals have any, view counts."""
    timings: Dict[str, float]
    """Seconds per stage."""
    cached: bool
    """Whether the prompt features came from the cache."""


def expected_entry(trained: TrainedScene, encoder: EncoderProtocol, proposals: Proposals,
                   views_config: ViewsConfig) -> feature_cache.ExpectedEntry:
    """What a feature-cache entry of this scene, encoder and views can hold (checked whenever one is read)."""
    k, n_interp = views_config.visibility.top_k, views_config.n_interp
    return feature_cache.ExpectedEntry(
        dim=int(encoder.embedding_dim), num_proposals=proposals.num_proposals,
        num_cameras=int(trained.scene.c2w.shape[0]),
        num_interpolated=proposals.num_proposals * n_interp * max(k - 1, 0))


STREAM_IMAGES = 1024
"""Prompts the streamed evaluation hands the encoder per call (a run of a multiple of it; the rest waits for the
next group): a multiple of every power-of-two CLIP batch size (``--clip.batch-size``, 128 by default), so the
encoder's chunks, and so its features to the bit, are those of one call over all the scene's prompts. With a batch
size that does not divide it the features may differ from one call's in their last bits."""


def _prompt_rows(batch: PromptBatch, start: int, stop: int) -> PromptBatch:
    """Prompts ``start:stop`` of ``batch`` (views of its tensors), nothing dropped."""
    none = batch.dropped_instance[:0]
    return PromptBatch(
        images=batch.images[start:stop], is_interpolated=batch.is_interpolated[start:stop],
        instance=batch.instance[start:stop], camera=batch.camera[start:stop], level=batch.level[start:stop],
        kind=batch.kind[start:stop], dropped_instance=none, dropped_camera=none,
        dropped_is_interpolated=batch.dropped_is_interpolated[:0],
    )


class PromptStream:
    """Prompt batches encoded as they come, in order: :meth:`add` each group's batch, :meth:`finish` for the features
    of all of them (what ``encoder.encode_prompts`` of their concatenation gives, see the module docstring).

    Args:
        encoder: the image encoder.
        granule: the encoder is called on runs of a multiple of this many prompts (:data:`STREAM_IMAGES`); fewer
            wait for the next batch. It bounds the prompts held besides the group being built.
        overlap: on CUDA, encode on a second stream (the caller's stream waits for it only in :meth:`finish`, and
            every prompt tensor is recorded on it, so its memory is not reused before CLIP has read it). Off, or on
            a CPU, the same calls run in order on the current stream.
    """

    def __init__(self, encoder: EncoderProtocol, granule: int = STREAM_IMAGES, overlap: bool = True) -> None:
        if granule < 1:
            raise ValueError(f"PromptStream granule must be >= 1, got {granule}")
        self.encoder, self.granule, self.overlap = encoder, int(granule), overlap
        self._pending: List[PromptBatch] = []
        self._num_pending = 0
        self._features: List[Tensor] = []
        self._members: List[Tuple[Tensor, Tensor, Tensor]] = []
        self._side = None
        self.seconds = 0.0
        """Seconds spent in the encoder's calls (and, in :meth:`finish`, waiting for its results)."""
        self.calls = 0
        """Calls of ``encoder.encode_prompts`` so far."""

    def add(self, batch: PromptBatch) -> None:
        """Queue one batch (its prompts follow those of the batches added before)."""
        self._members.append((batch.is_interpolated.cpu(), batch.instance.cpu(), batch.camera.cpu()))
        if len(batch) == 0:
            return
        self._pending.append(batch)
        self._num_pending += len(batch)
        if self._num_pending >= self.granule:
            whole = self._num_pending // self.granule * self.granule
            merged = self._pending[0] if len(self._pending) == 1 else PromptBatch.cat(self._pending)
            self._encode(_prompt_rows(merged, 0, whole))
            rest = self._num_pending - whole
            self._pending = [self._clone(_prompt_rows(merged, whole, self._num_pending))] if rest else []
            self._num_pending = rest

    @staticmethod
    def _clone(batch: PromptBatch) -> PromptBatch:
        return PromptBatch(**{n: getattr(batch, n).clone() for n in batch.__dataclass_fields__})

    def _encode(self, batch: PromptBatch) -> None:
        t = time.perf_counter()
        images = batch.images
        if self._side is None and self.overlap and images.is_cuda:
            self._side = torch.cuda.Stream(device=images.device)
        if self._side is not None:
            # The prompts were written on the caller's stream: CLIP's stream starts after them.
            self._side.wait_stream(torch.cuda.current_stream(images.device))
            with torch.cuda.stream(self._side):
                features = self.encoder.encode_prompts(batch)
            for name in batch.__dataclass_fields__:
                tensor = getattr(batch, name)
                if tensor.is_cuda:
                    tensor.record_stream(self._side)  # not reused by the next group before CLIP has read it
        else:
            features = self.encoder.encode_prompts(batch)
        self._features.append(features)
        self.calls += 1
        self.seconds += time.perf_counter() - t

    def finish(self) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        """(features [P, D] float32 on the CPU, is_interpolated [P], instance [P], camera [P]) of every prompt
        added, in order."""
        if self._pending:
            merged = self._pending[0] if len(self._pending) == 1 else PromptBatch.cat(self._pending)
            self._pending, self._num_pending = [], 0
            self._encode(merged)
        t = time.perf_counter()
        if self._side is not None:
            current = torch.cuda.current_stream(self._side.device)
            current.wait_stream(self._side)
            for f in self._features:
                if f.is_cuda:
                    f.record_stream(current)
        if self._features:
            feats = torch.cat([f.float().cpu() for f in self._features])
        else:
            feats = torch.zeros(0, int(self.encoder.embedding_dim))
        self._features = []
        self.seconds += time.perf_counter() - t
        long0, bool0 = torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.bool)
        members = self._members or [(bool0, long0, long0)]
        is_interp, instance, camera = (torch.cat([m[i] for m in members]) for i in range(3))
        return feats, is_interp, instance, camera


def encode_stream(encoder: EncoderProtocol, batches: Iterable[PromptBatch], granule: int = STREAM_IMAGES,
                  overlap: bool = True) -> Tuple[Tuple[Tensor, Tensor, Tensor, Tensor], float, float]:
    """Every batch of ``batches`` (an iterator building them, e.g. :func:`iter_view_prompts`) through a
    :class:`PromptStream`, each encoded (and freed) before the next is built. Returns the stream's
    :meth:`PromptStream.finish`, the seconds spent building the batches and the seconds spent in CLIP."""
    stream = PromptStream(encoder, granule, overlap)
    built = 0.0
    it = iter(batches)
    while True:
        t = time.perf_counter()
        batch = next(it, None)
        built += time.perf_counter() - t
        if batch is None:
            break
        stream.add(batch)
        del batch
    return stream.finish(), built, stream.seconds


def scene_features(
    trained: TrainedScene,
    encoder: EncoderProtocol,
    config: EvalConfig | RunSettings,
    refiner_override: Optional[SamRefiner] = None,
    on_prompts: Optional[Callable[[Proposals, PromptBatch], None]] = None,
    stream_images: Optional[int] = None,
) -> SceneFeatures:
    """Views → prompts → CLIP features (cached next to the checkpoint) → fused feature per proposal.

    ``config``: the command's options (resolved here for the scene) or the scene's resolved settings.
    ``refiner_override``: a SAM refiner to use instead of building one from ``config`` (tests, shared models).
    ``on_prompts``: called with the proposals and the prompt batch that is encoded. The cache holds features, not
    images, so with ``on_prompts`` the cache is not read: the prompts are recomputed (and the cache rewritten).
    The hook is given every prompt of the scene in one batch (a debug path: contact sheets), which is then encoded
    as the streamed evaluation encodes it; without it the prompts are streamed group by group to CLIP (see the
    module docstring), never all held at once.
    ``stream_images``: prompts handed to CLIP per call (None: :data:`STREAM_IMAGES`, the same features as one call).
    """
    timings: Dict[str, float] = {}
    t0 = time.perf_counter()
    config = config if isinstance(config, RunSettings) else run_settings(trained, config)
    proposals = load_scene_proposals(trained, config.proposals, filters=config.proposal_filter)
    views_config = views_config_of(config, int(encoder.image_size[0]))
    refiner = None
    if config.sam:
        refiner = refiner_override or SamRefiner(sam_config(config))
    masks = proposals.masks.to(trained.scene.points.device)
    sam_key = {"sam": config.sam, "checkpoint": file_stamp(config.sam_checkpoint),
               "override": type(refiner_override).__name__}
    key = features_cache_key(trained, config, views_config, {**encoder.cache_key(), **sam_key})
    cache_file = None if trained.cache_dir is None else Path(trained.cache_dir) / f"features_{key}.pt"
    cached = None
    if config.use_cache and on_prompts is None and cache_file is not None:
        cached = feature_cache.load_entry(cache_file, expected_entry(trained, encoder, proposals, views_config))
    timings["load"] = time.perf_counter() - t0
    if cached is not None:
        CONSOLE.print(f"{escape(trained.name)}: prompt features from the cache ({escape(cache_file.name)})", highlight=False)
        feats, is_interp, instance, camera = (
            cached["features"], cached["is_interpolated"], cached["instance"], cached["camera"]
        )
    else:
        t = time.perf_counter()
        views = select_views(trained.scene, proposals.index, views_config)  # the index lists as held
        timings["views"] = time.perf_counter() - t
        args = (trained.scene, masks, views, trained.render, trained.load_image, views_config)
        if on_prompts is not None:  # the hook sees every prompt in one batch
            t = time.perf_counter()
            batch = build_view_prompts(*args, refiner=refiner)
            timings["prompts"] = time.perf_counter() - t
            on_prompts(proposals, batch)
            batches: Iterable[PromptBatch] = [batch]
            del batch
        else:
            batches = iter_view_prompts(*args, refiner=refiner)
        (feats, is_interp, instance, camera), built, clip_seconds = encode_stream(
            encoder, batches, STREAM_IMAGES if stream_images is None else stream_images)
        del batches
        # Streamed, the two stages interleave: "prompts" is the time spent building them, "clip" the time in the
        # encoder's calls and waiting for its last features (on CUDA, its work overlaps the building).
        timings["prompts"] = timings.get("prompts", 0.0) + built
        timings["clip"] = clip_seconds
        if cache_file is not None:
            feature_cache.store_entry(cache_file, feats, is_interp, instance, camera)
    t = time.perf_counter()
    # Multi-level crops of one (proposal, reference-or-interpolated, camera) count as one view (WFB); the authors'
    # SAM path weighs only the last k reference crops as reference views.
    reference = last_k_reference(is_interp, instance, config.top_k) if config.sam_reference_crops == "last-k" else None
    fused = fuse(
        feats, is_interp, instance, proposals.num_proposals, method=config.fusion, alpha=config.alpha,
        n_interp=config.n_interp, view=camera, reference=reference,
    )
    timings["fusion"] = time.perf_counter() - t
    return SceneFeatures(proposals, fused, timings, cached is not None)


def prompt_sheet_writer(directory: Path, scene: str) -> Callable[[Proposals, PromptBatch], None]:
    """An ``on_prompts`` hook that writes one contact sheet per proposal of ``scene`` into ``directory/scene``
    (docs/method.md#prompts): exactly the prompt images that are then encoded, and the views that were dropped."""

    def write(proposals: Proposals, batch: PromptBatch) -> None:
        mark_folder(directory, PROMPTS, "nvsmask3d eval --save-prompts")  # ours from now on (data/ownership.py)
        titles = {m: f"{scene} proposal {int(proposals.source_index[m])}" for m in range(proposals.num_proposals)}
        paths = save_contact_sheets(Path(directory) / scene, batch.to("cpu"), titles=titles)
        CONSOLE.print(f"{escape(scene)}: {len(batch)} prompts ({batch.num_dropped} views dropped), "
                      f"{len(paths)} contact sheets in {escape(str(Path(directory) / scene))}")

    return write


def evaluate_scene(
    trained: TrainedScene,
    encoder: EncoderProtocol,
    config: EvalConfig,
    class_list: ClassList,
    save_prompts: Optional[Path] = None,
    on_prompts: Optional[Callable[[Proposals, PromptBatch], None]] = None,
) -> SceneResult:
    """Label every proposal of one trained scene (see the module docstring).

    ``save_prompts``: also write the contact sheets of the prompts this evaluation encodes into
    ``save_prompts/<scene>/`` (the prompts are then recomputed, never taken from the feature cache).
    ``on_prompts``: instead, a hook given the proposals and the prompt batch (as :func:`scene_features` takes it)."""
    if save_prompts is not None:
        on_prompts = prompt_sheet_writer(save_prompts, trained.name)
    settings = run_settings(trained, config)
    sf = scene_features(trained, encoder, settings, on_prompts=on_prompts)
    proposals, fused, timings = sf.proposals, sf.fused, sf.timings
    t = time.perf_counter()
    # 'all' queries every name of the label space (OpenMask3D), then drops what AP does not score (wall, floor)
    queried = class_list.names if settings.query_names == "all" else class_list.eval_names
    text = text_features_for_classes(encoder, list(queried), template=settings.template).cpu()
    class_ids = torch.as_tensor([class_list.name_to_id[n] for n in queried])
    labels, scores, _ = classify(fused.features, fused.has_features, text, class_ids, confidence=settings.confidence)
    timings["labels"] = time.perf_counter() - t
    M = proposals.num_proposals
    unseen = ~fused.has_features | (labels < 0)
    if settings.unseen == "class0":
        labels, scores = unseen_as_class0(labels, scores, unseen, class_ids, settings.confidence)
        keep = torch.ones_like(unseen)
    else:
        keep = ~unseen
    dropped = int((~keep).sum())
    given = int(unseen.sum()) - dropped
    if dropped:
        print_warning(f"{trained.name}: {dropped} of {M} proposals have no usable view; dropped (no label)")
    if given:
        print_warning(f"{trained.name}: {given} of {M} proposals have no usable view; given the first class "
                      f"({queried[0]}, --unseen class0)")
    if settings.query_names == "all":
        scored = torch.isin(labels, torch.as_tensor(class_list.eval_ids, dtype=labels.dtype))
        unscored = int((keep & ~scored).sum())
        if unscored:
            CONSOLE.print(f"{escape(trained.name)}: {unscored} proposals labelled with a class AP does not score "
                          "(--query-names all); dropped", highlight=False)
        keep = keep & scored
    gt_path = trained.metadata.gt_path
    gt = torch.from_numpy(read_ground_truth(gt_path, trained.scene.points.shape[0])) if gt_path else None
    ignore = trained.metadata.ignore_mask_path
    return SceneResult(
        name=trained.name,
        dataset=trained.dataset,
        masks=proposals.masks[keep].cpu(),
        label_ids=labels[keep],
        scores=scores[keep],
        num_proposals=M,
        dropped_no_view=dropped,
        gt_ids=gt,
        ignore_path=str(ignore) if ignore else None,
        timings=timings,
        cached_features=sf.cached,
        proposal_ids=proposals.source_index[keep].cpu(),
        proposal_rows=torch.nonzero(keep.cpu()).flatten(),
        settings=settings,
        unseen_class0=given,
        fused=FusedFeatures(fused.features.cpu(), fused.has_features.cpu(), fused.num_reference.cpu(),
                            fused.num_interpolated.cpu()),
        scene_proposal_ids=proposals.source_index.cpu(),
        scene_proposal_points=proposals.sizes.cpu(),
    )


def export_scene_features(folder: Path, result: SceneResult, clip: Any, encoder: EncoderProtocol) -> Tuple[Path, Path]:
    """Write ``result``'s fused features of every proposal into ``folder`` (``<scene>_features.npy`` and
    ``.json``, :mod:`nvsmask3d.data.proposal_features`), with the CLIP identity of ``clip`` (a ``ClipConfig``)
    and ``encoder``, and the scene's resolved settings. Returns (the ``.npy``, the JSON)."""
    if result.fused is None or result.scene_proposal_ids is None or result.scene_proposal_points is None:
        raise ValueError(f"{result.name}: the result carries no features (evaluate_scene makes them)")
    fused = result.fused
    return write_scene_features(
        folder, result.name, fused.features.float().numpy(), fused.has_features.numpy(),
        result.scene_proposal_ids.numpy(), result.scene_proposal_points.numpy(), fused.num_reference.numpy(),
        fused.num_interpolated.numpy(), int(result.masks.shape[1]),
        clip={"weights": clip_weights_identity(clip), "identity": encoder.cache_key()},
        settings=result.settings.record() if result.settings is not None else {},
    )


def score_results(results: List[SceneResult], class_list: ClassList,
                  headline: Optional[str] = None) -> Optional[Dict]:
    """AP / AP50 / AP25 pooled over the scenes and per scene (None when no scene has ground truth).

    The top level repeats ``headline``'s block; None: the scenes' own (``settings.headline``, their dataset's or
    ``--headline``), the scene mean when they disagree, with a ``headline_note`` saying so
    (:func:`nvsmask3d.settings.headline.leading_headline`)."""
    with_gt = [r for r in results if r.gt_ids is not None]
    if not with_gt:
        return None
    mixed = False
    if headline is None:
        headline, mixed = leading_headline(r.settings.headline for r in with_gt if r.settings is not None)
    gt = {r.name: r.gt_ids.numpy() for r in with_gt}
    preds = {
        r.name: ScenePredictions(r.masks.numpy(), r.label_ids.numpy(), r.scores.numpy().astype("float64"))
        for r in with_gt
    }
    ignore = {r.name: read_ignore(r.ignore_path, r.masks.shape[1]) for r in with_gt if r.ignore_path}
    scores = evaluate_instances(gt, preds, class_list, ignore=ignore or None, headline=headline)
    if mixed:
        scores["headline_note"] = MIXED_NOTE
    return scores
