"""The evaluation options (:class:`EvalConfig`), apart from the labelling in :mod:`nvsmask3d.eval.labelling`: the
commands' command lines are built from them, so this module imports no torch (``nvsmask3d --help`` stays fast)."""

from __future__ import annotations

import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from nvsmask3d.console import UserInputError
from nvsmask3d.settings.confidence import Confidence, check_confidence
from nvsmask3d.settings.headline import Headline, check_headline
from nvsmask3d.settings.prompt_kinds import PromptKind
from nvsmask3d.settings.protocols import filled, get_protocol, protocol_names
from nvsmask3d.settings.ranges import check_options
from nvsmask3d.settings.template import check_template


def _choices(literal: object) -> str:
    """``{a,b,c}``: the metavar of an option left None for its protocol (tyro would list None as a choice)."""
    return "{" + ",".join(map(str, typing.get_args(literal))) + "}"



@dataclass
class EvalConfig:
    """Every knob of the evaluation (the paper's ablations). A field left None takes its value from the protocol
    (``--protocol``, docs/protocols.md; the paper's by default) and, where the protocol leaves it to the dataset
    (top-k, δ), from the scene's dataset profile; :func:`~nvsmask3d.settings.run.resolve_run_settings` resolves
    them all."""

    protocol: Annotated[str, tyro.conf.arg(metavar="{" + ",".join(protocol_names()) + "}")] = "paper"
    """Named evaluation protocol whose settings fill every option not given: paper (the NVSMask3D paper's text),
    authors (the authors' released code), openmask3d (OpenMask3D's ScanNet200 evaluation), openyolo3d (Open-YOLO
    3D's view selection and proposal filters); docs/protocols.md tabulates them."""
    prompt: Annotated[Optional[PromptKind], tyro.conf.arg(metavar=_choices(PromptKind))] = None
    """Prompt of the interpolated views (reference views always show the dataset image, cropped) (default: the
    protocol's; paper: segmented-gaussian)."""
    n_interp: Optional[int] = None
    """Novel views between consecutive top-k views, 0 for reference views only (default: the protocol's; paper:
    1)."""
    top_k: Optional[int] = None
    """Reference views per proposal (default: the protocol's; paper: the dataset's, from its profile;
    docs/datasets.md lists them)."""
    alpha: float = 0.5
    """WFB weight of the interpolated views, α in (0, 1]."""
    fusion: Annotated[Optional[Literal["wfb", "average"]], tyro.conf.arg(metavar="{wfb,average}")] = None
    """Weighted Feature Balancing or plain averaging of all view features (default: the protocol's; paper:
    wfb)."""
    depth_threshold: Optional[float] = None
    """Visibility depth tolerance in the scene's units (default: the protocol's; paper: the dataset's, from its
    profile; docs/datasets.md lists them; both in metres, and for a scene whose unit is not metres, a COLMAP
    capture, scaled to it: 0.05 m × its median camera-to-point distance / 3 m, recorded with source 'scene';
    docs/capture.md#scene-units). Given, it is used as is, in the scene's unit."""
    depth_source: Optional[Literal["sensor", "rendered"]] = None
    """Depth for visibility: sensor maps, or rendered from the Gaussians (default: sensor when the dataset has it)."""
    proposals: Literal["file", "gt"] = "file"
    """Proposals from the dataset's proposals file, or the ground-truth instances (oracle upper bound)."""
    proposal_score_min: Optional[float] = None
    """Drop proposals whose score in the proposals file is below this (default: the protocol's; paper: off, every
    mask is scored; openyolo3d: 0.04; 0 turns it off)."""
    proposal_min_points: Optional[int] = None
    """Drop proposals with fewer points than this (default: the protocol's; paper: 0, keep all)."""
    proposal_nms_iou: Optional[float] = None
    """Greedy mask non-maximum suppression before labelling: drop a proposal whose point IoU with a higher-scoring
    kept one exceeds this (default: the protocol's; paper: off; openyolo3d: 0.6; 1 turns it off)."""
    proposal_max_count: Optional[int] = None
    """Keep at most this many proposals, the highest-scoring, after the other proposal filters (default: the
    protocol's; paper: off, every one)."""
    proposal_dbscan_eps: Optional[float] = None
    """Split each proposal into its spatial clusters (DBSCAN of radius EPS in the scene's units, min_samples 1, on
    the mask's points), each cluster a proposal with the mask's score; applied before the other proposal filters
    (default: the protocol's; paper: off; openmask3d: 0.95; 0 turns it off)."""
    multi_level: Annotated[Optional[bool], tyro.conf.arg(metavar="{True,False}")] = None
    """OpenMask3D's 3-level crops for the crop prompts (default: the protocol's; paper: False; openmask3d:
    True)."""
    sam: Annotated[Optional[bool], tyro.conf.arg(metavar="{True,False}")] = None
    """Refine reference-view masks with SAM (pip install nvsmask3d[sam]; needs --sam-checkpoint), then 3-level
    crops (the paper's +SAM rows) (default: the protocol's; paper: False; openmask3d: True)."""
    sam_checkpoint: Optional[Path] = None
    """SAM weights file (e.g. sam_vit_h_4b8939.pth); needed with --sam."""
    sam_model_type: Literal["vit_h", "vit_l", "vit_b"] = "vit_h"
    """SAM architecture of --sam-checkpoint."""
    sam_rounds: int = 10
    """SAM rounds of fresh random points per reference view, the best-scoring mask kept. The paper's authors and
    OpenMask3D use 10; fewer are cheaper and noisier (docs/method.md#sam)."""
    sam_points_per_round: int = 5
    """Positive points sampled from the projected 3D mask per SAM round. The paper: 5 ("five sampled points");
    more points pin SAM to the whole object at the price of points on its borders (docs/method.md#sam)."""
    vocabulary: Optional[str] = None
    """Label with your own class names instead of the dataset's list: "chair, lamp, potted plant" or a file with
    one name per line. AP is computed only when the scenes have ground truth and every name is one of its classes;
    otherwise the labels and scores are written without AP."""
    template: Optional[str] = None
    """Text template for the class names, e.g. 'a photo of a {}.' (default: the protocol's; paper: the bare names;
    openmask3d: 'a {} in a scene'; '{}' gives the bare names under any protocol)."""
    query_names: Annotated[Optional[Literal["evaluated", "all"]], tyro.conf.arg(metavar="{evaluated,all}")] = None
    """Which class names are queried: 'evaluated' (the classes AP scores) or 'all' (every name of the class list;
    a proposal labelled with a class AP does not score, e.g. ScanNet200's wall and floor, is dropped, as
    OpenMask3D does) (default: the protocol's; paper: evaluated)."""
    confidence: Annotated[Optional[Confidence], tyro.conf.arg(metavar=_choices(Confidence))] = None
    """Confidence written for each prediction (default: the protocol's where AP is computed, paper: one; softmax
    where it is not: no ground truth, or a --vocabulary it cannot score). 'one' (the paper's
    protocol): 1.0 for every prediction, as the authors and OpenMask3D write it, so AP ranks the predictions by
    file order and the ScanNet script's ties.
    'softmax': softmax(100·cos) of the chosen class; 'cosine': (1 + cos) / 2 of it. Either ranks predictions
    inside each class, which changes every AP number (usually up) and makes them incomparable with the paper's
    Table 1 (docs/method.md#evaluation-protocol, #departures)."""
    drop_occluded_views: bool = False
    """Cut interpolated views' masks by an occlusion test against the full-scene render and drop those left with
    fewer than --min-mask-pixels pixels (counted). The paper keeps every interpolated view whose object renders at
    all ("only the projected 3D masks"; a segmented-Gaussian render shows the object whatever stands in front of
    it); dropping removes views where the object is hidden or tiny, at the price of fewer views and the
    full-scene renders (docs/method.md#prompts, #departures)."""
    min_mask_pixels: int = 10
    """Fewest object pixels that keep a view: always for reference views, and for interpolated views with
    --drop-occluded-views (without it one rendered pixel keeps an interpolated view, the paper's protocol). The
    reference-view rule is ours: a crop of a few pixels gives CLIP nothing to recognise (docs/method.md#prompts)."""
    headline: Optional[Headline] = None
    """Which AP leads results.json's top level and the printed table: 'scene-mean' (the mean of the per-scene APs)
    or 'pooled' (all scenes in one precision-recall curve, ScanNet's benchmark). Both are always reported; default:
    the dataset's (pooled on ScanNet and ScanNet200, scene mean elsewhere; docs/evaluation.md)."""
    view_score: Annotated[Optional[Literal["points", "pixels"]], tyro.conf.arg(metavar="{points,pixels}")] = None
    """What ranks a proposal's candidate views: 'points', the number of its points a camera sees, or 'pixels', the
    number of distinct image pixels those points fall in (points sharing a pixel count once) (default: the
    protocol's; paper: points; openmask3d: pixels)."""
    clip_input: Annotated[Optional[Literal["stretch", "center-crop"]],
                          tyro.conf.arg(metavar="{stretch,center-crop}")] = None
    """How a prompt crop becomes CLIP's square input: 'stretch' the whole crop to the square (nothing of an
    elongated object is cut), or 'center-crop' its centred square of side min(w, h), as CLIP's own preprocess
    (resize the shorter side, centre crop) (default: the protocol's; paper: stretch; openmask3d: center-crop;
    docs/method.md#prompts)."""
    unseen: Annotated[Optional[Literal["drop", "class0"]], tyro.conf.arg(metavar="{drop,class0}")] = None
    """A proposal with no usable view: 'drop' it (counted as dropped, never given a class), or give it the first
    class of the queried list with confidence 1 ('one') or 0 (ranking confidences), so it counts in AP as a
    prediction (default: the protocol's; paper: drop; authors: class0)."""
    sam_reference_crops: Annotated[Optional[Literal["all", "last-k"]], tyro.conf.arg(metavar="{all,last-k}")] = None
    """With SAM, which reference crops WFB weighs as reference views: 'all' (every level of the k reference
    views, one view each), or 'last-k': of the 3k level crops (in frame order, then level) only the last k get
    the reference weight 1, the others the interpolated weight α/N_interp, each crop a term of its own (default:
    the protocol's; paper: all; authors: last-k)."""
    use_cache: bool = True
    """Reuse cached prompt features when the configuration and the input files that made them are unchanged."""
    hash_inputs: bool = False
    """Key the feature cache by the SHA-256 of every input file (checkpoint, images, depth, points, proposals)
    instead of their size and modification time (slower; for files rewritten with preserved timestamps)."""
    batched: bool = True
    """The optimised prompt path: several proposals at once, occlusion renders only in the objects' windows
    (--no-batched: one proposal at a time with full-frame renders, the straightforward path; the same prompts,
    slower)."""

    def validate(self) -> None:
        """One line for an option out of its range (the table of :mod:`nvsmask3d.settings.ranges`) or an unknown
        confidence."""
        get_protocol(self.protocol)
        check_options(self)  # the flags omit the settings' prefix (--n-interp), as every command declares them
        if self.confidence is not None:
            check_confidence(self.confidence)
        if self.sam_checkpoint is None and filled(self).sam:
            given = "--sam True" if self.sam else f"--protocol {self.protocol}"
            raise UserInputError(f"{given} refines the reference views with SAM, which needs its weights: pass "
                                 "--sam-checkpoint FILE (e.g. sam_vit_h_4b8939.pth), or --sam False to run without")
        check_template(self.template)  # here, so every command and the viewer refuse it before any work
        check_headline(self.headline)
