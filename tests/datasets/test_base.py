"""The dataparsers' shared pose check and splits (nvsmask3d.datasets.base)."""

from __future__ import annotations

import numpy as np
import pytest

from nvsmask3d.console import UserInputError
from nvsmask3d.datasets.base import RIGID_TOLERANCE, pose_problem, split_positions, valid_poses


def _turn(angle: float) -> np.ndarray:
    c2w = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    c2w[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    c2w[:3, 3] = [1.0, -2.0, 0.5]
    return c2w


def test_pose_problem_tolerance():
    assert RIGID_TOLERANCE == 1e-2
    poses = np.stack([_turn(0.1 * k) for k in range(6)])
    # scale s: the singular values are all s, so s = 1 + 9e-3 is kept (tracker noise) and s = 1 + 1.1e-2 is not
    poses[1, :3, :3] *= 1 + 9e-3
    poses[2, :3, :3] *= 1 + 1.1e-2
    poses[3, :3, 0] *= -1  # mirrored: orthonormal, det -1
    poses[4, :3, :3] = poses[4, :3, :3] @ np.array([[1, 0.05, 0], [0, 1, 0], [0, 0, 1]])  # sheared
    poses[5, 3, :] = [0, 0, 0.5, 1]  # not an affine camera-to-world
    assert [pose_problem(p) is None for p in poses] == [True, True, False, False, False, False]


def test_valid_poses_drops_non_finite_and_corrects_noise_once(tmp_path, capsys):
    poses = np.stack([_turn(0.1 * k) for k in range(5)])
    poses[1, :3, :3] *= 1.002
    poses[2, :3, :3] = np.round(poses[2, :3, :3], 2)
    poses[3, 1, 3] = np.inf
    keep, fixed = valid_poses(poses, [f"f{k}" for k in range(5)], tmp_path)
    assert keep.tolist() == [True, True, True, False, True]
    out = capsys.readouterr().out
    assert out.count("non-finite") == 1 and "f3" in out and out.count("re-orthonormalised") == 1
    assert "rotations of 2 of 4 frame(s)" in out
    rot = fixed[keep, :3, :3]
    assert np.abs(np.einsum("fji,fjk->fik", rot, rot) - np.eye(3)).max() < 1e-12
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(fixed[1, :3, :3], _turn(0.1)[:3, :3], atol=1e-12)  # the scale is taken out
    np.testing.assert_array_equal(fixed[[0, 4]], poses[[0, 4]])  # exact rotations stay bit for bit
    np.testing.assert_array_equal(fixed[:, :3, 3], poses[:, :3, 3])  # camera centres untouched
    poses[[0, 1, 2, 4]] = np.nan
    with pytest.raises(UserInputError, match="every selected frame has a non-finite pose"):
        valid_poses(poses, [f"f{k}" for k in range(5)], tmp_path)


def test_valid_poses_refuses_a_non_rigid_pose_by_name(tmp_path):
    poses = np.stack([_turn(0.1 * k) for k in range(5)])
    poses[2, :3, :3] *= 0.5
    poses[4, :3, :3] *= 0.5
    with pytest.raises(UserInputError) as exc:
        valid_poses(poses, [f"f{k}" for k in range(5)], tmp_path)
    assert str(exc.value) == (f"{tmp_path}: f2: rotation has scale 0.500 (not a rigid pose) (and 1 more frame(s)); "
                              "fix the pose or remove the frame")


def test_split_positions():
    assert split_positions(5, 0) == ([0, 1, 2, 3, 4], [0, 1, 2, 3, 4])
    assert split_positions(7, 3) == ([1, 2, 4, 5], [0, 3, 6])
