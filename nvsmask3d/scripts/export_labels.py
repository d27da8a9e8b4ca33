"""``nvsmask3d export``: trained, labelled scenes as files people open (docs/export.md): the points coloured by
instance and by class, a legend, and the labelled Gaussians as a splat PLY."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import tyro
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.io import fits_file_name
from nvsmask3d.data.ownership import check_output_place, run_data_path
from nvsmask3d.scripts.checks import (
    check_eval_settings,
    check_output_dir,
    check_run_configs,
    check_unique_scene,
    training_dataparser_outputs,
)
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.protocols import filled

# torch, CLIP, the scene and the labelling are imported in main(): `nvsmask3d --help` must not import torch.


def check_scene_folder_name(name: str, where: str) -> None:
    """A scene name that can name the scene's export folder and its files (``<scene>_instances.ply``)."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name:
        raise UserInputError(f"{where}: scene name {name!r} cannot name a folder; rename the scene folder")
    if not fits_file_name(f"{name}_instances.ply"):
        raise UserInputError(f"{where}: scene name {name[:40]}… is too long for its export files; rename the scene "
                             "folder")


@dataclass
class Export:
    """Per scene, into OUTPUT/<scene>/: the points coloured by instance and by predicted class (PLY, with the
    vertex properties instance, label and score), a legend (PNG) and the Gaussians coloured by class (splat PLY)."""

    load_config: List[Path]
    """config.yml of each trained scene."""
    output: Path = Path("exports")
    """The export folder (created); each scene's files go into OUTPUT/<scene>/, replacing an earlier export (only
    an export: a folder nvsmask3d export did not write is refused, as is a folder in the dataset or among runs)."""
    settings: tyro.conf.OmitArgPrefixes[EvalConfig] = field(default_factory=EvalConfig)
    """Evaluation settings of the labels (as nvsmask3d eval): the labels the last eval with these settings cached
    are used, else the scene is labelled now."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP of the labels (as nvsmask3d eval); loaded only when a scene has no cached labels."""

    def main(self, loaded: Optional[Dict[Path, Any]] = None) -> List[Path]:
        """Export every scene; returns their folders. ``loaded``: scenes already loaded (the Python API's), by
        their ``--load-config`` path, used instead of loading them again."""
        from nvsmask3d.scene import load_scene_proposals, load_trained_scene, run_settings

        check_eval_settings(self.settings)  # --vocabulary included: a bad list is one line before any scene
        if not self.load_config:
            raise UserInputError("--load-config: no run given; pass the config.yml of at least one trained scene")
        configs = check_run_configs(self.load_config)
        # never among the runs' data or runs, never over a folder an export did not write (data/ownership.py)
        check_output_place(self.output, "--output", [run_data_path(c) for c in configs])
        check_output_dir(self.output, "--output")
        seen: Dict[str, str] = {}
        for config, path in zip(configs, self.load_config):  # every scene name, before any scene loads
            from nvsmask3d.data.scene_metadata import SceneMetadata
            from nvsmask3d.eval.labelled_export import check_replaceable

            name = SceneMetadata.of(training_dataparser_outputs(config).metadata).scene_name
            check_scene_folder_name(name, str(path))
            check_unique_scene(name, seen, str(path))
            check_replaceable(self.output, name)
        folders = []
        for path in self.load_config:
            CONSOLE.rule(escape(str(path)))
            trained = (loaded or {}).get(path) or load_trained_scene(path, self.settings.depth_source)
            proposals = load_scene_proposals(trained, self.settings.proposals,
                                             filters=run_settings(trained, self.settings).proposal_filter)
            labels, source = self._labels(trained, proposals)
            folders.append(self._export(trained, proposals, labels, source))
            del trained
        CONSOLE.print(f"Coloured PLYs, legends and splats written to {escape(str(self.output))}", soft_wrap=True,
                      highlight=False)
        return folders

    _encoder = None  # built on the first scene without cached labels (not an option: no annotation)

    def use_encoder(self, encoder: Any) -> None:
        """Label with this CLIP encoder (built for ``--clip.*`` already) where a scene has no cached labels."""
        self._encoder = encoder

    def _labels(self, trained, proposals):
        """(the scene's cached labels, where they came from): the eval's cache, else a labelling now (cached)."""
        import torch

        from nvsmask3d.data.vocabulary import labelling_classes
        from nvsmask3d.datasets.registry import get_class_list
        from nvsmask3d.eval import labelling
        from nvsmask3d.eval.label_cache import load_labels, store_labels

        if self.settings.use_cache:
            cached = load_labels(trained, self.settings, self.clip, proposals.num_proposals)
            if cached is not None:
                return cached, "the label cache"
        # the classes eval would label with: --vocabulary, else the dataset's list (the same ids as eval's)
        class_list, _ = labelling_classes(self.settings.vocabulary, get_class_list(trained.metadata.defaults.class_list),
                                          bool(trained.metadata.gt_path))
        encoder = self._clip(class_list.eval_names)
        with torch.no_grad():
            result = labelling.evaluate_scene(trained, encoder, self.settings, class_list)
        store_labels(trained, self.settings, self.clip, result, class_list)
        cached = load_labels(trained, self.settings, self.clip, proposals.num_proposals)
        if cached is None:  # the cache could not be written: the same labels, in memory
            cached = _in_memory(trained, result, class_list)
        return cached, "a labelling now"

    def _clip(self, names) -> Any:
        from nvsmask3d.features import clip

        if self._encoder is None:
            clip.check_clip_config(self.clip)  # missing weights or offline: one line, before any labelling
            clip.check_clip_texts(self.clip, names, filled(self.settings).template)
            self._encoder = clip.build_encoder(self.clip)
        return self._encoder

    def _export(self, trained, proposals, cached, source: str) -> Path:
        from nvsmask3d.eval.labelled_export import export_scene, point_labels, scene_labels

        labels = scene_labels(proposals.masks, proposals.source_index, cached)
        folder = export_scene(self.output, trained.name, trained.model, labels)
        points = point_labels(labels)
        shown = sorted(set(points.owner[points.owner >= 0].tolist()))
        classes = {int(labels.label_ids[k]) for k in shown}
        CONSOLE.print(f"{escape(trained.name)}: {_count(len(shown), 'instance')} of {_count(len(classes), 'class')} (labels from "
                      f"{source}) in {escape(str(folder))}", soft_wrap=True, highlight=False)
        return folder


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}{'es' if noun.endswith('s') else 's'}"


def _in_memory(trained, result, class_list) -> Optional[Any]:
    """The :class:`~nvsmask3d.eval.label_cache.CachedLabels` of a labelling, without the cache file."""
    import numpy as np

    from nvsmask3d.eval.label_cache import CachedLabels

    ids = result.label_ids.numpy().astype(np.int64)
    return CachedLabels(result.proposal_rows.numpy().astype(np.int64), ids,
                        tuple(class_list.id_to_name.get(int(i), "") for i in ids),
                        result.scores.numpy().astype(np.float64), class_list, result.num_proposals,
                        int(trained.scene.points.shape[0]))
