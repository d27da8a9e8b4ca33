"""The viewer's "Colour by" in nerfstudio's real viewer, photographed by headless Chromium: the Gaussians the
viewer renders take the instance colours, then the class colours, and showing one class leaves only its colour.
Each picture is taken again until it shows what is asserted (the viewer renders a change when it gets to it)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from helpers.viewer import start_viewer, stop_viewer
from PIL import Image

from nvsmask3d.data.palette import NONE_COLOUR

#: Where the viewer draws the scene in an 800x600 window (left of the 320-pixel side panel, below the title bar).
VIEWPORT = (slice(60, 600), slice(0, 470))
TOLERANCE = 12
"""Largest per-channel difference at which a pixel counts as a colour (the render is upscaled and JPEG-coded)."""
DOCS_PICTURE = Path(__file__).resolve().parents[2] / "docs" / "viewer_classes.png"


def _pixels_of(image: np.ndarray, colour) -> int:
    """Pixels of the viewport within :data:`TOLERANCE` of ``colour``."""
    view = image[VIEWPORT].astype(np.int16)
    return int((np.abs(view - np.asarray(colour, np.int16)).max(axis=-1) <= TOLERANCE).sum())


@pytest.fixture(scope="module")
def viewer_panel(tiny_trained_demo, tiny_demo_root):
    """nerfstudio's Viewer on the trained demo run, with a panel of oracle proposals and the ground-truth class
    double (labels exact)."""

    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.testing.doubles import ClassTextDouble
    from nvsmask3d.viewer.frustums import c2w_to_viser
    from nvsmask3d.viewer.panel import NVSMask3DPanel
    from nvsmask3d.viewer.session import PanelConfig, ViewerSession

    _, config_path = tiny_trained_demo
    viewer, pipeline, port = start_viewer(config_path)
    viewer.init_scene(train_dataset=pipeline.datamanager.train_dataset, train_state="completed")
    pipeline.viewer_control.panel.close()  # the run's own panel: replaced by one of oracle proposals
    classes = get_class_list("replica")
    gt = np.loadtxt(tiny_demo_root / "ground_truth" / "demo.txt", dtype=np.int64)
    double = ClassTextDouble(classes.eval_names, proposals_from_ground_truth(gt).gt_labels, classes)
    session = ViewerSession(pipeline, PanelConfig(features=EvalConfig(proposals="gt", top_k=3, n_interp=0,
                                                                      use_cache=False)),
                            encoder_factory=lambda: double, model_lock=viewer.train_lock)
    panel = NVSMask3DPanel(viewer.viser_server, session, rerender=viewer._trigger_rerender)
    wxyz, position = c2w_to_viser(session.trained().scene.c2w[_camera_seeing_most_instances(session.trained(), gt)])

    def look_through_the_camera(client) -> None:  # the browser's page, when it connects
        client.camera.wxyz, client.camera.position = wxyz, position

    viewer.viser_server.on_client_connect(look_through_the_camera)
    for handle in viewer.camera_handles.values():  # the training cameras' pictures would cover the render
        handle.visible = False
    yield panel, f"http://127.0.0.1:{port}"
    panel.close()
    stop_viewer(viewer)


def _camera_seeing_most_instances(trained, gt: np.ndarray) -> int:
    """The training camera in front of which most ground-truth instance centres project into the image."""
    points = trained.scene.points.cpu().numpy()
    centres = np.stack([points[gt == i].mean(0) for i in np.unique(gt[gt >= 1000])])
    W, H = trained.scene.image_size
    best, best_count = 0, -1
    for c in range(trained.scene.c2w.shape[0]):
        c2w, K = trained.scene.c2w[c].cpu().numpy(), trained.scene.K[c].cpu().numpy()
        cam = (centres - c2w[:, 3]) @ c2w[:, :3]  # OpenGL camera axes: looking down -z
        z = -cam[:, 2]
        u = K[0, 0] * cam[:, 0] / np.maximum(z, 1e-6) + K[0, 2]
        v = -K[1, 1] * cam[:, 1] / np.maximum(z, 1e-6) + K[1, 2]
        count = int(((z > 0.1) & (u >= 0) & (u < W) & (v >= 0) & (v < H)).sum())
        if count > best_count:
            best, best_count = c, count
    return best


def _scene_drawn(image: np.ndarray) -> None:
    """A rendered frame fills the viewport: its most common colour covers less than half of it (the viewport is
    one flat colour until the viewer's first frame arrives, white and then dark)."""
    view = image[VIEWPORT].reshape(-1, 3)
    _, counts = np.unique(view, axis=0, return_counts=True)
    assert counts.max() < view.shape[0] / 2, f"the viewport is {counts.max() / view.shape[0]:.0%} one colour"


@pytest.mark.slow
def test_colour_by_instances_and_classes_in_the_rendered_viewer(viewer_panel, chromium, tmp_path: Path) -> None:
    from nvsmask3d.data.palette import class_colours, instance_colours
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.testing.browser import Browser, save_picture

    panel, url = viewer_panel
    colour_by = panel.colour_by
    seen = 50  # pixels that make a colour present
    palette = [tuple(c) for c in instance_colours(colour_by.session.num_proposals)]
    replica = get_class_list("replica")
    colours = dict(zip(replica.names, map(tuple, class_colours("replica", replica.ids))))

    def present(image: np.ndarray, candidates) -> list:
        return [c for c in candidates if _pixels_of(image, c) >= seen]

    # Each picture is polled until it shows what is asserted of it, or the wait fails with what the last one showed
    # (the viewer renders a mode change, at low resolution then at full, only when it gets to it).
    def shows_render() -> np.ndarray:
        image = browser.picture()
        _scene_drawn(image)
        # The normal render shows none of the instance colours.
        assert present(image, palette) == [], "instance colours in the render"
        return image

    def shows_instances() -> np.ndarray:
        image = browser.picture()
        # Several instances, each in its own colour, and the grey of the points of no instance (floor, walls).
        assert len(present(image, palette)) >= 3, {c: _pixels_of(image, c) for c in palette}
        assert _pixels_of(image, NONE_COLOUR) >= seen
        return image

    def shows_classes(image: np.ndarray = None) -> np.ndarray:
        image = browser.picture() if image is None else image
        counts = {n: _pixels_of(image, colours[n]) for n in classes}
        assert len([n for n in classes if counts[n] >= seen]) >= 2, counts
        # No instance colour that no present class has: the classes frame, not the instances frame before it.
        others = [c for c in palette if min(np.abs(np.subtract(c, colours[n])).max() for n in classes) > TOLERANCE]
        assert present(image, others) == [], {c: _pixels_of(image, c) for c in present(image, others)}
        return image

    def shows_legend() -> list:
        text = browser.text().splitlines()
        assert "Colour by" in text and "Show class" in text, text
        assert [n for n in classes if n not in text] == [], text
        return text

    def shows_only(name: str) -> np.ndarray:
        image = browser.picture()
        assert _pixels_of(image, colours[name]) >= seen
        assert {n: _pixels_of(image, colours[n]) for n in classes if n != name} == {n: 0 for n in classes if n != name}
        # No grey (the other Gaussians are not drawn; the upscaled render's edges, blended with the background, pass
        # through a few grey pixels).
        assert _pixels_of(image, NONE_COLOUR) < _pixels_of(classes_image, NONE_COLOUR) / 100
        return image

    with Browser((800, 600)) as browser:
        browser.open(url)
        save_picture(browser.wait_until(shows_render, what="the viewer's render"), tmp_path / "render.png")
        colour_by.set_mode("instances")
        instances = browser.wait_until(shows_instances, what="the viewer coloured by instances")
        save_picture(instances, tmp_path / "instances.png")

        colour_by.set_mode("classes")
        classes = colour_by.present_classes()
        assert len(classes) == 12  # every class of the demo scene (labels exact)
        with pytest.raises(AssertionError):
            shows_classes(instances)  # the wait for the classes frame cannot stop at the instances frame
        classes_image = browser.wait_until(shows_classes, what="the viewer coloured by classes")
        browser.wait_until(shows_legend, what="the panel's legend")
        # docs/viewer_classes.png is this picture: rewritten only on request, so a test run leaves the checkout clean
        picture = DOCS_PICTURE if os.environ.get("NVSMASK3D_UPDATE_DOCS") == "1" else tmp_path / DOCS_PICTURE.name
        Image.fromarray(classes_image).quantize(64).save(picture, optimize=True)
        assert picture.stat().st_size < 300_000

        # One class of the legend: only its colour is left.
        name = max(classes, key=lambda n: _pixels_of(classes_image, colours[n]))
        colour_by.show_class(name)
        assert panel.colour_by.class_dropdown.value == name
        save_picture(browser.wait_until(lambda: shows_only(name), what=f"the viewer showing only {name}"),
                     tmp_path / "only.png")

    colour_by.set_mode("render")
    assert colour_by.session.model.colour_override is None and colour_by.session.model.highlight_mask is None
