"""The scale of a scene whose unit is not metres: hand-worked medians, the subsample, exact scaling."""

from __future__ import annotations

import numpy as np
import pytest

from nvsmask3d.data.scene_scale import (
    REFERENCE_DISTANCE_M,
    median_camera_point_distance,
    scaled_length,
    spread_indices,
    units_per_metre,
)


def test_the_median_over_every_camera_point_pair_by_hand() -> None:
    # cameras at x = 0 and x = 10, points at x = 1, 2, 4: distances 1, 2, 4 and 9, 8, 6 -> median (4 + 6) / 2 = 5
    centres = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    points = np.array([[1.0, 0, 0], [2.0, 0, 0], [4.0, 0, 0]])
    assert median_camera_point_distance(points, centres) == 5.0
    assert REFERENCE_DISTANCE_M == 3.0
    assert units_per_metre(points, centres) == (5.0 / 3.0, 5.0)
    # δ of the capture profile (0.05 m) in this scene's unit: 0.05 * 5 / 3
    assert scaled_length(0.05, units_per_metre(points, centres)[0]) == pytest.approx(0.05 * 5 / 3, rel=1e-15)
    assert scaled_length(0.05, None) == 0.05  # a scene in metres keeps it


def test_the_subsample_is_spread_evenly_and_chosen_by_the_counts_only() -> None:
    assert spread_indices(3, 8).tolist() == [0, 1, 2]
    assert spread_indices(10, 4).tolist() == [0, 3, 6, 9]  # round(linspace(0, 9, 4)) = 0, 3, 6, 9
    # 10 points at distance 1..10 from one camera, 4 kept (distances 1, 4, 7, 10): median (4 + 7) / 2
    points = np.stack([np.arange(1.0, 11.0), np.zeros(10), np.zeros(10)], axis=1)
    assert median_camera_point_distance(points, np.zeros((1, 3)), max_points=4) == 5.5


def test_scaling_the_scene_scales_the_derived_lengths_exactly() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-3, 3, (20_000, 3)).astype(np.float32)
    centres = rng.uniform(-1, 1, (150, 3))
    scale, median = units_per_metre(points, centres)
    scaled, scaled_median = units_per_metre(points * np.float32(7.3), centres * 7.3)
    assert scaled / scale == pytest.approx(7.3, rel=1e-6) and scaled_median / median == pytest.approx(7.3, rel=1e-6)
    assert units_per_metre(points + 5.0, centres + 5.0)[0] == pytest.approx(scale, rel=1e-5)  # and not the origin


def test_a_scene_with_every_point_on_the_cameras_has_no_scale() -> None:
    with pytest.raises(ValueError, match="median camera-to-point distance is 0.0"):
        units_per_metre(np.zeros((4, 3)), np.zeros((2, 3)))
