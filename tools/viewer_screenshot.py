"""A headless-Chromium screenshot of nerfstudio's viewer with the nvsmask3d panel showing one proposal's cameras.

    .venv/bin/python tools/viewer_screenshot.py --output /tmp/viewer.png
    .venv/bin/python tools/viewer_screenshot.py --load-config outputs/office0/nvsmask3d/<ts>/config.yml --instance 3

Without ``--load-config`` it generates the embedded demo scene and trains it briefly (CPU is enough). The viewer is
started as ``ns-viewer`` starts it (nerfstudio's ``Viewer``, ``init_scene``, ``update_scene``); the panel selects a
proposal, a browser camera is aimed at it, and Chromium (Debian: ``apt-get install -y chromium``) is driven over
the DevTools protocol until the viewer shows its full-resolution render and the picture stops changing. WebGL runs
on SwiftShader, so no GPU is needed.
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import List, Literal, Optional, Tuple

import numpy as np
import tyro

from nvsmask3d.console import CONSOLE
from nvsmask3d.testing.browser import WAIT_S, Browser, find_chromium, save_picture
from nvsmask3d.testing.viewer import free_port, stop_viewer

RESOLUTION = re.compile(r"Resolution: (\d+)\s*[x×]\s*(\d+)\s*px")
"""nerfstudio's stats line of the last render it sent (its markdown may print the x as a multiplication sign)."""


@dataclass
class ViewerScreenshot:
    """Start the viewer on a trained nvsmask3d run, select a proposal and screenshot the page."""

    load_config: Optional[Path] = None
    """A trained run's config.yml; default: train the demo scene under --work-dir first."""
    output: Path = Path("/tmp/viewer.png")
    """The PNG to write."""
    work_dir: Path = Path("/tmp/nvsmask3d-viewer-demo")
    """Where the demo scene and its run go (without --load-config)."""
    steps: int = 300
    """Training steps of the demo run."""
    demo_size: Tuple[int, int] = (160, 120)
    """Image (width, height) of the demo scene."""
    instance: Optional[int] = None
    """Proposal (row) to show; default: the largest one."""
    top_k: int = 5
    """Reference views shown."""
    n_interp: int = 2
    """Interpolated views per pair of consecutive reference views."""
    query: Optional[str] = None
    """Also run this text query (highlights the best match) with a random-weight tiny CLIP: plumbing only."""
    window: Tuple[int, int] = (1600, 1400)
    """Browser window (width, height)."""
    timeout: float = WAIT_S
    """Seconds to wait at most for the page, the viewer's full-resolution render and a settled picture (each)."""
    hide_train_cameras: bool = True
    """Hide nerfstudio's own training-camera frustums so the proposal's stand out."""
    colour_by: Literal["render", "instances"] = "render"
    """The panel's "Colour by" for the picture: the render, or every proposal in its own colour."""

    def main(self) -> None:
        # eval_setup first: importing nerfstudio's writer first is a circular import.
        from nerfstudio.utils.eval_utils import eval_setup  # noqa: I001
        from nerfstudio.utils import writer
        from nerfstudio.viewer.viewer import Viewer

        if find_chromium() is None:
            raise SystemExit("no Chromium found (Debian: apt-get install -y chromium, or set NVSMASK3D_CHROMIUM)")
        config_path = self.load_config or self._train_demo()
        config, pipeline, _, step = eval_setup(config_path, test_mode="test")
        config.viewer.websocket_host = "127.0.0.1"
        config.viewer.websocket_port = free_port()
        viewer = Viewer(config.viewer, log_filename=config.get_base_dir() / config.viewer.relative_log_filename,
                        datapath=pipeline.datamanager.get_datapath(), pipeline=pipeline, train_lock=threading.Lock())
        config.logging.local_writer.enable = False
        writer.setup_local_writer(config.logging, max_iter=config.max_num_iterations)
        viewer.init_scene(train_dataset=pipeline.datamanager.train_dataset, train_state="completed",
                          eval_dataset=pipeline.datamanager.eval_dataset)
        viewer.update_scene(step=step)
        if self.hide_train_cameras:
            viewer.set_camera_visibility(False)
        panel = pipeline.viewer_control.panel
        if panel is None or panel.session.num_proposals == 0:
            raise SystemExit("the nvsmask3d panel has no proposals to show")
        masks = panel.session.proposals.masks
        m = self.instance if self.instance is not None else int(masks.sum(dim=1).argmax())
        if self.query:
            from nvsmask3d.features.clip import build_encoder, register_tiny_test_model
            from nvsmask3d.settings.clip_options import ClipConfig

            panel.session.encoder_factory = lambda: build_encoder(ClipConfig(model=register_tiny_test_model(),
                                                                             pretrained=None))
            panel.run_query(self.query)
        panel.select_instance(m, self.top_k, self.n_interp)
        # As a click on the first interpolated frustum does: its prompt in the panel.
        clicked = next((s for s in panel.specs if s.kind == "interpolated"), panel.specs[0] if panel.specs else None)
        if clicked is not None:
            panel.show_prompt(clicked)
        CONSOLE.print(f"proposal {m}: {len(panel.specs)} frustums; {panel.status.content}")
        if self.colour_by != "render":
            panel.colour_by.set_mode(self.colour_by)

        position, look_at, up = _overview_camera(panel)
        server = viewer.viser_server

        def aim(client) -> None:
            with client.atomic():
                client.camera.up_direction = up
                client.camera.position = position
                client.camera.look_at = look_at

        server.on_client_connect(aim)
        url = f"http://127.0.0.1:{config.viewer.websocket_port}"
        try:
            image = _viewer_screenshot(url, self.window, viewer, self.timeout)
        finally:
            stop_viewer(viewer)  # its render threads end first: one left inside torch aborts the exit
        save_picture(image, self.output)
        CONSOLE.print(f"Wrote {self.output} ({self.output.stat().st_size // 1024} KiB)")

    def _train_demo(self) -> Path:
        from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene
        from nvsmask3d.train_run import build_trainer_config, train

        root = self.work_dir / "data"
        config = build_trainer_config(root, "demo", self.work_dir / "outputs", steps=self.steps, rasterizer="auto",
                                      timestamp="screenshot")
        path = config.get_base_dir() / "config.yml"
        if path.exists():
            return path
        width, height = self.demo_size
        generate_demo_scene(DemoSceneConfig(output=root, width=width, height=height, num_frames=60, seed=0))
        train(config)
        return path


