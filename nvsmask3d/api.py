"""The Python API: open a trained nvsmask3d run, label its proposals with a vocabulary, rank them by a text query,
and export them (docs/python.md).

    from nvsmask3d.api import open_run

    run = open_run("outputs/room/nvsmask3d/2026-12-22_120000/config.yml")
    labels = run.label(["chair", "table", "lamp"])
    for p in labels:
        print(p.id, p.class_name, p.score, len(p.points))
    run.query("something to sit on")[:3]
    run.export("exports")

Every step runs the code the commands run (``nvsmask3d eval``, ``query``, ``export``): the same checks, the same
labelling (:func:`nvsmask3d.eval.labelling.evaluate_scene`), the same caches, so a label here is the label the
command gives with the same settings. A mistake is a :class:`~nvsmask3d.console.UserInputError` whose message is the
command's one line (it names the command-line option that corresponds to the argument).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, Iterator, List, Optional, Sequence, Union

import numpy as np
import tyro

from nvsmask3d.console import UserInputError
from nvsmask3d.data.classes import ClassList
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.protocols import filled
from nvsmask3d.settings.query_options import QUERY_NEGATIVES
from nvsmask3d.settings.ranges import check_options

if TYPE_CHECKING:
    from nvsmask3d.eval.labelling import SceneResult
    from nvsmask3d.scene import TrainedScene
    from nvsmask3d.settings.run import RunSettings

__all__ = ["ClipConfig", "EvalConfig", "Labels", "Match", "Proposal", "Run", "open_run"]


@dataclass(frozen=True)
class Proposal:
    """One labelled proposal of a scene."""

    id: int
    """The proposal's id: its column in the proposals file (the ``instance`` of the exports)."""
    points: np.ndarray
    """[P] int64 indices of its points in the scene's point cloud (= its Gaussians)."""
    class_name: str
    """The class it was labelled with."""
    label_id: int
    """The class's id in :attr:`Labels.classes` (the dataset's label id, or the vocabulary's index)."""
    score: float
    """Its score: the confidence AP ranks by where AP is computed, else the probability of its class among the
    vocabulary (docs/evaluation.md)."""
    feature: Optional[np.ndarray] = None
    """[D] float32 fused CLIP feature of its views (Weighted Feature Balancing); NaN where it has none (a proposal
    no camera sees, given the first class with ``unseen='class0'``)."""
    reference_views: int = 0
    """Dataset views whose prompts fed its feature."""
    interpolated_views: int = 0
    """Interpolated (rendered) views whose prompts fed its feature."""


@dataclass(frozen=True)
class Labels:
    """A scene's labelled proposals (iterable, in proposal order), with the AP when the scene is scored."""

    scene: str
    """The scene's name."""
    proposals: List[Proposal]
    """The proposals that got a label (those no camera sees are dropped, as ``nvsmask3d eval`` drops them)."""
    classes: ClassList
    """The classes the labels come from (the vocabulary or the dataset's list)."""
    ap: Optional[Dict[str, float]]
    """AP, AP50, AP25 (fractions, as results.json) when the scene has ground truth that scores the vocabulary;
    None otherwise."""
    no_ap_reason: Optional[str]
    """Why no AP was computed (None when it was)."""
    settings: RunSettings
    """Every setting the labelling ran with, resolved (what results.json records)."""
    result: SceneResult = field(repr=False)
    """The labelling's full record (masks, timings), as ``nvsmask3d eval`` keeps it."""

    def __iter__(self) -> Iterator[Proposal]:
        return iter(self.proposals)

    def __len__(self) -> int:
        return len(self.proposals)

    def rows(self) -> List[Dict[str, Any]]:
        """One dict per labelled proposal, the columns of ``nvsmask3d eval``'s labels CSV, best score first."""
        from nvsmask3d.eval.labels_table import by_score, label_rows

        return by_score(label_rows(self.result, self.classes.id_to_name))

    def to_csv(self, path: Union[str, Path]) -> Path:
        """Write :meth:`rows` as ``nvsmask3d eval``'s labels CSV; returns the path."""
        from nvsmask3d.eval.labels_table import write_labels_csv

        return write_labels_csv(Path(path), self.rows())

    def by_class(self) -> Dict[str, List[Proposal]]:
        """The proposals of each class present, highest score first."""
        out: Dict[str, List[Proposal]] = {}
        for p in sorted(self.proposals, key=lambda p: -p.score):
            out.setdefault(p.class_name, []).append(p)
        return out


@dataclass(frozen=True)
class Match:
    """A proposal ranked by a text query."""

    id: int
    """The proposal's id (its column in the proposals file)."""
    score: float
    """Relevancy of the query against the negative phrases (``nvsmask3d query``'s score)."""
    points: np.ndarray
    """[P] int64 indices of its points."""


