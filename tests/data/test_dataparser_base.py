"""The dataparsers' shared pose check and splits (nvsmask3d.datasets.base)."""

from __future__ import annotations

import numpy as np
import pytest

from nvsmask3d.console import UserInputError
from nvsmask3d.datasets.base import RIGID_TOLERANCE, rigid_poses, split_positions, valid_poses


def _turn(angle: float) -> np.ndarray:
    c2w = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    c2w[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    c2w[:3, 3] = [1.0, -2.0, 0.5]
    return c2w


def test_rigid_poses_tolerance():
    assert RIGID_TOLERANCE == 1e-4
    poses = np.stack([_turn(0.1 * k) for k in range(7)])
    # scale s: RᵀR - I = (s² - 1)·I and det = s³, so s = 1 + 3e-5 gives 6e-5 and 9e-5 (kept) and s = 1 + 4e-5
    # gives det - 1 = 1.2e-4 (dropped)
    poses[1, :3, :3] *= 1 + 3e-5
    poses[2, :3, :3] *= 1 + 4e-5
    poses[3, :3, 0] *= -1  # mirrored: orthonormal, det -1
    poses[4, :3, :3] = poses[4, :3, :3] @ np.array([[1, 0.001, 0], [0, 1, 0], [0, 0, 1]])  # sheared
    poses[5, 3, :] = [0, 0, 0.5, 1]  # not an affine camera-to-world
    poses[6, 0, 0] = np.nan
    assert rigid_poses(poses).tolist() == [True, True, False, False, False, False, False]


def test_valid_poses_warns_once_per_kind(tmp_path, capsys):
    poses = np.stack([_turn(0.1 * k) for k in range(5)])
    poses[1, :3, :3] *= 2.0
    poses[3, 1, 3] = np.inf
    keep = valid_poses(poses, [f"f{k}" for k in range(5)], tmp_path)
    assert keep.tolist() == [True, False, True, False, True]
    out = capsys.readouterr().out
    assert out.count("non-finite") == 1 and out.count("non-rigid") == 1
    assert "f3" in out.split("non-rigid")[0] and "f1" in out.split("non-rigid")[1]
    poses[[0, 2, 4], :3, :3] *= 0.5
    with pytest.raises(UserInputError, match="every selected frame"):
        valid_poses(poses, [f"f{k}" for k in range(5)], tmp_path)


def test_split_positions():
    assert split_positions(5, 0) == ([0, 1, 2, 3, 4], [0, 1, 2, 3, 4])
    assert split_positions(7, 3) == ([1, 2, 4, 5], [0, 3, 6])
