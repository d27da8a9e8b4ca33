"""The confidence modes of the predictions (:mod:`nvsmask3d.features.labels` computes them), apart so that the
options that name one (``EvalConfig.confidence``) import no torch."""

from __future__ import annotations

from typing import Literal, Tuple, get_args

from nvsmask3d.console import UserInputError

Confidence = Literal["one", "softmax", "cosine"]
"""How a prediction's confidence is computed: ``"one"`` 1.0 for every prediction (the paper, the authors and
OpenMask3D), ``"softmax"`` softmax(temperature·cos) of the chosen class, ``"cosine"`` (1 + cos) / 2 of the chosen
class (docs/method.md#labels)."""
CONFIDENCE_MODES: Tuple[str, ...] = get_args(Confidence)
"""The values of :data:`Confidence`, the paper's first."""
DEFAULT_CONFIDENCE: Confidence = "one"
"""The paper's protocol (docs/method.md#evaluation-protocol)."""
UNSCORED_CONFIDENCE: Confidence = "softmax"
"""The confidence of scenes no AP is computed for (no ground truth, or a vocabulary it cannot score) when
``--confidence`` is not given: CLIP's probability of the chosen class among the queried names
(docs/evaluation.md#answers-without-ground-truth)."""


def check_confidence(confidence: str) -> Confidence:
    """``confidence`` if it is one of :data:`CONFIDENCE_MODES`, else a one-line :class:`UserInputError`."""
    if confidence not in CONFIDENCE_MODES:
        raise UserInputError(f"confidence must be one of {', '.join(CONFIDENCE_MODES)}, got {confidence!r}")
    return confidence  # type: ignore[return-value]
