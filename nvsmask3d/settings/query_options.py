"""Defaults of a text query (``nvsmask3d query``, :meth:`nvsmask3d.api.Run.query`), torch-free like the other
settings."""

from __future__ import annotations

from typing import Tuple

QUERY_NEGATIVES: Tuple[str, ...] = ("object", "things", "stuff", "texture")
"""Canonical phrases a query must beat (LERF-style relevancy, docs/evaluation.md)."""
