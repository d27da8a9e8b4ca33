"""Fixtures of the dataset tests."""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import pytest
from helpers.benchmark_inputs import write_tiny_clip


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory) -> Dict[str, Path]:
    """The tiny CLIP architecture JSON and seeded random weights (see helpers.benchmark_inputs)."""
    return write_tiny_clip(tmp_path_factory.mktemp("clip"))
