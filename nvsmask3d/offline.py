"""Offline detected once: whether a weights hub can be reached, decided once per host and process.

Loaders ask this only when their weights are not in the local cache, and go straight to their fallback (or their
one-line error) when it says offline, instead of letting a download retry with back-off (docs/method.md#clip).
"""

from __future__ import annotations

import os
import socket
from typing import Dict, Optional
from urllib.parse import urlparse

OFFLINE_ENV = "HF_HUB_OFFLINE"
"""The environment switch that declares every hub offline without trying to connect (1, true, yes or on)."""

_UNREACHABLE: Dict[str, bool] = {}


def offline_by_env() -> bool:
    """Whether ``HF_HUB_OFFLINE`` declares the hubs offline."""
    return os.environ.get(OFFLINE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def host_unreachable(url: str, timeout_s: float = 2.0, cache: Optional[Dict[str, bool]] = None) -> bool:
    """Whether the host serving ``url`` is out of reach: ``HF_HUB_OFFLINE`` set, or one TCP connection to it
    failing within ``timeout_s``.

    Decided once per host and port, remembered in ``cache`` (default: this module's), so no command asks twice.
    """
    cache = _UNREACHABLE if cache is None else cache
    parsed = urlparse(url)
    host = parsed.hostname or ""
    port = parsed.port or (80 if parsed.scheme == "http" else 443)
    key = f"{host}:{port}"
    if key not in cache:
        offline = offline_by_env()
        if not offline:
            try:
                socket.create_connection((host, port), timeout=timeout_s).close()
            except OSError:
                offline = True
        cache[key] = offline
    return cache[key]
