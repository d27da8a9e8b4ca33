"""The ``ViewerControl`` the nvsmask3d pipeline exposes: nerfstudio's viewer finds it among the pipeline's public
attributes and calls ``_setup`` once its viser server exists (``ns-viewer`` and ``ns-train --vis viewer``); the panel
is built then.

This module is the one boundary the ``ns-*`` plugin chain (``method_configs`` → ``pipeline``) crosses into the
viewer at import time, so it stays light: the panel's GUI modules are imported in ``_setup``, when a viewer starts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Optional

from nerfstudio.viewer.viewer_elements import ViewerControl

from nvsmask3d.console import print_warning

if TYPE_CHECKING:
    from nvsmask3d.viewer.panel import NVSMask3DPanel


class NVSMask3DViewerControl(ViewerControl):
    """Builds the :class:`~nvsmask3d.viewer.panel.NVSMask3DPanel` on the viewer's server."""

    panel: Optional["NVSMask3DPanel"] = None
    """The panel, once the viewer has started (None before, or when it could not be built)."""

    def _setup(self, viewer) -> None:
        super()._setup(viewer)
        from nvsmask3d.viewer.panel import panel_for_viewer  # the GUI: only once a viewer runs (module docstring)

        try:
            self.panel = panel_for_viewer(viewer)
        except Exception as err:  # noqa: BLE001 - a broken panel must not take the viewer down
            print_warning(f"nvsmask3d viewer panel unavailable ({type(err).__name__}: {err})")
