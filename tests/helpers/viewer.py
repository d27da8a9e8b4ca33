"""nerfstudio's viewer on a trained run, for the viewer tests: what ``ns-viewer`` starts, on a free localhost port."""

from __future__ import annotations

import socket
from pathlib import Path


def free_port() -> int:
    """A TCP port of localhost that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_viewer(config_path: Path):
    """(nerfstudio's ``Viewer``, the run's pipeline, the viewer's port) for ``config.yml`` at ``config_path``;
    the caller stops ``viewer.viser_server``."""
    from nerfstudio.utils.eval_utils import eval_setup
    from nerfstudio.viewer.viewer import Viewer

    config, pipeline, _, _ = eval_setup(config_path, test_mode="inference")
    config.viewer.websocket_host = "127.0.0.1"
    config.viewer.websocket_port = free_port()
    viewer = Viewer(config.viewer, log_filename=config_path.parent / config.viewer.relative_log_filename,
                    datapath=config_path.parent, pipeline=pipeline)
    return viewer, pipeline, config.viewer.websocket_port
