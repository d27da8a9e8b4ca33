"""``results.json``: the one report of an evaluation, as ``nvsmask3d eval``, the benchmark and the demo write it.

Under ``results`` the scores (:func:`nvsmask3d.eval.labelling.score_results`): ``scene_mean`` (the mean of the
per-scene APs, as the NVSMask3D paper reports Replica and ScanNet++) and ``pooled`` (all scenes in one
precision-recall curve, ScanNet's benchmark, as OpenMask3D and Open-YOLO 3D report ScanNet200), ``headline`` naming
the one the scenes' dataset leads with (or ``--headline``), whose AP / AP50 / AP25 the top level repeats;
``per_scene`` and ``per_class``, and ``groups`` (AP over the head / common / tail classes) for a class list with
groups (ScanNet200). The report's top-level ``headline`` line says which block leads and what each is. Then, per scene, what was labelled and the time of every
stage, and the configuration (every evaluation option, the CLIP identity, the scenes). Callers add their own keys
(the benchmark's config id and hashes).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Sequence

from nvsmask3d.data.classes import ClassList
from nvsmask3d.eval.ap import jsonable
from nvsmask3d.settings import identity
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.headline import headline_line
from nvsmask3d.settings.protocols import PROTOCOL_FIELDS

if TYPE_CHECKING:  # the labelling imports torch; the report (and `nvsmask3d --help`, through the demo) does not
    from nvsmask3d.eval.labelling import SceneResult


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
        "headline": headline_line(scores["headline"], "headline_note" in scores) if scores is not None else None,
        "results": jsonable(scores) if scores is not None else None,
        "scenes": {
            r.name: {
                "proposals": r.num_proposals,
                "labelled": int(r.label_ids.numel()),
                "dropped_no_view": r.dropped_no_view,
                "unseen_class0": r.unseen_class0,
                "cached_features": r.cached_features,
                "timings_s": r.timings,
                "settings": r.settings.record() if r.settings is not None else None,
            }
            for r in results
        },
        "config": {**asdict(settings), **resolved_settings(results), "clip": resolved_clip(clip),
                   "clip_model": clip.model, "clip_pretrained": clip.pretrained,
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


def resolved_clip(clip: ClipConfig) -> Dict[str, Any]:
    """Every CLIP option, with the precision as it ran ('auto' resolved: fp16 on CUDA, fp32 on the CPU)."""
    return {**identity.jsonable(clip), "precision": identity.resolved_precision(clip)}


def resolved_settings(results: Sequence[SceneResult]) -> Dict[str, Any]:
    """The resolved value of every setting the options leave to the protocol or the dataset (the protocol's
    fields, depth source, class list, headline) and the scenes' ``unit_scale``: the one value when every scene ran
    with it, else a mapping scene → value; and ``sources``, where each came from (``option``, ``protocol``,
    ``dataset`` or ``scene``)."""
    records = {r.name: r.settings.record() for r in results if r.settings is not None}
    if not records:
        return {}
    out: Dict[str, Any] = {}
    for name in ("protocol", *PROTOCOL_FIELDS, "depth_source", "class_list", "headline", "unit_scale"):
        values = {scene: rec[name] for scene, rec in records.items()}
        distinct = set(values.values())
        out[name] = distinct.pop() if len(distinct) == 1 else values
    out["sources"] = next(iter(records.values()))["sources"]
    return out


def settings_line(results: Sequence[SceneResult]) -> Optional[str]:
    """One line of the resolved top-k and δ (printed once by ``nvsmask3d eval``), e.g. "top-k 15, δ 0.4 (the
    replica defaults)"; a δ scaled to a scene whose unit is not metres also says from how many metres and the
    scale, e.g. "δ 0.0405 (δ: 0.05 m in the scene's unit, 1 m = 0.811 units ...)"."""
    resolved = resolved_settings(results)
    if not resolved:
        return None
    def text(v, digits=None):
        def one(x):
            return f"{x:.{digits}g}" if digits and isinstance(x, float) else str(x)
        return ", ".join(f"{k} {one(x)}" for k, x in v.items()) if isinstance(v, dict) else one(v)
    datasets = sorted({r.dataset for r in results})
    origin = [k for k in ("top_k", "depth_threshold") if resolved["sources"].get(k) == "dataset"]
    whence = f" ({' and '.join(o.replace('_', '-').replace('depth-threshold', 'δ') for o in origin)} from the " \
             f"{', '.join(datasets)} defaults)" if origin else ""
    delta = text(resolved["depth_threshold"])
    if resolved["sources"].get("depth_threshold") == "scene":
        scale, value = resolved["unit_scale"], resolved["depth_threshold"]
        metres = f"{value / scale:.4g} m" if not isinstance(scale, dict) and not isinstance(value, dict) else "metres"
        delta = text(value, 4)
        whence += (f" (δ: {metres} in the scene's unit, 1 m = {text(scale, 4)} units, from its median "
                   "camera-to-point distance: docs/capture.md#scene-units)")
    return f"settings: top-k {text(resolved['top_k'])}, δ {delta}{whence}"


def scene_instances(result: SceneResult, class_list: ClassList) -> List[Dict[str, Any]]:
    """One entry per labelled proposal, in proposal order: ``{"id": its index in the proposals file, "label": the
    class name, "label_id": the class's id, "score": the confidence}``."""
    names = class_list.id_to_name
    ids = result.proposal_ids.tolist() if result.proposal_ids is not None else range(int(result.label_ids.numel()))
    return [{"id": int(i), "label": names[int(label)], "label_id": int(label), "score": float(score)}
            for i, label, score in zip(ids, result.label_ids.tolist(), result.scores.tolist())]
