"""Open-vocabulary labels of fused proposal features, and free-text retrieval.

Decisions:
    * Class texts are the bare class names by default (the paper; docs/method.md#labels); ``template`` (e.g.
      ``"a photo of a {}."``) is an option.
    * Label = argmax over classes of cos(F, text).
    * Confidence of each prediction (``confidence``, see docs/method.md#evaluation-protocol), computed here only:
      ``"one"`` (default, the paper's protocol): 1.0 for every prediction, as the authors and OpenMask3D write
      it; the benchmark's AP then ranks the predictions by their order alone (every prediction shares one
      score threshold; a ground-truth instance takes the first matching prediction of the file).
      ``"softmax"``: the softmax over classes of ``temperature``·cos at the argmax; temperature 100 is CLIP's
      logit scale (OpenAI's trained ``logit_scale`` saturates at ln 100, so 100·cos are the logits CLIP itself
      turns into zero-shot class probabilities): a real score in (1/T, 1], higher when the class is
      unambiguous. ``"cosine"``: (1 + cos) / 2 of the chosen class, the cosine's ranking in [0, 1] (the range
      the ScanNet++ submission checker accepts). The softmax probabilities are returned in every mode
      (:attr:`Classification.probabilities`, :attr:`Classification.class_probability`).
    * Proposals without a feature (``has_features`` False, or a non-finite / zero row) are dropped: label −1,
      score and probabilities NaN, and counted in :attr:`Classification.num_excluded`. Never class 0.
    * Free-text query (LERF-style relevancy, the negatives of the authors' viewer): with s = temperature·cos,
      the score of proposal m is min over negatives n of the pairwise softmax
      exp(s_q) / (exp(s_q) + exp(s_n)), i.e. the query's probability against its most competitive negative.
      Temperature 10 by default (LERF's); proposals without features are left out of the ranking.
"""

from __future__ import annotations

from typing import List, NamedTuple, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.console import UserInputError
from nvsmask3d.settings.confidence import DEFAULT_CONFIDENCE, Confidence, check_confidence

#: CLIP's logit scale (exp of OpenAI's clamped ``logit_scale``), the default classification temperature.
CLIP_LOGIT_SCALE = 100.0
#: LERF's relevancy temperature, the default for free-text queries.
QUERY_TEMPERATURE = 10.0
DEFAULT_NEGATIVES: Tuple[str, ...] = ("object", "things", "stuff", "texture")

class Classification(NamedTuple):
    """Labels of M proposals over T class texts (unpacks as ``label_ids, scores, probabilities``)."""

    label_ids: Int[Tensor, " m"]
    """Class id (from ``class_ids``) per proposal; −1 where the proposal was dropped."""
    scores: Float[Tensor, " m"]
    """Confidence of each prediction in the requested :data:`Confidence` mode; NaN where dropped."""
    probabilities: Float[Tensor, "m t"]
    """Softmax over the T class texts of temperature·cos (in every confidence mode); NaN rows where dropped."""

    @property
    def class_probability(self) -> Float[Tensor, " m"]:
        """Softmax probability of the chosen class (the ``"softmax"`` confidence); NaN where dropped."""
        if self.probabilities.shape[1] == 0:
            return torch.full_like(self.scores, float("nan"))
        return self.probabilities.max(dim=-1).values

    @property
    def valid(self) -> Bool[Tensor, " m"]:
        """Proposals that got a label."""
        return self.label_ids >= 0

    @property
    def num_excluded(self) -> int:
        """Proposals dropped for having no usable feature."""
        return int((self.label_ids < 0).sum())


def _usable(features: Tensor, has_features: Tensor) -> Tensor:
    finite = torch.isfinite(features).all(dim=-1)
    nonzero = features.abs().sum(dim=-1) > 0
    return has_features.to(features.device, torch.bool) & finite & nonzero


def cosine(features: Float[Tensor, "m d"], text_features: Float[Tensor, "t d"]) -> Float[Tensor, "m t"]:
    """Cosine similarity of every row with every text (both re-normalised, float32, on the features' device)."""
    a = F.normalize(features.float(), dim=-1)
    b = F.normalize(text_features.to(features.device).float(), dim=-1)
    return a @ b.T


def confidence_scores(
    cos_best: Float[Tensor, " m"], probability_best: Float[Tensor, " m"], confidence: Confidence
) -> Float[Tensor, " m"]:
    """The confidence of each prediction from its chosen class's cosine and softmax probability.

    ``"one"``: 1.0; ``"softmax"``: the probability; ``"cosine"``: (1 + cos) / 2 (docs/method.md#labels)."""
    check_confidence(confidence)
    if confidence == "one":
        return torch.ones_like(probability_best)
    if confidence == "softmax":
        return probability_best
    return 0.5 * (1.0 + cos_best)


