"""The evaluation options (:class:`EvalConfig`), apart from the labelling in :mod:`nvsmask3d.eval.labelling`: the
commands' command lines are built from them, so this module imports no torch (``nvsmask3d --help`` stays fast)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

from nvsmask3d.settings.confidence import Confidence, check_confidence
from nvsmask3d.settings.prompt_kinds import PromptKind
from nvsmask3d.settings.ranges import check_options
from nvsmask3d.settings.template import check_template


@dataclass
class EvalConfig:
    """Every knob of the evaluation (the paper's ablations); None means the dataset's default."""

    prompt: PromptKind = "segmented-gaussian"
    """Prompt of the interpolated views (reference views always show the dataset image, cropped)."""
    n_interp: int = 1
    """Novel views between consecutive top-k views (0: reference views only, the OpenMask3D-like baseline)."""
    top_k: Optional[int] = None
    """Reference views per proposal (default: the dataset's, from its profile; docs/datasets.md lists them)."""
    alpha: float = 0.5
    """WFB weight of the interpolated views, α in (0, 1]."""
    fusion: Literal["wfb", "average"] = "wfb"
    """Weighted Feature Balancing (the paper) or plain averaging of all view features (ablation)."""
    depth_threshold: Optional[float] = None
    """Visibility depth tolerance in the scene's units, metres for the packaged datasets (default: the dataset's,
    from its profile; docs/datasets.md lists them)."""
    depth_source: Optional[Literal["sensor", "rendered"]] = None
    """Depth for visibility: sensor maps, or rendered from the Gaussians (default: sensor when the dataset has it)."""
    proposals: Literal["file", "gt"] = "file"
    """Proposals from the dataset's proposals file, or the ground-truth instances (oracle upper bound)."""
    proposal_score_min: Optional[float] = None
    """Drop proposals whose score in the proposals file is below this (off: the paper scores every mask; Open-YOLO 3D
    keeps scores >= 0.04)."""
    proposal_min_points: int = 0
    """Drop proposals with fewer points than this (0: keep all)."""
    proposal_nms_iou: Optional[float] = None
    """Greedy mask non-maximum suppression before labelling: drop a proposal whose point IoU with a higher-scoring
    kept one exceeds this (off: the paper; Open-YOLO 3D: 0.6)."""
    multi_level: bool = False
    """OpenMask3D's 3-level crops for the crop prompts."""
    sam: bool = False
    """Refine reference-view masks with SAM (pip install nvsmask3d[sam]), then 3-level crops (the paper's +SAM rows)."""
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
    """Text template for the class names, e.g. 'a photo of a {}.' (default: the bare names, as the paper)."""
    confidence: Confidence = "one"
    """Confidence written for each prediction. 'one' (the paper's protocol): 1.0 for every prediction, as the
    authors and OpenMask3D write it, so AP ranks the predictions by file order and the ScanNet script's ties.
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
    view_score: Literal["points", "pixels"] = "points"
    """What ranks a proposal's candidate views: 'points', the number of its points a camera sees (the paper), or
    'pixels', the number of distinct image pixels those points fall in (OpenMask3D; points sharing a pixel count
    once)."""
    clip_input: Literal["stretch", "center-crop"] = "stretch"
    """How a prompt crop becomes CLIP's square input: 'stretch' the whole crop to the square (ours: nothing of an
    elongated object is cut), or 'center-crop' its centred square of side min(w, h), as CLIP's own preprocess
    (resize the shorter side, centre crop) that OpenMask3D uses (docs/method.md#prompts)."""
    unseen: Literal["drop", "class0"] = "drop"
    """A proposal with no usable view: 'drop' it (ours: counted as dropped, never given a class), or give it the
    first class of the queried list with confidence 1 ('one') or 0 (ranking confidences), as the authors' code
    does (it then counts in AP as a prediction)."""
    sam_reference_crops: Literal["all", "last-k"] = "all"
    """With --sam, which reference crops WFB weighs as reference views: 'all' (the paper: every level of the k
    reference views, one view each), or 'last-k', as the authors' code: of the 3k level crops (in frame order,
    then level) only the last k get the reference weight 1, the others the interpolated weight α/N_interp, each
    crop a term of its own."""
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
        check_options(self)  # the flags omit the settings' prefix (--n-interp), as every command declares them
        check_confidence(self.confidence)
        check_template(self.template)  # here, so every command and the viewer refuse it before any work
