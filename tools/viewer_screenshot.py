"""A headless-Chromium screenshot of nerfstudio's viewer with the nvsmask3d panel showing one proposal's cameras.

    .venv/bin/python tools/viewer_screenshot.py --output /tmp/viewer.png
    .venv/bin/python tools/viewer_screenshot.py --load-config outputs/office0/nvsmask3d/<ts>/config.yml --instance 3

Without ``--load-config`` it generates the embedded demo scene and trains it briefly (CPU is enough). The viewer is
started as ``ns-viewer`` starts it (nerfstudio's ``Viewer``, ``init_scene``, ``update_scene``); the panel selects a
proposal, a browser camera is aimed at it, and Chromium (Debian: ``apt-get install -y chromium``) is driven over
the DevTools protocol until the page has rendered. WebGL runs on SwiftShader, so no GPU is needed.
"""

from __future__ import annotations

import base64
import json
import shutil
import socket
import subprocess
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional, Tuple

import numpy as np
import tyro

from nvsmask3d.console import CONSOLE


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
    settle: float = 25.0
    """Seconds to wait after the page connected, for the viewer's renders to arrive."""
    chromium: str = "chromium"
    """Chromium executable."""
    hide_train_cameras: bool = True
    """Hide nerfstudio's own training-camera frustums so the proposal's stand out."""
    colour_by: Literal["render", "instances"] = "render"
    """The panel's "Colour by" for the picture: the render, or every proposal in its own colour."""

    def main(self) -> None:
        # eval_setup first: importing nerfstudio's writer first is a circular import.
        from nerfstudio.utils.eval_utils import eval_setup  # noqa: I001
        from nerfstudio.utils import writer
        from nerfstudio.viewer.viewer import Viewer

        if shutil.which(self.chromium) is None:
            raise SystemExit(f"{self.chromium} not found (Debian: apt-get install -y chromium)")
        config_path = self.load_config or self._train_demo()
        config, pipeline, _, step = eval_setup(config_path, test_mode="test")
        config.viewer.websocket_host = "127.0.0.1"
        config.viewer.websocket_port = _free_port()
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
            from nvsmask3d.features.clip import ClipConfig, build_encoder, register_tiny_test_model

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
            png = _chromium_screenshot(self.chromium, url, self.window, server, self.settle)
        finally:
            server.stop()
        self.output.parent.mkdir(parents=True, exist_ok=True)
        self.output.write_bytes(png)
        CONSOLE.print(f"Wrote {self.output} ({len(png) // 1024} KiB)")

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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


def _chromium_screenshot(chromium: str, url: str, window: Tuple[int, int], server, settle: float) -> bytes:
    """Open ``url`` in headless Chromium, wait for a viser client and ``settle`` seconds, return a PNG."""
    from websockets.sync.client import connect

    port = _free_port()
    profile = tempfile.mkdtemp(prefix="nvsmask3d-chromium-")
    args = [
        chromium, "--headless=new", "--no-sandbox", "--disable-gpu-sandbox", "--hide-scrollbars",
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
        f"--window-size={window[0]},{window[1]}", f"--remote-debugging-port={port}", f"--user-data-dir={profile}",
        "about:blank",
    ]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        targets = None
        for _ in range(100):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=1) as r:
                    targets = [t for t in json.load(r) if t.get("type") == "page"]
                if targets:
                    break
            except OSError:
                pass
            time.sleep(0.2)
        if not targets:
            raise RuntimeError("Chromium's DevTools endpoint did not come up")
        with connect(targets[0]["webSocketDebuggerUrl"], max_size=None) as ws:
            calls = iter(range(1, 1 << 30))

            def call(method: str, **params) -> dict:
                i = next(calls)
                ws.send(json.dumps({"id": i, "method": method, "params": params}))
                while True:
                    reply = json.loads(ws.recv())
                    if reply.get("id") == i:
                        return reply.get("result", {})

            call("Page.navigate", url=url)
            deadline = time.time() + 60
            while not server.get_clients() and time.time() < deadline:
                time.sleep(0.2)
            if not server.get_clients():
                raise RuntimeError("the page never connected to the viser server")
            time.sleep(settle)
            return base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    tyro.cli(ViewerScreenshot).main()