def classify(
    features: Float[Tensor, "m d"],
    has_features: Bool[Tensor, " m"],
    text_features: Float[Tensor, "t d"],
    class_ids: Int[Tensor, " t"],
    temperature: float = CLIP_LOGIT_SCALE,
    confidence: Confidence = DEFAULT_CONFIDENCE,
) -> Classification:
    """Label every proposal by the nearest class text (cosine), with a confidence of the chosen ``confidence`` mode.

    Args:
        features: [M, D] fused features (NaN rows allowed where ``has_features`` is False).
        has_features: [M] which rows are real features.
        text_features: [T, D] class text features.
        class_ids: [T] the class id of every text row (the benchmark's label ids).
        temperature: logits are temperature·cos (default 100, CLIP's logit scale).
        confidence: ``"one"`` (default: 1.0 for every prediction, the paper's protocol), ``"softmax"``
            (softmax(temperature·cos) of the chosen class) or ``"cosine"`` ((1 + cos) / 2 of the chosen class).

    Returns:
        :class:`Classification` (label −1, NaN score for dropped proposals).
    """
    check_confidence(confidence)
    if features.ndim != 2 or text_features.ndim != 2 or features.shape[1] != text_features.shape[1]:
        raise ValueError(f"features {tuple(features.shape)} and text features {tuple(text_features.shape)} must be [*, D]")
    m, t = features.shape[0], text_features.shape[0]
    class_ids = torch.as_tensor(class_ids, dtype=torch.long, device=features.device)
    if class_ids.shape != (t,):
        raise ValueError(f"class_ids must be [{t}], got {tuple(class_ids.shape)}")
    if has_features.shape != (m,):
        raise ValueError(f"has_features must be [{m}], got {tuple(has_features.shape)}")
    if t == 0:
        raise ValueError("no class texts to classify against")
    usable = _usable(features, has_features)
    safe = torch.where(usable[:, None], features.float(), torch.ones_like(features, dtype=torch.float32))
    cos = cosine(safe, text_features)
    probs = torch.softmax(float(temperature) * cos, dim=-1)
    best = cos.argmax(dim=-1)
    scores = confidence_scores(cos.gather(1, best[:, None])[:, 0], probs.gather(1, best[:, None])[:, 0], confidence)
    labels = torch.where(usable, class_ids[best], torch.full_like(best, -1))
    nan = torch.tensor(float("nan"), device=features.device)
    scores = torch.where(usable, scores, nan)
    probs = torch.where(usable[:, None], probs, nan)
    return Classification(label_ids=labels, scores=scores, probabilities=probs)


def text_features_for_classes(encoder, class_names: Sequence[str], template: Optional[str] = None) -> Float[Tensor, "t d"]:
    """Text features of the class names: bare names by default (the paper), or ``template.format(name)``."""
    names = list(class_names)
    if not names:
        raise UserInputError("no class names to encode")
    return encoder.encode_text(names, template=template)


def query_scores(
    features: Float[Tensor, "m d"],
    has_features: Bool[Tensor, " m"],
    query_feature: Float[Tensor, " d"],
    negative_features: Float[Tensor, "n d"],
    temperature: float = QUERY_TEMPERATURE,
) -> Float[Tensor, " m"]:
    """LERF-style relevancy per proposal: min over negatives of softmax([s_q, s_n])[0], s = temperature·cos.
    NaN where the proposal has no feature. Without negatives the score is the plain cosine (nothing to compare
    against)."""
    usable = _usable(features, has_features)
    safe = torch.where(usable[:, None], features.float(), torch.ones_like(features, dtype=torch.float32))
    s_q = cosine(safe, query_feature.reshape(1, -1))[:, 0]
    if negative_features.shape[0] == 0:
        score = s_q
    else:
        s_n = cosine(safe, negative_features)
        # softmax([a, b])[0] = sigmoid(a − b)
        score = torch.sigmoid(float(temperature) * (s_q[:, None] - s_n)).min(dim=-1).values
    return torch.where(usable, score, torch.tensor(float("nan"), device=score.device))


def query(
    features: Float[Tensor, "m d"],
    has_features: Bool[Tensor, " m"],
    encoder,
    text: str,
    negatives: Sequence[str] = DEFAULT_NEGATIVES,
    temperature: float = QUERY_TEMPERATURE,
    top_k: Optional[int] = None,
) -> List[Tuple[int, float]]:
    """Proposals ranked by relevancy to a free-text query (best first), as (proposal index, score) pairs.

    Score: :func:`query_scores` (LERF-style: the query's pairwise softmax probability against each negative,
    minimum over negatives; in (0, 1), 0.5 = no better than the best negative). Proposals without features are
    not ranked. ``top_k`` keeps the best k.
    """
    if not text.strip():
        raise UserInputError("the query text is empty: pass --text 'a description'")
    texts = [text] + list(negatives)
    tf = encoder.encode_text(texts)
    scores = query_scores(features, has_features, tf[0], tf[1:], temperature=temperature)
    ok = torch.nonzero(torch.isfinite(scores), as_tuple=False)[:, 0]
    order = ok[torch.argsort(scores[ok], descending=True, stable=True)]
    if top_k is not None:
        order = order[: max(0, int(top_k))]
    return [(int(i), float(scores[i])) for i in order.tolist()]


def unseen_as_class0(labels: Int[Tensor, " m"], scores: Float[Tensor, " m"], unseen: Bool[Tensor, " m"],
                     class_ids: Int[Tensor, " t"], confidence: Confidence) -> Tuple[Tensor, Tensor]:
    """The authors' rule for proposals without a usable view: the first class of the queried list, confidence 1.0
    under 'one' (as they write every confidence) and 0.0 under a ranking confidence (no feature to score, so they
    rank last).

    Args:
        labels: [M] label ids of :func:`classify` (−1 where dropped).
        scores: [M] its confidences.
        unseen: [M] bool, the proposals without a fused feature.
        class_ids: [C] label ids of the queried classes, in list order.
        confidence: the confidence scheme.

    Returns:
        (labels [M], scores [M]) with the unseen proposals' entries replaced.
    """
    unseen = unseen.to(labels.device)
    first = torch.as_tensor(class_ids[0], dtype=labels.dtype, device=labels.device)
    value = torch.tensor(1.0 if confidence == "one" else 0.0, dtype=scores.dtype, device=scores.device)
    return torch.where(unseen, first, labels), torch.where(unseen.to(scores.device), value, scores)
