"""Checksums of a user's files, to show that a command left them byte for byte as they were."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Dict


def checksums(*paths: Path) -> Dict[str, str]:
    """SHA-256 of every file among ``paths`` and under the folders among them, by path."""
    files = []
    for path in map(Path, paths):
        files.extend(sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path])
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}