def _vocabulary_option(vocabulary: Union[None, str, Sequence[str]]) -> Optional[str]:
    """``--vocabulary``'s text for a list of names (or a comma-separated string, or a file path as the option
    takes)."""
    if vocabulary is None or isinstance(vocabulary, (str, Path)):
        return None if vocabulary is None else str(vocabulary)
    names = list(vocabulary)
    if not names:
        raise UserInputError("vocabulary: no names given; pass at least one class name")
    for name in names:
        if not isinstance(name, str):
            raise UserInputError(f"vocabulary: {name!r} is not a string; pass class names")
        if "," in name or "\n" in name:
            raise UserInputError(f"vocabulary: {name!r} holds a comma or a line break, which separate names; "
                                 "pass it without")
    return ", ".join(names)


class Run:
    """A trained nvsmask3d run (its ``config.yml``), loaded once, labelled and queried as often as wanted.

    Use :func:`open_run`. The scene (checkpoint, cameras, depth) is loaded on first use; CLIP is built on the first
    call that needs it and kept. ``close()`` (or a ``with`` block) frees both."""

    def __init__(self, config: Path, settings: EvalConfig, clip: ClipConfig) -> None:
        self.config = Path(config)
        """The run's config.yml."""
        self.settings = settings
        """The evaluation settings (``nvsmask3d eval``'s options)."""
        self.clip = clip
        """The CLIP model and weights."""
        self._trained: Optional[TrainedScene] = None
        self._encoder: Any = None

    # ---------------------------------------------------------------------------------------------------------
    @property
    def scene(self) -> TrainedScene:
        """The loaded scene (model, cameras, points, metadata)."""
        if self._trained is None:
            from nvsmask3d.scene import load_trained_scene
            from nvsmask3d.scripts.checks import check_scene

            trained = load_trained_scene(self.config, self.settings.depth_source)
            check_scene(trained, str(self.config), {}, export=False)  # its ground truth covers its points
            self._trained = trained
        return self._trained

    @property
    def name(self) -> str:
        """The scene's name."""
        return self.scene.name

    def encoder(self, texts: Sequence[str] = (), template: Optional[str] = None) -> Any:
        """The CLIP encoder (built once), after checking that ``texts`` (in ``template``) fit its context."""
        from nvsmask3d.features.clip import build_encoder, check_clip_config, check_clip_texts

        if self._encoder is None:
            check_clip_config(self.clip)  # missing weights or offline: one line before any work
        if texts:
            check_clip_texts(self.clip, list(texts), template)
        if self._encoder is None:
            self._encoder = build_encoder(self.clip)
        return self._encoder

    def _settings(self, vocabulary: Union[None, str, Sequence[str]]) -> EvalConfig:
        from nvsmask3d.scripts.checks import check_eval_settings

        settings = self.settings
        text = _vocabulary_option(vocabulary)
        if text is not None:
            settings = dataclasses.replace(settings, vocabulary=text)
        check_eval_settings(settings)  # ranges, confidence, template, the vocabulary's names, SAM's weights
        return settings

    # ---------------------------------------------------------------------------------------------------------
    def label(self, vocabulary: Union[None, str, Sequence[str]] = None) -> Labels:
        """Label every proposal with a class of ``vocabulary`` (a list of names, a comma-separated string or a
        file of names; None: the dataset's class list), as ``nvsmask3d eval --vocabulary`` does, and cache the
        labels for ``export`` and the viewer. Scored (``Labels.ap``) when the scene's ground truth covers the
        names."""
        import torch

        from nvsmask3d.data.vocabulary import labelling_classes
        from nvsmask3d.datasets.registry import get_class_list
        from nvsmask3d.eval.label_cache import store_labels
        from nvsmask3d.eval.labelling import evaluate_scene, score_results

        settings = self._settings(vocabulary)
        trained = self.scene
        classes, no_ap = labelling_classes(settings.vocabulary, get_class_list(trained.metadata.defaults.class_list),
                                           bool(trained.metadata.gt_path))
        encoder = self.encoder(classes.eval_names, filled(settings).template)
        with torch.no_grad():
            result = evaluate_scene(trained, encoder, settings, classes)
        store_labels(trained, settings, self.clip, result, classes)
        scores = score_results([result], classes) if no_ap is None else None
        ap = None if scores is None else {k: float(scores[k]) for k in ("AP", "AP50", "AP25")}
        return Labels(trained.name, _proposals(result, classes), classes, ap,
                      None if no_ap is None else str(no_ap), result.settings, result)

    def query(self, text: str, negatives: Sequence[str] = QUERY_NEGATIVES, top: Optional[int] = None) -> List[Match]:
        """The proposals ranked by ``text`` ("a red chair", "something to sit on"), best first, as
        ``nvsmask3d query`` ranks them (proposals no camera sees are left out); ``top``: only the first ones."""
        import torch

        from nvsmask3d.eval.labelling import scene_features
        from nvsmask3d.features.labels import query

        if not isinstance(text, str) or not text.strip():
            raise UserInputError("query: the text is empty; pass a description, e.g. 'a red chair'")
        if any(not n.strip() for n in negatives):
            raise UserInputError("query: a negative phrase is empty; pass phrases, or none at all")
        if top is not None and top < 1:
            raise UserInputError(f"query: top {top}; pass a count of at least 1, or None for all")
        settings = self._settings(None)
        encoder = self.encoder([text, *negatives])
        with torch.no_grad():
            sf = scene_features(self.scene, encoder, settings)
            ranked = query(sf.fused.features, sf.fused.has_features, encoder, text, negatives=tuple(negatives))
        masks = sf.proposals.masks.cpu().numpy()
        ids = sf.proposals.source_index.cpu().numpy()
        return [Match(int(ids[m]), float(score), np.flatnonzero(masks[m]).astype(np.int64))
                for m, score in ranked[:top]]

    def export(self, output: Union[str, Path], vocabulary: Union[None, str, Sequence[str]] = None) -> Path:
        """``nvsmask3d export`` of this scene into ``output/<scene>/`` (PLYs coloured by instance and class, a
        legend, a class-coloured splat): the labels :meth:`label` cached with the same vocabulary, else a
        labelling now. Returns the scene's export folder."""
        from nvsmask3d.scripts.export_labels import Export

        settings = self._settings(vocabulary)
        command = Export(load_config=[self.config], output=Path(output), settings=settings, clip=self.clip)
        command.use_encoder(self._encoder)
        return command.main(loaded={self.config: self.scene})[0]

    def close(self) -> None:
        """Free the scene and CLIP (GPU memory included)."""
        self._trained = None
        self._encoder = None

    def __enter__(self) -> Run:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _proposals(result: SceneResult, classes: ClassList) -> List[Proposal]:
    """The :class:`Proposal` of every labelled proposal of a labelling."""
    masks = result.masks.cpu().numpy()
    ids = result.proposal_ids.cpu().numpy() if result.proposal_ids is not None else np.arange(masks.shape[0])
    labels = result.label_ids.cpu().numpy()
    scores = result.scores.cpu().numpy()
    features = result.features
    features = features.cpu().numpy().astype(np.float32) if features is not None else None
    zeros = np.zeros(masks.shape[0], dtype=np.int64)
    ref = result.reference_views.cpu().numpy() if result.reference_views is not None else zeros
    interp = result.interpolated_views.cpu().numpy() if result.interpolated_views is not None else zeros
    return [Proposal(int(ids[m]), np.flatnonzero(masks[m]).astype(np.int64),
                     classes.id_to_name.get(int(labels[m]), ""), int(labels[m]), float(scores[m]),
                     None if features is None else features[m], int(ref[m]), int(interp[m]))
            for m in range(masks.shape[0])]


