"""nerfstudio's viewer on a trained run, for the viewer tests: what ``ns-viewer`` starts, on a free localhost port;
stopped with ``nvsmask3d.testing.viewer.stop_viewer``."""

from __future__ import annotations

from pathlib import Path

from nvsmask3d.testing.viewer import free_port, stop_viewer

__all__ = ["free_port", "start_viewer", "stop_viewer"]


def start_viewer(config_path: Path):
    """(nerfstudio's ``Viewer``, the run's pipeline, the viewer's port) for ``config.yml`` at ``config_path``;
    the caller stops it with :func:`stop_viewer`."""
    from nerfstudio.utils.eval_utils import eval_setup
    from nerfstudio.viewer.viewer import Viewer

    config, pipeline, _, _ = eval_setup(config_path, test_mode="inference")
    config.viewer.websocket_host = "127.0.0.1"
    config.viewer.websocket_port = free_port()
    viewer = Viewer(config.viewer, log_filename=config_path.parent / config.viewer.relative_log_filename,
                    datapath=config_path.parent, pipeline=pipeline)
    return viewer, pipeline, config.viewer.websocket_port
