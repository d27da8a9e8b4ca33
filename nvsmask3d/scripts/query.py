"""``nvsmask3d query``: find the proposals that best match a free-text description."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
import tyro
from rich.markup import escape
from rich.table import Table

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.io import full_disk_reported, write_ply_points
from nvsmask3d.data.ownership import check_output_place, run_data_path
from nvsmask3d.data.vocabulary import parse_vocabulary
from nvsmask3d.scripts.checks import check_eval_settings, check_output_file
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.protocols import filled
from nvsmask3d.settings.query_options import QUERY_NEGATIVES
from nvsmask3d.settings.ranges import check_options

# torch, CLIP, the scene and the labelling are imported in main(): `nvsmask3d --help` must not import torch.


@dataclass
class Query:
    """Rank the proposals of a trained scene by a text query ("a red chair", "something to sit on"), from the scene
    (views, prompts and CLIP's image tower, or the feature cache) or from the features eval exported
    (--features: CLIP's text tower only)."""

    text: str
    """The query."""
    load_config: Optional[Path] = None
    """A trained nvsmask3d run's config.yml (needed unless --features is given; with --features, only for
    --output's points)."""
    features: Optional[Path] = None
    """A <scene>_features.npy that nvsmask3d eval --export-features wrote: the proposals are ranked from it without
    any CLIP image pass (the --clip.* options must name the CLIP that made it)."""
    output: Optional[Path] = None
    """Write the scene's points as a PLY with the best match(es) coloured red (others greyed); needs
    --load-config."""
    top: int = 5
    """How many matches to print (at most the scene's proposal count)."""
    highlight: int = 1
    """How many of the best matches to colour in the PLY (at most the scene's proposal count)."""
    negatives: Tuple[str, ...] = QUERY_NEGATIVES
    """Canonical phrases the query must beat (LERF-style relevancy)."""
    settings: tyro.conf.OmitArgPrefixes[EvalConfig] = field(default_factory=EvalConfig)
    """View and prompt settings (as nvsmask3d eval); with --features, those recorded in its JSON made the
    features, and only --vocabulary and --template are read."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP model and weights (``--clip.checkpoint FILE`` for local weights on offline machines)."""

    def main(self) -> None:
        import torch

        from nvsmask3d.features.clip import build_encoder, check_clip_config, check_clip_texts
        from nvsmask3d.features.labels import query

        check_options(self)  # --top, --highlight, the settings' and CLIP's numbers: within their ranges
        check_eval_settings(self.settings)
        if not self.text.strip():
            raise UserInputError("--text is empty; pass a description, e.g. --text 'a red chair'")
        empty = [n for n in self.negatives if not n.strip()]
        if empty:
            raise UserInputError(f"--negatives: {empty[0]!r} is empty; pass phrases, or none at all")
        if self.load_config is None and self.features is None:
            raise UserInputError("--load-config: no run given; pass the config.yml of a trained scene, or --features "
                                 "FILE (a <scene>_features.npy of nvsmask3d eval --export-features)")
        if self.output is not None and self.load_config is None:
            raise UserInputError(f"--output {self.output}: the PLY needs the scene's points; pass --load-config "
                                 "(the run's config.yml) too, or drop --output")
        run = None
        if self.load_config is not None:
            from nvsmask3d.scene import read_run_config

            run = read_run_config(self.load_config)
        if self.output is not None:
            check_output_place(self.output, "--output", [run_data_path(run)], is_file=True)  # data/ownership.py
            check_output_file(self.output, "--output")
        exported = self._exported() if self.features is not None else None
        check_clip_config(self.clip)  # missing weights or offline: one line at once, before the scene loads
        words = list(parse_vocabulary(self.settings.vocabulary).names) if self.settings.vocabulary else []
        check_clip_texts(self.clip, [self.text, *self.negatives])  # too long for CLIP: one line, before the scene
        if words:  # the labels are the names in the template
            check_clip_texts(self.clip, words, filled(self.settings).template)
        if exported is not None:
            name, num_proposals = exported.scene, int(exported.features.shape[0])
            self._check_counts(num_proposals)
            trained, masks = self._scene_of_features(exported) if self.output is not None else (None, None)
            features, has = torch.from_numpy(exported.features), torch.from_numpy(exported.has_feature)
            ids, points = exported.proposal_ids.tolist(), exported.points.tolist()
            encoder = build_encoder(self.clip)
        else:
            from nvsmask3d.eval.labelling import scene_features
            from nvsmask3d.scene import load_scene_proposals, load_trained_scene, run_settings

            trained = load_trained_scene(self.load_config, self.settings.depth_source)
            self._check_counts(load_scene_proposals(
                trained, self.settings.proposals, filters=run_settings(trained, self.settings).proposal_filter
            ).num_proposals)
            encoder = build_encoder(self.clip)
            with torch.no_grad():
                sf = scene_features(trained, encoder, self.settings)
            name, features, has, masks = trained.name, sf.fused.features, sf.fused.has_features, sf.proposals.masks
            ids, points = sf.proposals.source_index.tolist(), sf.proposals.sizes.tolist()
        with torch.no_grad():
            ranked = query(features, has, encoder, self.text, negatives=self.negatives)
            labels = self._vocabulary_labels(features, has, encoder) if self.settings.vocabulary else None
        table = Table(title=escape(f"'{self.text}' in {name}"))
        for col in ("rank", "proposal", "points", "score") + (("label",) if labels else ()):
            table.add_column(col, justify="right")
        for rank, (m, score) in enumerate(ranked[: self.top], start=1):
            table.add_row(str(rank), str(int(ids[m])), str(int(points[m])), f"{score:.3f}",
                          *((escape(labels[m]),) if labels else ()))
        CONSOLE.print(table)
        if encoder.random_weights:
            CONSOLE.print("[bold yellow]CLIP has random weights: the ranking measures the plumbing, not CLIP")
        if self.output is not None and ranked:
            xyz = trained.scene.points.cpu().numpy()
            rgb = np.full((xyz.shape[0], 3), 90, dtype=np.uint8)
            for m, _ in ranked[: self.highlight]:
                rgb[masks[m].cpu().numpy()] = (230, 30, 30)
            with full_disk_reported(option="--output"):
                write_ply_points(self.output, xyz.astype(np.float32), rgb)
            CONSOLE.print(f"Wrote {escape(str(self.output))} (best {min(self.highlight, len(ranked))} match(es) in red)")

    def _check_counts(self, num_proposals: int) -> None:
        if self.top > num_proposals:
            raise UserInputError(f"--top {self.top}: the scene has only {num_proposals} proposals")
        if self.highlight > num_proposals:
            raise UserInputError(f"--highlight {self.highlight}: the scene has only {num_proposals} proposals")

    def _exported(self):
        """The --features file, read and checked, of the CLIP --clip.* names (else one line)."""
        from nvsmask3d.data.proposal_features import clip_mismatch, read_scene_features
        from nvsmask3d.settings.identity import clip_weights_identity

        exported = read_scene_features(self.features, "--features")
        mismatch = clip_mismatch(exported.clip["weights"], clip_weights_identity(self.clip))
        if mismatch is not None:
            raise UserInputError(f"--features {self.features}: {mismatch}; pass the --clip.* options it was exported "
                                 "with (its JSON's clip.weights)")
        return exported

    def _scene_of_features(self, exported):
        """(the trained scene of --load-config, the masks of the exported rows): its proposals as the features'
        settings made them (source and filters), refused in one line when they are not the exported ones."""
        from nvsmask3d.scene import load_scene_proposals, load_trained_scene
        from nvsmask3d.settings.proposal_filter import ProposalFilterConfig

        recorded = exported.settings
        trained = load_trained_scene(self.load_config, self.settings.depth_source)
        filters = ProposalFilterConfig(recorded.get("proposal_score_min"), int(recorded.get("proposal_min_points") or 0),
                                       recorded.get("proposal_nms_iou"), recorded.get("proposal_max_count"),
                                       recorded.get("proposal_dbscan_eps"))
        proposals = load_scene_proposals(trained, str(recorded.get("proposals", "file")), filters=filters)
        same = (trained.name == exported.scene and int(trained.scene.points.shape[0]) == exported.num_points
                and proposals.source_index.tolist() == exported.proposal_ids.tolist()
                and proposals.sizes.tolist() == exported.points.tolist())
        if not same:
            raise UserInputError(f"--features {self.features}: exported from scene {exported.scene} with "
                                 f"{len(exported.proposal_ids)} proposals over {exported.num_points} points, not from "
                                 f"the proposals of --load-config {self.load_config} ({trained.name}); pass that "
                                 "scene's run, or drop --output")
        return trained, proposals.masks

    def _vocabulary_labels(self, features, has_features, encoder) -> List[str]:
        """Each proposal's class among ``--vocabulary`` (as eval labels it), for the table's label column."""
        import torch

        from nvsmask3d.features.labels import classify, text_features_for_classes

        words = parse_vocabulary(self.settings.vocabulary)
        text = text_features_for_classes(encoder, list(words.names), template=filled(self.settings).template).cpu()
        labels = classify(features, has_features, text, torch.as_tensor(words.ids)).label_ids
        return [words.names[int(i)] if int(i) >= 0 else "(no view)" for i in labels.tolist()]
