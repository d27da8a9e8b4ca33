"""Labels by cosine similarity, the confidence modes (1.0 by default, softmax, cosine), dropped proposals, and
free-text queries."""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import pytest
import torch
import torch.nn.functional as F

from nvsmask3d.console import UserInputError
from nvsmask3d.features.clip import EncoderProtocol
from nvsmask3d.features.labels import (
    CLIP_LOGIT_SCALE,
    DEFAULT_NEGATIVES,
    classify,
    query,
    query_scores,
    text_features_for_classes,
)
from nvsmask3d.settings.confidence import CONFIDENCE_MODES, DEFAULT_CONFIDENCE, check_confidence


class TableEncoder:
    """Test double: a fixed feature per text (after the template)."""

    random_weights = False
    image_size = (32, 32)

    def __init__(self, table: Dict[str, torch.Tensor]):
        self.table = {k: F.normalize(v.float(), dim=-1) for k, v in table.items()}
        self.calls: List[List[str]] = []

    def cache_key(self) -> Dict[str, str]:
        return {"type": type(self).__name__}

    def encode_prompts(self, batch):  # pragma: no cover - not used here
        raise NotImplementedError

    @property
    def embedding_dim(self) -> int:
        return next(iter(self.table.values())).shape[0]

    def encode_images(self, images):  # pragma: no cover - not used here
        raise NotImplementedError

    def encode_text(self, texts: Sequence[str], template: Optional[str] = None):
        strings = [template.format(t) if template else t for t in texts]
        self.calls.append(strings)
        return torch.stack([self.table[s] for s in strings])


def test_classify_argmax_softmax_and_ids():
    gen = torch.Generator().manual_seed(0)
    text = F.normalize(torch.randn(5, 8, generator=gen), dim=-1)
    feats = F.normalize(text[[2, 0, 4]] + 0.1 * torch.randn(3, 8, generator=gen), dim=-1)
    class_ids = torch.tensor([10, 11, 12, 13, 14])
    res = classify(feats, torch.ones(3, dtype=torch.bool), text, class_ids, confidence="softmax")
    labels, scores, probs = res  # unpacks as a triple
    assert labels.tolist() == [12, 10, 14]
    expected = torch.softmax(CLIP_LOGIT_SCALE * feats @ text.T, dim=-1)
    assert torch.allclose(probs, expected, atol=1e-6)
    assert torch.allclose(scores, expected.max(dim=-1).values, atol=1e-6)
    assert ((scores > 1 / 5) & (scores <= 1)).all()
    assert res.num_excluded == 0 and res.valid.all()
    # a real score: an ambiguous proposal (between two classes) scores lower than a clear one
    amb = F.normalize(text[0] + text[1], dim=-1)[None]
    clear = text[0][None]
    s = classify(torch.cat([amb, clear]), torch.ones(2, dtype=torch.bool), text, class_ids, confidence="softmax").scores
    assert s[0] < s[1]


