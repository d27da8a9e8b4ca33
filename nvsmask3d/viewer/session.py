"""What the viewer panel shows, without any GUI: a trained pipeline's proposals, the evaluation's views of one
proposal, their prompt images, CLIP labels and free-text queries.

Everything heavy is built on first use and kept: the trained scene (sensor or rendered depth), the CLIP encoder and
the fused proposal features (through ``nvsmask3d.eval.labelling.scene_features``, so the evaluation's feature cache is
shared). Views come from ``select_views`` with ``views_config``, the code path of ``nvsmask3d eval``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
import torch
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.proposals import Proposals
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.data.vocabulary import parse_vocabulary
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.labelling import SceneFeatures, scene_features
from nvsmask3d.features.clip import build_encoder
from nvsmask3d.features.encoder import EncoderProtocol
from nvsmask3d.features.labels import DEFAULT_NEGATIVES, classify, query, text_features_for_classes
from nvsmask3d.nvs.views import ObjectViews, ViewsConfig, build_view_prompts, select_views, views_config
from nvsmask3d.scene import TrainedScene, scene_proposals, trained_scene_from_pipeline
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.run import RunSettings, resolve_run_settings
from nvsmask3d.viewer.frustums import FrustumSpec, FrustumStyle, median_position, proposal_frustums

#: Proposals whose prompt images are kept (each holds k + λ images of 336² pixels).
PROMPT_CACHE_SIZE = 4


@dataclass
class PanelConfig:
    """Settings of the nvsmask3d viewer panel."""

    features: EvalConfig = field(default_factory=EvalConfig)
    """Evaluation settings behind labels and queries (as ``nvsmask3d eval`` / ``nvsmask3d query``; paper defaults).
    Its ``proposals`` also picks the panel's proposals, its ``top_k`` / ``n_interp`` the panel's initial values."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP of the labels and queries (under ``ns-viewer``: the run's ``pipeline.clip``)."""
    negatives: Tuple[str, ...] = DEFAULT_NEGATIVES
    """Canonical phrases a query must beat (as ``nvsmask3d query``)."""
    query_top: int = 5
    """Matches listed for a query."""
    style: FrustumStyle = field(default_factory=FrustumStyle)
    """Colours and size of the frustums."""
    median_radius: float = 0.12
    """Radius in metres of the sphere at the proposal's geometric median."""
    auto_label_cached: bool = True
    """Label the proposals as soon as the panel starts when the run has cached evaluation features (loads CLIP in
    the background); otherwise only on 'Label instances' or the first query."""


@dataclass
class InstanceLabel:
    """A proposal's predicted class."""

    name: Optional[str]
    """Class name; None when the proposal has no usable view."""
    score: float
    """Softmax confidence of the class (NaN when dropped)."""


