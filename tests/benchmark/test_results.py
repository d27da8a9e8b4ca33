"""A configuration's saved predictions round-trip."""

from __future__ import annotations

from pathlib import Path

import torch

from nvsmask3d.benchmark.results import load_predictions, save_predictions
from nvsmask3d.eval.labelling import SceneResult


def test_predictions_round_trip(tmp_path: Path) -> None:
    gen = torch.Generator().manual_seed(0)
    masks = torch.rand(5, 300, generator=gen) > 0.7
    masks[2] = False  # an empty mask survives too
    gt = tmp_path / "gt.txt"
    gt.write_text("\n".join(str(v) for v in (torch.arange(300) % 3 * 1000 + 20001).tolist()) + "\n")
    result = SceneResult("s", "replica", masks, torch.tensor([3, 5, 7, 9, 11]), torch.rand(5, generator=gen), 6, 1,
                         None, None)
    save_predictions(tmp_path / "p.pt", result, str(gt), 300)
    back = load_predictions(tmp_path / "p.pt")
    assert torch.equal(back.masks, masks) and torch.equal(back.label_ids, result.label_ids)
    assert torch.equal(back.scores, result.scores) and back.name == "s" and back.dataset == "replica"
    assert back.gt_ids.shape == (300,) and int(back.gt_ids[4]) == 21001
    assert {p.name for p in tmp_path.iterdir()} == {"gt.txt", "p.pt"}  # no temporary file left