def test_confidence_one_is_the_default_and_every_mode_labels_alike():
    """The paper's protocol: confidence 1.0 for every labelled prediction (NaN where dropped); the labels and the
    softmax probabilities do not depend on the mode; "cosine" is (1 + cos) / 2 of the chosen class."""
    assert DEFAULT_CONFIDENCE == "one" and CONFIDENCE_MODES == ("one", "softmax", "cosine")
    text = torch.eye(3)
    # chosen cosines 0.8, 1.0 and -0.48 (row 2: every class negative, the least negative wins)
    feats = torch.tensor([[0.6, 0.8, 0.0], [0.0, 0.0, 1.0], [-0.48, -0.64, -0.6], [float("nan")] * 3])
    has = torch.tensor([True, True, True, False])
    ids = torch.tensor([4, 5, 6])
    default = classify(feats, has, text, ids)
    assert default.label_ids.tolist() == [5, 6, 4, -1]
    assert default.scores[:3].tolist() == [1.0, 1.0, 1.0] and torch.isnan(default.scores[3])
    soft = classify(feats, has, text, ids, confidence="softmax")
    cos = classify(feats, has, text, ids, confidence="cosine")
    for other in (soft, cos):
        assert torch.equal(other.label_ids, default.label_ids)
        assert torch.allclose(other.probabilities[:3], default.probabilities[:3])
    expected_soft = torch.softmax(CLIP_LOGIT_SCALE * feats[:3] @ text.T, dim=-1).max(dim=-1).values
    assert torch.allclose(soft.scores[:3], expected_soft, atol=1e-6)
    assert torch.allclose(default.class_probability[:3], expected_soft, atol=1e-6)  # the softmax in every mode
    assert torch.isnan(default.class_probability[3])
    assert torch.allclose(cos.scores[:3], torch.tensor([0.9, 1.0, 0.26]), atol=1e-6)  # (1 + 0.8)/2, 1, (1 - 0.48)/2
    assert torch.isnan(cos.scores[3]) and torch.isnan(soft.scores[3])


def test_unknown_confidence_mode_is_a_user_error():
    assert check_confidence("softmax") == "softmax"
    with pytest.raises(UserInputError, match="one, softmax, cosine"):
        classify(torch.eye(2), torch.ones(2, dtype=torch.bool), torch.eye(2), torch.arange(2), confidence="max")


def test_dropped_proposals_are_minus_one_never_class_zero():
    text = torch.eye(3)
    feats = torch.tensor([[1.0, 0, 0], [float("nan")] * 3, [0, 0, 1.0], [0, 0, 0], [0, 1.0, 0]])
    has = torch.tensor([True, False, True, True, False])  # row 3 claims a feature but is zero; row 4 flagged off
    res = classify(feats, has, text, torch.tensor([0, 1, 2]))
    assert res.label_ids.tolist() == [0, -1, 2, -1, -1]
    assert res.num_excluded == 3
    assert torch.isnan(res.scores[[1, 3, 4]]).all() and torch.isfinite(res.scores[[0, 2]]).all()
    assert torch.isnan(res.probabilities[[1, 3, 4]]).all()


def test_text_features_bare_names_by_default_and_template():
    names = ["chair", "table"]
    table = {n: torch.randn(4) for n in names} | {f"a photo of a {n}.": torch.randn(4) for n in names}
    enc = TableEncoder(table)
    assert isinstance(enc, EncoderProtocol)
    f = text_features_for_classes(enc, names)
    assert enc.calls[-1] == ["chair", "table"]
    assert torch.allclose(f[0], enc.table["chair"])
    text_features_for_classes(enc, names, template="a photo of a {}.")
    assert enc.calls[-1] == ["a photo of a chair.", "a photo of a table."]
    with pytest.raises(UserInputError):
        text_features_for_classes(enc, [])


def test_query_lerf_relevancy_and_ranking():
    d = 6
    basis = torch.eye(d)
    table = {"a red chair": basis[0]} | {n: basis[i + 1] for i, n in enumerate(DEFAULT_NEGATIVES)}
    enc = TableEncoder(table)
    feats = F.normalize(
        torch.stack([
            basis[0] * 0.3 + basis[1],  # mostly "object"
            basis[0] + 0.2 * basis[5],  # the red chair
            basis[0] * 0.7 + basis[2] * 0.7,  # a tie with "things"
            torch.full((d,), float("nan")),  # no feature
        ]),
        dim=-1,
    )
    has = torch.tensor([True, True, True, False])
    ranking = query(feats, has, enc, "a red chair")
    assert [i for i, _ in ranking] == [1, 2, 0]  # proposal 3 is not ranked
    # the score: min over negatives of softmax([s_q, s_n])[0], s = 10·cos
    tf = enc.encode_text(["a red chair", *DEFAULT_NEGATIVES])
    for i, score in ranking:
        cos = feats[i] @ tf.T
        pair = [torch.softmax(10.0 * torch.stack([cos[0], cos[n]]), 0)[0] for n in range(1, 5)]
        assert score == pytest.approx(float(torch.stack(pair).min()), abs=1e-6)
    assert dict(ranking)[2] == pytest.approx(0.5, abs=1e-6)  # as close to the query as to "things"
    assert len(query(feats, has, enc, "a red chair", top_k=1)) == 1
    with pytest.raises(UserInputError):
        query(feats, has, enc, "   ")
    # no negatives: plain cosine
    s = query_scores(feats, has, tf[0], tf[:0])
    assert torch.allclose(s[:3], feats[:3] @ tf[0], atol=1e-6) and torch.isnan(s[3])