@dataclass
class _Options:
    """The API's options as the commands declare them, so that a value out of range is named by its option."""

    settings: tyro.conf.OmitArgPrefixes[EvalConfig]
    """The evaluation settings (flags without a prefix)."""
    clip: ClipConfig
    """CLIP (flags under the clip prefix)."""


def open_run(config: Union[str, Path], clip: Optional[ClipConfig] = None, settings: Optional[EvalConfig] = None,
             **options: Any) -> Run:
    """Open a trained nvsmask3d run by its ``config.yml``.

    ``clip``: the CLIP model and weights (default: ViT-L-14-336 with OpenAI's weights, as the paper;
    ``ClipConfig(checkpoint=Path(...))`` for local weights). ``settings``: ``nvsmask3d eval``'s options as an
    :class:`EvalConfig`; or give them by name in ``options`` (``top_k=5``, ``protocol="authors"``), the fields of
    :class:`EvalConfig`. Checked at once (names, ranges, the run's config file); the scene loads on first use."""
    from nvsmask3d.scripts.checks import check_run_configs

    if settings is not None and options:
        raise UserInputError("open_run: pass settings or options by name, not both")
    if settings is None:
        known = {f.name for f in dataclasses.fields(EvalConfig)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise UserInputError(f"open_run: {unknown[0]!r} is no evaluation setting; the settings are the fields "
                                 "of EvalConfig (nvsmask3d eval --help)")
        settings = EvalConfig(**options)
    clip = clip if clip is not None else ClipConfig()
    check_options(_Options(settings, clip))  # every range, named by its command-line option as the commands do
    check_run_configs([Path(config)])  # readable, safe YAML, an nvsmask3d run
    return Run(Path(config), settings, clip)
