"""The fixed colours of the exports and the viewer: instances, classes and "no instance" (docs/export.md#palette).

- Classes of the ScanNet label spaces get ScanNet's own colour map (``SCANNET_COLOR_MAP_20`` / ``_200`` of its
  benchmark scripts, carried as the data file ``classes/scannet_colours.json``), so a ScanNet scene looks as it
  does in ScanNet's tools.
- Every other class, and every instance, gets a deterministic distinct colour: hues stepped by the golden ratio
  (each new hue falls in the largest gap left), with three alternating saturation/value levels so that neighbours
  in the sequence also differ in brightness. Colour ``i`` is the same whatever the count.

Plain numpy: no torch, no nerfstudio.
"""

from __future__ import annotations

import colorsys
import json
from functools import lru_cache
from importlib import resources
from typing import Dict, Sequence, Tuple

import numpy as np

RGB = Tuple[int, int, int]

NONE_COLOUR: RGB = (128, 128, 128)
"""Points (and Gaussians) of no instance."""

GOLDEN_RATIO_CONJUGATE = 0.618033988749895
_LEVELS = ((0.85, 0.95), (0.65, 0.75), (1.0, 0.6))
"""(saturation, value) pairs cycled along the sequence: never grey, never dark enough to read as black."""

SCANNET_PALETTES: Dict[str, str] = {"scannet": "scannet20", "scannet20": "scannet20", "scannet200": "scannet200"}
"""Class lists whose label ids ScanNet's colour maps cover → the map (a key of ``scannet_colours.json``)."""


def distinct_colours(n: int, offset: int = 0) -> np.ndarray:
    """[n, 3] uint8: colours ``offset`` … ``offset + n - 1`` of the golden-ratio sequence (see the module
    docstring)."""
    out = np.empty((max(n, 0), 3), dtype=np.uint8)
    for row, i in enumerate(range(offset, offset + max(n, 0))):
        hue = (0.1 + i * GOLDEN_RATIO_CONJUGATE) % 1.0
        saturation, value = _LEVELS[i % len(_LEVELS)]
        out[row] = np.round(np.asarray(colorsys.hsv_to_rgb(hue, saturation, value)) * 255)
    return out


@lru_cache(maxsize=None)
def scannet_colour_map(name: str) -> Dict[int, RGB]:
    """ScanNet's colour map ``name`` ("scannet20" or "scannet200"): label id → (r, g, b)."""
    text = resources.files("nvsmask3d.data").joinpath("classes", "scannet_colours.json").read_text(encoding="utf-8")
    return {int(k): (int(v[0]), int(v[1]), int(v[2])) for k, v in json.loads(text)[name].items()}


def class_colours(class_list: str, label_ids: Sequence[int]) -> np.ndarray:
    """[C, 3] uint8 colour of each label id of a class list: ScanNet's colour for the ScanNet label spaces
    (:data:`SCANNET_PALETTES`), else (and for an id ScanNet's map lacks) colour ``i`` of :func:`distinct_colours`
    for the ``i``-th id."""
    fallback = distinct_colours(len(label_ids))
    known = scannet_colour_map(SCANNET_PALETTES[class_list]) if class_list in SCANNET_PALETTES else {}
    out = fallback.copy()
    for i, label in enumerate(label_ids):
        if int(label) in known:
            out[i] = known[int(label)]
    return out


def instance_colours(n: int) -> np.ndarray:
    """[n, 3] uint8: the colour of each of ``n`` instances (:func:`distinct_colours`)."""
    return distinct_colours(n)


def hex_colour(rgb: Sequence[int]) -> str:
    """``#rrggbb`` of an (r, g, b) triple (legends in HTML and markdown)."""
    return "#" + "".join(f"{int(c):02x}" for c in rgb[:3])