def _overview_camera(panel) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, look-at, up) of a browser camera above the proposal's cameras and object."""
    specs = panel.specs
    centres = np.stack([s.position for s in specs])
    median = panel.median_handle.position if panel.median_handle is not None else centres.mean(axis=0)
    up = np.mean([s.c2w[:, 1] for s in specs], axis=0)  # the cameras' mean +y (OpenGL up)
    up = up / np.linalg.norm(up)
    centre = centres.mean(axis=0)
    offset = centre - median
    # High above the middle of cameras and object, slightly behind the cameras: looking down, no wall in between.
    look_at = 0.5 * (centre + np.asarray(median, dtype=np.float64))
    position = look_at + 0.6 * offset + 1.4 * np.linalg.norm(offset) * up
    return position, look_at, up


def _viewer_screenshot(url: str, window: Tuple[int, int], viewer, timeout_s: float) -> np.ndarray:
    """The page at ``url`` once the viewer shows its full-resolution render and the picture has stopped changing
    (the panel's prompt image and frustums drawn too): [height, width, 3] RGB."""
    with Browser(window, timeout_s) as browser:
        browser.open(url)

        def connected() -> None:
            assert viewer.viser_server.get_clients(), "no browser connected to the viewer"

        def full_resolution() -> None:
            # nerfstudio renders a change at low resolution first; its last render is max_res on its longer side.
            max_res = viewer.control_panel.max_res
            sizes = [tuple(map(int, m.groups())) for m in RESOLUTION.finditer(browser.text())]
            assert sizes and max(sizes[-1]) >= max_res, f"render at {sizes[-1] if sizes else 'none yet'}"

        last: List[np.ndarray] = []

        def settled() -> np.ndarray:
            image = browser.picture()
            same = bool(last) and np.array_equal(image, last[-1])
            last[:] = [image]
            assert same, "the picture is still changing"
            return image

        browser.wait_until(connected, what="the viewer")
        browser.wait_until(full_resolution, what="the viewer's full-resolution render")
        return browser.wait_until(settled, interval_s=1.0, what="a settled picture")


if __name__ == "__main__":
    tyro.cli(ViewerScreenshot).main()
