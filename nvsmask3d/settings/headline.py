"""Which AP leads a report: the one each dataset's literature uses (:data:`Headline`, :func:`leading_headline`).

Two numbers summarise several scenes (:func:`nvsmask3d.eval.ap.evaluate_instances`): the mean over scenes of the
per-scene AP (what the NVSMask3D paper reports on Replica and ScanNet++: "averages across different scenes at the
scene level") and the AP of all scenes pooled into one precision-recall curve per class (ScanNet's benchmark script,
as OpenMask3D and Open-YOLO 3D report ScanNet and ScanNet200). Both are always reported; the dataset profile names
the one its literature uses, and ``--headline`` overrides it.
"""

from __future__ import annotations

from typing import Iterable, Literal, Mapping, Optional, Tuple, get_args

from nvsmask3d.console import UserInputError

Headline = Literal["scene-mean", "pooled"]
"""'scene-mean': the mean of the per-scene APs; 'pooled': all scenes in one precision-recall curve per class."""

HEADLINES: Tuple[str, ...] = get_args(Headline)
"""The headline names, as ``--headline`` takes them."""

DEFAULT_HEADLINE: Headline = "scene-mean"
"""The headline of a dataset profile that names none (a plugin's), and of a report whose scenes disagree."""

RESULT_KEYS: Mapping[str, str] = {"scene-mean": "scene_mean", "pooled": "pooled"}
"""Headline → the block of the scores (and of results.json's ``results``) that holds its AP / AP50 / AP25."""

DESCRIPTIONS: Mapping[str, str] = {
    "scene-mean": "the mean over scenes of the per-scene AP (the NVSMask3D paper's, on Replica and ScanNet++)",
    "pooled": "all scenes pooled into one precision-recall curve per class (ScanNet's benchmark script, as "
              "OpenMask3D and Open-YOLO 3D report ScanNet and ScanNet200)",
}
"""One phrase per headline for reports and tables."""

MIXED_NOTE = "the scenes or configurations name different headlines, so the scene mean leads"
"""Said (results.json, the printed table) when scenes of different headlines are scored together."""

LABELS: Mapping[str, str] = {"scene-mean": "scene mean", "pooled": "pooled"}
"""Short names for table columns and printed rows."""


def check_headline(value: Optional[str], where: str = "--headline") -> None:
    """One ``UserInputError`` line naming the choices for a value that is not a headline (None: the dataset's,
    accepted)."""
    if value is not None and value not in HEADLINES:
        raise UserInputError(f"{where} must be one of {', '.join(HEADLINES)}, got {value!r}")


def leading_headline(headlines: Iterable[str]) -> Tuple[Headline, bool]:
    """(the headline a report of scenes with these headlines leads with, whether they disagreed).

    One headline for every scene: that one. Scenes of different headlines (or none): :data:`DEFAULT_HEADLINE`, the
    scene mean, and ``True`` so the report can say so.
    """
    distinct = set(headlines)
    if len(distinct) == 1:
        value = distinct.pop()
        check_headline(value, "headline")
        return value, False  # type: ignore[return-value]
    return DEFAULT_HEADLINE, len(distinct) > 1


def headline_line(headline: str, mixed: bool = False) -> str:
    """results.json's top-level ``headline``: which block leads and what each block is."""
    lead = RESULT_KEYS[headline]
    other = next(h for h in HEADLINES if h != headline)
    text = (f"{headline}: results.AP / AP50 / AP25 are results.{lead}, {DESCRIPTIONS[headline]}; "
            f"results.{RESULT_KEYS[other]}: {DESCRIPTIONS[other]}")
    if mixed:
        text += f"; {MIXED_NOTE}"
    return text