def test_classify_checks_shapes():
    with pytest.raises(ValueError):
        classify(torch.zeros(2, 3), torch.ones(2, dtype=torch.bool), torch.zeros(4, 5), torch.arange(4))
    with pytest.raises(ValueError):
        classify(torch.zeros(2, 3), torch.ones(2, dtype=torch.bool), torch.zeros(4, 3), torch.arange(3))


@pytest.mark.parametrize("confidence,score", [("one", 1.0), ("softmax", 0.0), ("cosine", 0.0)])
def test_unseen_class0_keeps_the_proposal_with_the_first_class(confidence, score):
    """--unseen class0 (the authors' code): a proposal without a feature gets the list's first class, confidence
    1 under 'one' and 0 under a ranking confidence; the others keep their labels and scores."""
    from nvsmask3d.features.labels import classify, unseen_as_class0

    text = F.normalize(torch.eye(3), dim=-1)
    feats = torch.tensor([[0.0, 1.0, 0.0], [float("nan")] * 3, [0.0, 0.0, 1.0]])
    has = torch.tensor([True, False, True])
    ids = torch.tensor([5, 9, 12])
    labels, scores, _ = classify(feats, has, text, ids, confidence=confidence)
    assert labels.tolist() == [9, -1, 12]
    new_labels, new_scores = unseen_as_class0(labels, scores, ~has, ids, confidence)
    assert new_labels.tolist() == [9, 5, 12]
    assert new_scores[1].item() == score
    assert torch.equal(new_scores[[0, 2]], scores[[0, 2]])


def test_softmax_confidence_by_hand():
    """f = (0.8, 0.6) against the texts e0, e1 and e0 again: cos = 0.8, 0.6, 0.8. At CLIP's scale 100 the logits are
    80, 60, 80, so p = (1, e^-20, 1) / (2 + e^-20); the label is the first e0 (argmax), its score p0. At
    temperature 1: (e^0.8, e^0.6, e^0.8) / (2 e^0.8 + e^0.6)."""
    import math

    texts = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    feature = torch.tensor([[0.8, 0.6]])
    c = classify(feature, torch.tensor([True]), texts, torch.tensor([7, 8, 9]), confidence="softmax")
    low = math.exp(-20.0)
    assert c.label_ids.tolist() == [7]
    assert c.probabilities[0].tolist() == pytest.approx([1 / (2 + low), low / (2 + low), 1 / (2 + low)], abs=1e-7)
    assert float(c.probabilities[0].sum()) == pytest.approx(1.0, abs=1e-6)
    assert float(c.scores[0]) == pytest.approx(1 / (2 + low), abs=1e-7) == float(c.class_probability[0])
    # two classes, temperature 1: p(e0) = 1 / (1 + e^-0.2) = 0.549834
    c1 = classify(feature, torch.tensor([True]), texts[:2], torch.tensor([0, 1]), temperature=1.0,
                  confidence="softmax")
    assert float(c1.scores[0]) == pytest.approx(1 / (1 + math.exp(-0.2)), abs=1e-6)
    assert float(c1.scores[0]) == pytest.approx(0.549834, abs=1e-6)
    assert float(c1.probabilities[0, 1]) == pytest.approx(1 - 0.549834, abs=1e-6)
