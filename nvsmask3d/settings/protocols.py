"""Named evaluation protocols: each a set of settings, so a number can stand beside the table it is compared with.

A :class:`Protocol` gives a value to every setting an anchor's evaluation fixes (:data:`PROTOCOL_FIELDS`); the
evaluation options leave those fields ``None`` ("the protocol's"), so any option given beside ``--protocol`` wins
and is recorded as an option (:func:`with_protocol`). ``paper`` is the NVSMask3D paper's text and the default.
Values that are the dataset's (top-k and δ of the paper) are :data:`DATASET`, resolved from the scene's profile
afterwards (:mod:`nvsmask3d.settings.run`).

docs/protocols.md shows the same table with the source of every value; a test parses it and compares it with
:data:`PROTOCOLS` entry by entry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Tuple

from nvsmask3d.console import UserInputError

DATASET = "dataset"
"""A protocol value that is the scene's dataset default (its profile's :class:`DatasetDefaults`)."""

PAPER_TRAIN_STEPS = 10000
"""Training steps of the paper (Sec. 4: 10k); a protocol's ``train_steps`` replaces it in the benchmark."""

DEFAULT_PROTOCOL = "paper"
"""The protocol of a run that names none."""


@dataclass(frozen=True)
class Protocol:
    """One named protocol: the value of every setting of :data:`PROTOCOL_FIELDS` it fixes."""

    name: str
    """Its ``--protocol`` name."""
    summary: str
    """What it reproduces, in a few words (``--protocol``'s help)."""
    values: Mapping[str, Any]
    """Evaluation-option field -> its value under this protocol (:data:`DATASET`: the scene's dataset's). A field
    it does not name takes the paper's value."""
    train_steps: Optional[int] = None
    """Training steps the benchmark trains with under this protocol (None: the method's default, the paper's
    10k)."""
    not_offered: Tuple[str, ...] = field(default_factory=tuple)
    """Parts of the anchor that are another method, not a setting of this one (said in the docs and the help)."""


PAPER_VALUES: Mapping[str, Any] = {
    "prompt": "segmented-gaussian",
    "n_interp": 1,
    "top_k": DATASET,
    "depth_threshold": DATASET,
    "fusion": "wfb",
    "multi_level": False,
    "sam": False,
    "template": None,
    "confidence": "one",
    "proposal_score_min": None,
    "proposal_min_points": 0,
    "proposal_nms_iou": None,
    "proposal_max_count": None,
    "proposal_dbscan_eps": None,
    "query_names": "evaluated",
    "view_score": "points",
    "clip_input": "stretch",
    "unseen": "drop",
    "sam_reference_crops": "all",
}
"""The NVSMask3D paper's value of every protocol field (docs/protocols.md gives the section of each)."""

PROTOCOL_FIELDS: Tuple[str, ...] = tuple(PAPER_VALUES)
"""The evaluation options a protocol sets; they default to ``None`` in the options ("the protocol's")."""

PROTOCOLS: Dict[str, Protocol] = {
    "paper": Protocol("paper", "the NVSMask3D paper's text (the default)", PAPER_VALUES),
    "authors": Protocol(
        "authors",
        "what the NVSMask3D authors' released code does where it departs from the paper",
        {**PAPER_VALUES, "prompt": "crop", "unseen": "class0", "sam_reference_crops": "last-k"},
        train_steps=20000,
        not_offered=("ScanNet++ with every COLMAP image and the raw fisheye render_depth/ (a dataparser choice: "
                     "the ScanNet++ dataparser's options, not an evaluation setting)",),
    ),
    "openmask3d": Protocol(
        "openmask3d",
        "OpenMask3D's ScanNet200 evaluation (no novel views, SAM with 3 crop levels, averaged CLIP features)",
        {**PAPER_VALUES, "n_interp": 0, "top_k": 5, "depth_threshold": 0.2, "fusion": "average",
         "multi_level": True, "sam": True, "template": "a {} in a scene", "query_names": "all",
         "proposal_dbscan_eps": 0.95, "view_score": "pixels", "clip_input": "center-crop"},
    ),
    "openyolo3d": Protocol(
        "openyolo3d",
        "Open-YOLO 3D's view selection and proposal filtering, labelled by this method's CLIP prompts",
        {**PAPER_VALUES, "n_interp": 0, "top_k": 40, "depth_threshold": 0.05, "proposal_score_min": 0.04,
         "proposal_nms_iou": 0.6},
        not_offered=("YOLO-World 2D label maps (Open-YOLO 3D labels a mask by the detector's boxes, not CLIP)",
                     "several labels per mask"),
    ),
}
"""Every protocol by name; ``--protocol`` offers these."""


def protocol_names() -> Tuple[str, ...]:
    """The protocols' names, in table order."""
    return tuple(PROTOCOLS)


def get_protocol(name: str) -> Protocol:
    """The protocol ``name``; one line listing the names for another."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise UserInputError(f"--protocol {name!r} is not a protocol (protocols: {', '.join(PROTOCOLS)})") from None


def register_protocol(protocol: Protocol) -> None:
    """Add (or replace) a protocol, e.g. from a plugin; it must name only :data:`PROTOCOL_FIELDS`."""
    unknown = sorted(set(protocol.values) - set(PROTOCOL_FIELDS))
    if unknown:
        raise ValueError(f"protocol {protocol.name}: {', '.join(unknown)} are not protocol settings")
    PROTOCOLS[protocol.name] = protocol


def filled(options: Any) -> Any:
    """``options`` with the protocol's values in every protocol field left ``None`` (:func:`with_protocol`); the
    dataset's values stay ``None``."""
    return with_protocol(options)[0]


def with_protocol(options: Any) -> Tuple[Any, Dict[str, str]]:
    """``options`` (an ``EvalConfig``) with every protocol field left ``None`` set to its protocol's value, and
    where each protocol field's value came from: 'option' (given) or 'protocol'. Fields whose protocol value is
    :data:`DATASET` stay ``None`` for the scene's dataset to fill (source 'dataset')."""
    protocol = get_protocol(options.protocol)
    values = {**PAPER_VALUES, **protocol.values}
    from_protocol: Dict[str, Any] = {}
    sources: Dict[str, str] = {}
    for name in PROTOCOL_FIELDS:
        given = getattr(options, name)
        if given is not None:
            sources[name] = "option"
        elif values[name] == DATASET:
            sources[name] = "dataset"
        else:
            from_protocol[name] = values[name]
            sources[name] = "protocol"
    return dataclasses.replace(options, **from_protocol), sources


def train_steps(protocol: str, steps: Optional[int] = None) -> Tuple[int, str]:
    """(training steps, where the number comes from): ``steps`` when given (``--steps``), else the protocol's, else
    the paper's 10k."""
    if steps is not None:
        return int(steps), "--steps"
    chosen = get_protocol(protocol)
    if chosen.train_steps is not None:
        return chosen.train_steps, f"--protocol {chosen.name}"
    return PAPER_TRAIN_STEPS, "the paper's"
