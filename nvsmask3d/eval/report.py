"""``results.json``: the one report of an evaluation, as ``nvsmask3d eval``, the benchmark and the demo write it.

Under ``results`` the scores (:func:`nvsmask3d.eval.labelling.score_results`): AP / AP50 / AP25 at the top level as
the headline (the mean of the per-scene APs, as the paper reports), ``pooled`` (the benchmark server's), ``per_scene``
and ``per_class``, and ``groups`` (AP over the head / common / tail classes) for a class list with groups
(ScanNet200); a ``headline`` line says which is which. Then, per scene, what was labelled and the time of every
stage, and the configuration (every evaluation option, the CLIP identity, the scenes). Callers add their own keys
(the benchmark's config id and hashes).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Sequence

from nvsmask3d.data.classes import ClassList
from nvsmask3d.eval.ap import jsonable
from nvsmask3d.eval.settings import EvalConfig
from nvsmask3d.features.clip_config import ClipConfig

if TYPE_CHECKING:  # the labelling imports torch; the report (and `nvsmask3d --help`, through the demo) does not
    from nvsmask3d.eval.labelling import SceneResult

HEADLINE = ("results.AP / AP50 / AP25: the mean over scenes of the per-scene AP (the paper's headline); "
            "results.pooled: all scenes in one precision-recall curve (the benchmark server's)")
"""What results.json's top-level numbers are (written into it, docs/method.md#evaluation-protocol)."""

RANDOM_WEIGHTS_WARNING = "CLIP has random weights: the numbers measure the plumbing, not CLIP"
"""Written into results.json (and printed) when CLIP ran with random weights."""


def results_report(
    results: Sequence[SceneResult],
    scores: Optional[Dict[str, Any]],
    settings: EvalConfig,
    clip: ClipConfig,
    scenes: Sequence[str],
    random_weights: bool,
    save_prompts: Optional[str] = None,
    class_list: Optional[ClassList] = None,
) -> Dict[str, Any]:
    """The content of results.json (without ``total_time_s``, which the writer adds last).

    Args:
        results: the labelled scenes.
        scores: their scores (None: no ground truth, no AP).
        settings: the evaluation options every scene ran with.
        clip: the CLIP model and weights.
        scenes: the run configs the scenes came from (as given).
        random_weights: whether CLIP had random weights (then the report carries a warning).
        save_prompts: where the contact sheets went, if anywhere.
        class_list: the classes the scenes were labelled with; given, every scene also lists its labelled instances
            (:func:`scene_instances`) and the class names.
    """
    report: Dict[str, Any] = {
        "headline": HEADLINE if scores is not None else None,
        "results": jsonable(scores) if scores is not None else None,
        "scenes": {
            r.name: {
                "proposals": r.num_proposals,
                "labelled": int(r.label_ids.numel()),
                "dropped_no_view": r.dropped_no_view,
                "cached_features": r.cached_features,
                "timings_s": r.timings,
            }
            for r in results
        },
        "config": {**asdict(settings), "clip_model": clip.model, "clip_pretrained": clip.pretrained,
                   "clip_seed": clip.seed, "clip_checkpoint": str(clip.checkpoint) if clip.checkpoint else None,
                   "scenes": [str(s) for s in scenes], "save_prompts": save_prompts},
    }
    if class_list is not None:
        for r in results:
            report["scenes"][r.name]["class_names"] = list(class_list.eval_names)
            report["scenes"][r.name]["instances"] = scene_instances(r, class_list)
    if random_weights:
        report["warning"] = RANDOM_WEIGHTS_WARNING
    return report


def scene_instances(result: SceneResult, class_list: ClassList) -> List[Dict[str, Any]]:
    """One entry per labelled proposal, in proposal order: ``{"id": its index in the proposals file, "label": the
    class name, "label_id": the class's id, "score": the confidence}``."""
    names = class_list.id_to_name
    ids = result.proposal_ids.tolist() if result.proposal_ids is not None else range(int(result.label_ids.numel()))
    return [{"id": int(i), "label": names[int(label)], "label_id": int(label), "score": float(score)}
            for i, label, score in zip(ids, result.label_ids.tolist(), result.scores.tolist())]