class ViewerSession:
    """The panel's model: proposals, per-proposal views and prompts, labels and queries of a trained pipeline.

    Args:
        pipeline: a loaded ``NVSMask3DPipeline`` (from ``ns-viewer``, ``ns-train`` or ``eval_setup``).
        config: panel settings; None: the defaults with the pipeline's CLIP (``pipeline.config.clip``).
        encoder_factory: builds the image/text encoder on first use (default: ``build_encoder(config.clip)``);
            tests pass a double.
        cache_dir: where the evaluation caches prompt features (``<run>/nvsmask3d_cache``); None: no cache.
        checkpoint_dir: the run's checkpoints (part of the cache key).
        model_lock: held around every render (the viewer's train lock, so renders never interleave).
        notify: where progress notices go (default: the console).
    """

    def __init__(
        self,
        pipeline,
        config: Optional[PanelConfig] = None,
        encoder_factory: Optional[Callable[[], EncoderProtocol]] = None,
        cache_dir: Optional[Path] = None,
        checkpoint_dir: Optional[Path] = None,
        model_lock: Optional[threading.Lock] = None,
        notify: Optional[Callable[[str], None]] = None,
    ) -> None:
        self.pipeline = pipeline
        self.model = pipeline.model
        self.config = config or PanelConfig(clip=pipeline.config.clip)
        self.config.features.validate()  # a bad template or option: one line before any work (as the commands)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.checkpoint_dir = None if checkpoint_dir is None else Path(checkpoint_dir)
        self.model_lock = model_lock
        self.notify = notify or (lambda message: CONSOLE.print(f"[bold]nvsmask3d viewer:[/bold] {escape(message)}", soft_wrap=True, highlight=False))
        self.encoder_factory = encoder_factory or (lambda: build_encoder(self.config.clip))
        self.metadata: SceneMetadata = SceneMetadata.of(pipeline.datamanager.train_dataparser_outputs.metadata)
        self.dataset = self.metadata.dataset
        self._trained: Optional[TrainedScene] = None
        self._encoder: Optional[EncoderProtocol] = None
        self._features: Optional[SceneFeatures] = None
        self.labels: Optional[List[InstanceLabel]] = None
        self._views: Dict[Tuple[int, int, int], ObjectViews] = {}
        self._prompts: Dict[Tuple[int, int, int], Dict[Tuple[bool, int], np.ndarray]] = {}
        self.proposals, self.proposals_error = self._load_proposals()

    # ------------------------------------------------------------------ scene and proposals
    def _load_proposals(self) -> Tuple[Optional[Proposals], Optional[str]]:
        # Only the metadata and the point count: the panel starts without reading any depth map.
        try:
            return scene_proposals(self.metadata, self.model.num_points, self.config.features.proposals,
                                   filters=self.run_settings().proposal_filter), None
        except (UserInputError, FileNotFoundError) as err:
            return None, str(err)

    @property
    def num_proposals(self) -> int:
        """Proposals of the scene (0 when it has none)."""
        return 0 if self.proposals is None else self.proposals.num_proposals

    def locked(self):
        """The model lock as a context (a no-op without one): hold it to change what the model renders."""
        return self.model_lock if self.model_lock is not None else contextlib.nullcontext()

    @property
    def scene_loaded(self) -> bool:
        """Whether the trained scene (cameras and depth) has been built."""
        return self._trained is not None

    def trained(self) -> TrainedScene:
        """The ``TrainedScene`` of the pipeline (cameras and depth), built on first use; its renders run in eval
        mode under the model lock."""
        if self._trained is None:
            self.notify("reading the scene's cameras and depth")
            self._trained = trained_scene_from_pipeline(
                self.pipeline, self.cache_dir, self.checkpoint_dir, self.config.features.depth_source,
                model_lock=self.model_lock,
            )
        return self._trained

    def run_settings(self, features: Optional[EvalConfig] = None) -> RunSettings:
        """The resolved settings of the panel's features options (or of ``features``), as ``nvsmask3d eval``
        resolves them."""
        meta = self.metadata
        return resolve_run_settings(features or self.config.features, meta.defaults, meta.dataset,
                                    meta.has_sensor_depth, unit_scale=meta.unit_scale)

    # ------------------------------------------------------------------ views, frustums, prompts
    def views_config(self, top_k: int, n_interp: int) -> ViewsConfig:
        """:func:`~nvsmask3d.nvs.views.views_config` of the features settings with the panel's top-k and N interp."""
        settings = dataclasses.replace(self.config.features, top_k=int(top_k), n_interp=int(n_interp))
        settings.validate()
        return views_config(self.run_settings(settings))

    def views(self, instance: int, top_k: int, n_interp: int) -> ObjectViews:
        """``ObjectViews`` of one proposal (row 0), exactly as ``select_views`` computes them for all proposals."""
        key = (int(instance), int(top_k), int(n_interp))
        if key not in self._views:
            trained = self.trained()
            masks = self.proposals.masks[instance : instance + 1].to(trained.scene.points.device)
            with torch.no_grad():
                self._views[key] = select_views(trained.scene, masks, self.views_config(top_k, n_interp))
        return self._views[key]

    def frustums(self, instance: int, top_k: int, n_interp: int, prefix: str) -> Tuple[List[FrustumSpec], np.ndarray]:
        """(frustum specs of the proposal's reference then interpolated cameras, [3] viser position of its
        geometric median)."""
        views = self.views(instance, top_k, n_interp)
        return proposal_frustums(self.trained().scene, views, 0, self.config.style, prefix), median_position(views, 0)

    def prompt_image(self, instance: int, top_k: int, n_interp: int, spec: FrustumSpec) -> Optional[np.ndarray]:
        """[S, S, 3] uint8 prompt CLIP is shown for a frustum's view (level 0), or None when the view was dropped
        (too small a mask). All prompts of the proposal are built on the first call."""
        key = (int(instance), int(top_k), int(n_interp))
        if key not in self._prompts:
            trained = self.trained()
            views = self.views(instance, top_k, n_interp)
            masks = self.proposals.masks[instance : instance + 1].to(trained.scene.points.device)
            self.notify("building the proposal's prompts")
            with torch.no_grad():
                batch = build_view_prompts(trained.scene, masks, views, trained.render, trained.load_image,
                                           self.views_config(top_k, n_interp), progress=False)
            images = (batch.images.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
            if len(self._prompts) >= PROMPT_CACHE_SIZE:  # prompts are large: keep the latest few proposals
                self._prompts.pop(next(iter(self._prompts)))
            self._prompts[key] = {
                (bool(batch.is_interpolated[i]), int(batch.camera[i])): images[i]
                for i in range(len(batch))
                if int(batch.level[i]) == 0
            }
        return self._prompts[key].get((spec.kind == "interpolated", spec.camera))

    # ------------------------------------------------------------------ CLIP: labels and queries
    @property
    def encoder_loaded(self) -> bool:
        """Whether the encoder has been built."""
        return self._encoder is not None

    def encoder(self) -> EncoderProtocol:
        """The image/text encoder, built on first use."""
        if self._encoder is None:
            self.notify("loading CLIP (first use)")
            self._encoder = self.encoder_factory()
        return self._encoder

    def has_cached_features(self) -> bool:
        """Whether the run's feature cache holds any evaluation features."""
        return self.cache_dir is not None and any(self.cache_dir.glob("features_*.pt"))

    def features(self) -> SceneFeatures:
        """``SceneFeatures`` of all proposals (``scene_features`` with the features settings; cached on disk)."""
        if self._features is None:
            encoder = self.encoder()
            self.notify("computing the proposals' CLIP features (views, prompts, CLIP)")
            with torch.no_grad():
                sf = scene_features(self.trained(), encoder, self.config.features)
            if sf.proposals.num_proposals != self.num_proposals:
                raise RuntimeError("the features' proposals differ from the panel's")
            self._features = sf
        return self._features

    def label_instances(self) -> List[InstanceLabel]:
        """Class and confidence of every proposal (as ``nvsmask3d eval`` labels them)."""
        sf = self.features()
        classes = self.labelling_classes()
        names = list(classes.eval_names)
        with torch.no_grad():
            text = text_features_for_classes(self.encoder(), names, template=self.run_settings().template).cpu()
        ids = torch.as_tensor([classes.name_to_id[n] for n in names])
        result = classify(sf.fused.features, sf.fused.has_features, text, ids)
        self.labels = [
            InstanceLabel(classes.id_to_name[int(lab)] if int(lab) >= 0 else None, float(score))
            # The panel shows how sure CLIP is of each class, whatever confidence the AP protocol writes (1.0).
            for lab, score in zip(result.label_ids.tolist(), result.class_probability.tolist())
        ]
        return self.labels

    def labelling_classes(self) -> ClassList:
        """The classes proposals are labelled with: the vocabulary of the features settings, else the dataset's."""
        vocabulary = self.config.features.vocabulary
        return parse_vocabulary(vocabulary) if vocabulary else get_class_list(self.metadata.defaults.class_list)

    def set_vocabulary(self, text: str) -> None:
        """Label with these class names from now on ("" or blanks: the dataset's list again); a bad list is one
        UserInputError line and changes nothing. Drops the labels made with the previous classes."""
        vocabulary = text if text.strip() else None
        if vocabulary is not None:
            parse_vocabulary(vocabulary)
        self.config.features.vocabulary = vocabulary
        self.labels = None

    def set_protocol(self, name: str) -> None:
        """Label and show views under this protocol from now on (docs/protocols.md); an unknown name, or one that
        needs SAM weights the features settings lack, is one UserInputError line and changes nothing. Drops the
        views, features, prompts and labels made under the previous one (its δ and view score choose other
        views for the same top-k and N interp)."""
        features = dataclasses.replace(self.config.features, protocol=name)
        features.validate()
        self.config.features = features
        self._views, self._features, self._prompts, self.labels = {}, None, {}, None

    def query(self, text: str) -> List[Tuple[int, float]]:
        """The best ``query_top`` proposals for a free-text query, (proposal index, score), best first (the
        scoring of ``nvsmask3d query``)."""
        sf = self.features()
        with torch.no_grad():
            ranked = query(sf.fused.features, sf.fused.has_features, self.encoder(), text,
                           negatives=self.config.negatives)
        return ranked[: self.config.query_top]

    # ------------------------------------------------------------------ highlight
    def set_highlight(self, instance: Optional[int]) -> None:
        """Viewer renders show only this proposal's Gaussians (None: the whole scene again)."""
        mask = None if instance is None else self.proposals.masks[instance].to(self.model.device)
        with self.locked():
            self.model.highlight_mask = mask
