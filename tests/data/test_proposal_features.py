"""Exported proposal features: written and read back exactly; every kind of foreign or edited file is one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nvsmask3d.console import UserInputError
from nvsmask3d.data.ownership import FEATURES, owner_kind
from nvsmask3d.data.proposal_features import clip_mismatch, features_paths, read_scene_features, write_scene_features
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.identity import clip_weights_identity

FIX = "pass a <scene>_features.npy that nvsmask3d eval --export-features wrote"
WEIGHTS = clip_weights_identity(ClipConfig(model="tiny", pretrained=None, seed=3))


def _write(folder: Path) -> np.ndarray:
    features = np.array([[0.6, 0.8, 0.0], [np.nan, np.nan, np.nan], [0.0, 0.0, 1.0]], dtype=np.float32)
    write_scene_features(folder, "room", features, np.array([True, False, True]), np.array([4, 7, 9]),
                         np.array([10, 3, 5]), np.array([2, 0, 1]), np.array([1, 0, 0]), num_points=20,
                         clip={"weights": WEIGHTS, "identity": {"model": "tiny"}}, settings={"top_k": 3})
    return features


def test_round_trip_and_the_folder_is_marked(tmp_path: Path) -> None:
    _write(tmp_path / "f")
    npy, meta = features_paths(tmp_path / "f", "room")
    assert owner_kind(tmp_path / "f") == FEATURES
    for path in (npy, meta):
        got = read_scene_features(path)
        assert got.features.dtype == np.float32 and got.features.tolist() == [[0.6000000238418579, 0.800000011920929,
                                                                                0.0], [0, 0, 0], [0, 0, 1]]
        assert got.proposal_ids.tolist() == [4, 7, 9] and got.has_feature.tolist() == [True, False, True]
        assert got.points.tolist() == [10, 3, 5] and got.reference_views.tolist() == [2, 0, 1]
        assert got.interpolated_views.tolist() == [1, 0, 0] and got.num_points == 20 and got.scene == "room"
        assert got.clip["weights"] == WEIGHTS and got.settings == {"top_k": 3} and got.path == npy


def _refused(path: Path, why: str) -> None:
    with pytest.raises(UserInputError) as err:
        read_scene_features(path)
    assert str(err.value) == f"--features {path}: {why}; {FIX}"


def test_foreign_or_edited_files_are_one_line(tmp_path: Path) -> None:
    _write(tmp_path)
    npy, meta = features_paths(tmp_path, "room")
    record = json.loads(meta.read_text())
    _refused(tmp_path / "other_features.npy", f"{tmp_path / 'other_features.npy'} not found")
    # another array under the same JSON (an object array is never unpickled)
    np.save(npy, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _refused(npy, "Object arrays cannot be loaded when allow_pickle=False")
    for array in (np.zeros((3, 3), dtype=np.float64), np.full((3, 3), np.nan, dtype=np.float32),
                  np.zeros((2, 3), dtype=np.float32)):
        np.save(npy, array)
        _refused(npy, "its content is not what its JSON records (another export's, or edited since)")
    # a JSON edited to match an array it does not describe
    for array, why in ((np.zeros((3, 3), dtype=np.float64), "a float64 array of shape (3, 3), not [P, D] float32"),
                       (np.full((3, 3), np.inf, dtype=np.float32), "non-finite features"),
                       (np.zeros((2, 3), dtype=np.float32), "shape [2, 3], its JSON says [3, 3]"),
                       (np.ones((3, 3), dtype=np.float32) / 3 ** 0.5,
                        "rows with a feature must have unit norm and rows without one be zero")):
        np.save(npy, array)
        import hashlib

        meta.write_text(json.dumps({**record, "sha256": hashlib.sha256(npy.read_bytes()).hexdigest()}))
        _refused(npy, why)
    _write(tmp_path)
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "proposal_ids": [4, 4, 9]}))
    _refused(npy, "proposal_ids repeat an id")
    meta.write_text("{")
    _refused(npy, "Expecting property name enclosed in double quotes: line 1 column 2 (char 1)")


def test_another_clip_is_named_in_words() -> None:
    assert clip_mismatch(WEIGHTS, dict(WEIGHTS)) is None
    other = clip_weights_identity(ClipConfig(model="ViT-B-32", pretrained="openai"))
    assert clip_mismatch(WEIGHTS, other) == ("made with CLIP tiny random weights (seed 3), not with ViT-B-32 "
                                                 "openai, which the --clip.* options name")
    seed = clip_weights_identity(ClipConfig(model="tiny", pretrained=None, seed=4))
    assert clip_mismatch(WEIGHTS, seed) == ("made with CLIP tiny random weights (seed 3), not with tiny random "
                                            "weights (seed 4), which the --clip.* options name")
