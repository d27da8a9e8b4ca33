"""The local launcher's options, in the settings floor, so that the ``nvsmask3d`` command declares ``--workers``
without importing the launchers (submitit, torch)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class LocalOptions:
    """Options of the local launcher (given without a prefix: ``--workers``)."""

    workers: Optional[int] = None
    """Local workers (default: one per visible GPU, or one CPU worker)."""
