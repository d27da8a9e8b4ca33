"""The viewer's "Colour by" in nerfstudio's real viewer, photographed by headless Chromium: the Gaussians the
viewer renders take the instance colours, then the class colours, and showing one class leaves only its colour."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from helpers.viewer import start_viewer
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

    from nvsmask3d.data.classes import get_class_list
    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.eval.settings import EvalConfig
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

    def look_through_the_camera(client) -> None:  # each screenshot is a new client
        client.camera.wxyz, client.camera.position = wxyz, position

    viewer.viser_server.on_client_connect(look_through_the_camera)
    for handle in viewer.camera_handles.values():  # the training cameras' pictures would cover the render
        handle.visible = False
    yield panel, f"http://127.0.0.1:{port}"
    panel.close()
    viewer.viser_server.stop()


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


@pytest.mark.slow
def test_colour_by_instances_and_classes_in_the_rendered_viewer(viewer_panel, chromium, tmp_path: Path) -> None:
    from nvsmask3d.data.classes import get_class_list
    from nvsmask3d.data.palette import class_colours, instance_colours
    from nvsmask3d.testing.browser import page_text, screenshot

    panel, url = viewer_panel
    colour_by = panel.colour_by

    def shot(name: str) -> np.ndarray:
        path = screenshot(url, tmp_path / f"{name}.png", size=(800, 600), budget_ms=8000)
        return np.asarray(Image.open(path).convert("RGB"))

    render = shot("render")
    colour_by.set_mode("instances")
    instances = shot("instances")
    palette = [tuple(c) for c in instance_colours(colour_by.session.num_proposals)]
    seen = 50  # pixels that make a colour present
    # The normal render shows none of the instance colours; the instances mode shows several, each instance in its
    # own colour, and the grey of the points of no instance (floor, walls).
    assert [c for c in palette if _pixels_of(render, c) >= seen] == []
    assert len([c for c in palette if _pixels_of(instances, c) >= seen]) >= 3
    assert _pixels_of(instances, NONE_COLOUR) >= seen

    colour_by.set_mode("classes")
    classes_image = shot("classes")
    replica = get_class_list("replica")
    colours = dict(zip(replica.names, map(tuple, class_colours("replica", replica.ids))))
    present = colour_by.present_classes()
    assert len(present) == 12  # every class of the demo scene (labels exact)
    counts = {n: _pixels_of(classes_image, colours[n]) for n in present}
    assert len([n for n in present if counts[n] >= seen]) >= 2
    text = page_text(url, budget_ms=6000).splitlines()
    assert "Colour by" in text and "Show class" in text and all(n in text for n in present)  # the legend
    # docs/viewer_classes.png is this picture: rewritten only on request, so a test run leaves the checkout clean
    picture = DOCS_PICTURE if os.environ.get("NVSMASK3D_UPDATE_DOCS") == "1" else tmp_path / DOCS_PICTURE.name
    Image.fromarray(classes_image).quantize(64).save(picture, optimize=True)
    assert picture.stat().st_size < 300_000

    # One class of the legend: only its colour is left, and no grey (the other Gaussians are not drawn; the
    # upscaled render's edges, blended with the background, pass through a few grey pixels).
    name = max(counts, key=counts.get)
    colour_by.show_class(name)
    assert panel.colour_by.class_dropdown.value == name
    only = shot("only")
    assert _pixels_of(only, colours[name]) >= seen
    assert {n: _pixels_of(only, colours[n]) for n in present if n != name} == {n: 0 for n in present if n != name}
    assert _pixels_of(only, NONE_COLOUR) < _pixels_of(classes_image, NONE_COLOUR) / 100  # edges blend to it

    colour_by.set_mode("render")
    assert colour_by.session.model.colour_override is None and colour_by.session.model.highlight_mask is None
