"""The third-party warnings every run prints and no user can act on, silenced where nvsmask3d starts.

torch deprecates APIs that nerfstudio 1.1.5 (pinned) still calls at import and at set-up: ``torch.jit.script``
(``nerfstudio/cameras/camera_utils.py``), ``torch.cuda.amp.custom_fwd/custom_bwd``
(``nerfstudio/field_components/activations.py``) and ``torch.cuda.amp.GradScaler`` (``nerfstudio/engine/
trainer.py``). Each filter names one message, so any other warning still shows; they are installed by the entry
points (the ``nvsmask3d`` command, the ``ns-train nvsmask3d`` method), never on import of the package.
"""

from __future__ import annotations

import warnings
from typing import Tuple, Type

KNOWN_WARNINGS: Tuple[Tuple[Type[Warning], str], ...] = (
    (FutureWarning, r"`torch\.jit\.script` is deprecated"),
    (FutureWarning, r"`torch\.cuda\.amp\.custom_(fwd|bwd)\(args\.\.\.\)` is deprecated"),
    (FutureWarning, r"`torch\.cuda\.amp\.GradScaler\(args\.\.\.\)` is deprecated"),
)
"""(category, message regex) of each third-party warning nvsmask3d's entry points silence."""


def quiet_known_warnings() -> None:
    """Ignore exactly the :data:`KNOWN_WARNINGS` from here on (an entry point calls this before its imports)."""
    for category, message in KNOWN_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)
