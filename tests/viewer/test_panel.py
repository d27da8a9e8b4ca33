"""The nvsmask3d panel in nerfstudio's real viewer (a real viser server on localhost) on the trained demo scene."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.viewer import free_port, start_viewer

from nvsmask3d.testing.doubles import ClassTextDouble

# OpenGL camera axes = viser's OpenCV ones turned by π about x.
GL_FROM_CV = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def demo_viewer(tiny_trained_demo):
    """nerfstudio's Viewer (what ns-viewer starts) on the trained demo pipeline, on a free localhost port."""
    viewer, _, _ = start_viewer(tiny_trained_demo[1])
    yield viewer
    viewer.viser_server.stop()


def _scene_nodes(server, prefix: str) -> dict:
    """The scene a browser connecting now would build: viser's persistent broadcast messages replayed in order
    (node creation, pose, visibility, removal), for the nodes under ``prefix``."""
    from viser import _messages as msgs

    buffer = server._websock_server._broadcast_buffer
    with buffer.buffer_lock:
        messages = [buffer.message_from_id[i] for i in sorted(buffer.message_from_id)]
    nodes: dict = {}
    for msg in messages:
        if isinstance(msg, (msgs.CameraFrustumMessage, msgs.MeshMessage)):
            nodes[msg.name] = {"message": msg, "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (0.0, 0.0, 0.0),
                               "visible": True}
        elif isinstance(msg, msgs.SetOrientationMessage) and msg.name in nodes:
            nodes[msg.name]["wxyz"] = msg.wxyz
        elif isinstance(msg, msgs.SetPositionMessage) and msg.name in nodes:
            nodes[msg.name]["position"] = msg.position
        elif isinstance(msg, msgs.SetSceneNodeVisibilityMessage) and msg.name in nodes:
            nodes[msg.name]["visible"] = msg.visible
        elif isinstance(msg, msgs.RemoveSceneNodeMessage):
            nodes = {n: v for n, v in nodes.items() if n != msg.name and not n.startswith(msg.name + "/")}
    return {n: v for n, v in nodes.items() if n.startswith(prefix + "/")}


@pytest.mark.slow
def test_viewer_panel_draws_the_evaluation_cameras(demo_viewer) -> None:
    import viser.transforms as vtf
    from viser import _messages as msgs

    from nvsmask3d.nvs.views import select_views, views_config
    from nvsmask3d.scene import load_scene_proposals, run_settings
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.viewer.panel import CAMERAS, MEDIAN_NODE, NODE_ROOT, NVSMask3DPanel

    panel = demo_viewer.pipeline.viewer_control.panel
    assert isinstance(panel, NVSMask3DPanel)
    session = panel.session
    # The viewer started the panel without reading depth or loading CLIP.
    assert not session.scene_loaded and not session.encoder_loaded
    assert panel.params == (15, 1)  # Replica's top-k, the paper's N interp
    assert session.cache_dir == Path(demo_viewer.log_filename).parent / "nvsmask3d_cache"
    trained = session.trained()
    proposals = load_scene_proposals(trained)
    assert torch.equal(session.proposals.masks, proposals.masks)
    server = demo_viewer.viser_server
    W, H = trained.scene.image_size
    fy = float(trained.scene.K[0, 1, 1])
    assert bool((trained.scene.K[:, 1, 1] == fy).all())

    for top_k, n_interp in ((None, None), (4, 2)):
        settings = EvalConfig() if top_k is None else EvalConfig(top_k=top_k, n_interp=n_interp)
        resolved = run_settings(trained, settings)
        views = select_views(trained.scene, proposals.masks, views_config(resolved))
        k_req = resolved.top_k
        m = int(torch.nonzero(views.top_k.num_views == k_req)[0 if top_k is None else 1])
        panel.select_instance(m, top_k, n_interp)
        refs = views.top_k.views[m][views.top_k.valid[m]].tolist()
        rows = torch.nonzero(views.interpolated.instance == m).flatten().tolist()
        assert len(refs) == k_req and len(rows) == resolved.n_interp * (k_req - 1)
        expected = {f"{CAMERAS}/reference_{i:03d}": trained.scene.c2w[c] for i, c in enumerate(refs)}
        expected.update({f"{CAMERAS}/interpolated_{j:03d}": views.interpolated.poses[r] for j, r in enumerate(rows)})
        nodes = _scene_nodes(server, NODE_ROOT)
        assert set(nodes) == set(expected) | {MEDIAN_NODE}
        for name, pose in expected.items():
            pose = pose.double().cpu().numpy()
            frustum = nodes[name]["message"]
            assert isinstance(frustum, msgs.CameraFrustumMessage)
            assert frustum.fov == pytest.approx(2 * math.atan(H / (2 * fy)), abs=1e-9)
            assert frustum.aspect == pytest.approx(W / H, abs=1e-12)
            assert frustum.color == (0xFF8C00 if "/reference_" in name else 0x00BEFF)
            rotation = vtf.SO3(np.asarray(nodes[name]["wxyz"])).as_matrix() @ GL_FROM_CV
            np.testing.assert_allclose(rotation, pose[:, :3], atol=1e-6, err_msg=name)
            np.testing.assert_allclose(np.asarray(nodes[name]["position"]) / 10.0, pose[:, 3], atol=1e-6, err_msg=name)
        median = np.asarray(nodes[MEDIAN_NODE]["position"])
        np.testing.assert_allclose(median / 10.0, views.medians[m].double().numpy(), atol=1e-6)
        assert panel.instance_dropdown.value.startswith(f"{int(proposals.source_index[m])} · ")

    # Toggles hide one kind of frustum and keep the other.
    panel.show_interpolated.value = False
    panel.update_visibility()
    nodes = _scene_nodes(server, CAMERAS)
    assert nodes and all(v["visible"] == ("/reference_" in name) for name, v in nodes.items())
    panel.show_interpolated.value = True
    panel.update_visibility()

    # Clicking a frustum shows the prompt CLIP sees for that view (dataset crop / rendered novel view).
    from nvsmask3d.nvs.views import build_view_prompts

    m = int(torch.argmax(proposals.masks.sum(dim=1)))  # the largest proposal: its prompts are never dropped
    panel.select_instance(m, 2, 1)
    assert [s.kind for s in panel.specs] == ["reference", "reference", "interpolated"]
    one = proposals.masks[m : m + 1]
    config = views_config(run_settings(trained, EvalConfig(top_k=2, n_interp=1)))
    views = select_views(trained.scene, one, config)
    batch = build_view_prompts(trained.scene, one, views, trained.render, trained.load_image, config, progress=False)
    assert len(batch) == 3
    for spec in panel.specs:
        image = panel.show_prompt(spec)
        match = (batch.is_interpolated == (spec.kind == "interpolated")) & (batch.camera == spec.camera)
        want = (batch.images[match][0].clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
        assert image.shape == (336, 336, 3) and np.array_equal(image, want)
        assert "data:image/png;base64," in panel.prompt_markdown.content


@pytest.mark.slow
def test_query_highlights_the_best_matching_instance(demo_viewer, tiny_demo_root: Path) -> None:
    import viser

    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.eval.labelling import scene_features
    from nvsmask3d.features.labels import query
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.viewer.panel import NVSMask3DPanel
    from nvsmask3d.viewer.session import PanelConfig, ViewerSession

    pipeline = demo_viewer.pipeline
    classes = get_class_list("replica")
    gt = np.loadtxt(tiny_demo_root / "ground_truth" / "demo.txt", dtype=np.int64)
    oracle = proposals_from_ground_truth(gt)
    double = ClassTextDouble(classes.eval_names, oracle.gt_labels, classes)
    # Oracle proposals and reference views only keep the feature computation fast on CPU.
    features = EvalConfig(proposals="gt", top_k=3, n_interp=0, use_cache=False)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    panel = None
    try:
        session = ViewerSession(pipeline, PanelConfig(features=features), encoder_factory=lambda: double)
        panel = NVSMask3DPanel(server, session)
        assert not session.encoder_loaded
        ranked = panel.run_query("chair")
        # The scoring of `nvsmask3d query`.
        sf = scene_features(session.trained(), double, features)
        expected = query(sf.fused.features, sf.fused.has_features, double, "chair")[:5]
        assert ranked == expected and len(ranked) == 5
        best = ranked[0][0]
        chair = classes.name_to_id["chair"]
        assert int(oracle.gt_labels[best]) == chair
        assert torch.equal(pipeline.model.highlight_mask.cpu(), oracle.masks[best])
        assert panel.highlighted == best and panel.selected == best and panel.specs
        lines = panel.results_markdown.content.splitlines()
        table = [line for line in lines if line.startswith("| ") and "---" not in line]
        assert len(table) == 1 + 5 and f"| 1 | {int(oracle.source_index[best])} |" in table[1]

        # Labels in the selector: the double makes them the ground-truth classes.
        panel.label_instances()
        for m, lab in enumerate(session.labels):
            if bool(sf.fused.has_features[m]):
                assert lab.name == classes.id_to_name[int(oracle.gt_labels[m])]
        assert f" · {classes.id_to_name[chair]} " in panel.instance_dropdown.value
        assert all(" · " in option for option in panel.instance_dropdown.options[1:])

        panel.set_highlight(None)
        assert pipeline.model.highlight_mask is None
    finally:
        pipeline.model.highlight_mask = None
        if panel is not None:
            panel.close()
        server.stop()


def test_the_vocabulary_field_relabels_the_proposals_with_its_names(demo_viewer, tiny_demo_root: Path) -> None:
    import viser

    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.viewer.panel import NVSMask3DPanel
    from nvsmask3d.viewer.session import PanelConfig, ViewerSession

    classes = get_class_list("replica")
    oracle = proposals_from_ground_truth(np.loadtxt(tiny_demo_root / "ground_truth" / "demo.txt", dtype=np.int64))
    double = ClassTextDouble(classes.eval_names, oracle.gt_labels, classes)
    features = EvalConfig(proposals="gt", top_k=3, n_interp=0, use_cache=False)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    panel = None
    try:
        session = ViewerSession(demo_viewer.pipeline, PanelConfig(features=features), encoder_factory=lambda: double)
        panel = NVSMask3DPanel(server, session)
        assert panel.vocabulary_text._impl.label == "Vocabulary" and panel.vocabulary_text.value == ""
        with pytest.raises(UserInputError, match="^--vocabulary: name 2 of 3 is empty; remove the extra comma$"):
            session.set_vocabulary("chair,,table")
        assert session.config.features.vocabulary is None
        session.set_vocabulary("chair, table")
        panel.label_instances()
        named = [lab.name for lab in session.labels if lab.name is not None]
        assert named and set(named) <= {"chair", "table"}
        # a name no dataset class has: the classes colours and legend are the vocabulary's
        session.set_vocabulary("chair, table, flying saucer")
        panel.label_instances()  # proposals of other classes are closest to the saucer's (uniform) text feature
        panel.colour_by.set_mode("classes")
        assert panel.colour_by.mode == "classes"
        assert "| flying saucer |" in panel.colour_by.legend.content and "| chair |" in panel.colour_by.legend.content
        session.set_vocabulary("chair, table")
        panel.label_instances()
        chairs = [m for m in range(oracle.num_proposals) if classes.id_to_name[int(oracle.gt_labels[m])] == "chair"]
        assert chairs and all(session.labels[m].name in ("chair", None) for m in chairs)
        session.set_vocabulary(" ")  # empty: the dataset's list again
        assert session.config.features.vocabulary is None and session.labels is None
    finally:
        if panel is not None:
            panel.close()
        server.stop()


def test_the_protocol_dropdown_sets_the_views_and_keeps_a_refused_protocol_out(demo_viewer) -> None:
    import viser

    from nvsmask3d.console import UserInputError
    from nvsmask3d.nvs.views import select_views
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.viewer.panel import NVSMask3DPanel
    from nvsmask3d.viewer.session import PanelConfig, ViewerSession

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    panel = None
    try:
        session = ViewerSession(demo_viewer.pipeline, PanelConfig(features=EvalConfig(proposals="gt", use_cache=False)))
        panel = NVSMask3DPanel(server, session)
        replica = session.metadata.defaults
        assert panel.protocol_dropdown.value == "paper" and panel.params == (replica.top_k, 1)
        assert tuple(panel.protocol_dropdown.options) == ("paper", "authors", "openmask3d", "openyolo3d")
        panel.select_instance(0)
        session.views(0, 40, 0)  # the paper's views at Open-YOLO 3D's numbers, then its own δ must choose anew
        panel.set_protocol("openyolo3d")  # Open-YOLO 3D: 40 views, no novel ones
        fresh = select_views(session.trained().scene, session.proposals.masks[:1], session.views_config(40, 0))
        assert torch.equal(session.views(0, 40, 0).top_k.views, fresh.top_k.views)
        assert session.config.features.protocol == "openyolo3d"
        assert panel.params == (40, 0) and (panel.top_k_number.value, panel.n_interp_number.value) == (40, 0)
        assert panel.selected == 0 and all(spec.kind != "interpolated" for spec in panel.specs)
        assert session.run_settings().depth_threshold == 0.05
        with pytest.raises(UserInputError, match="--protocol openmask3d refines the reference views with SAM"):
            panel.set_protocol("openmask3d")  # no SAM weights given: refused, nothing changes
        assert session.config.features.protocol == "openyolo3d" and panel.params == (40, 0)
        panel.set_protocol("paper")
        assert panel.params == (replica.top_k, 1)
    finally:
        if panel is not None:
            panel.close()
        server.stop()


@pytest.mark.slow
def test_highlight_mask_renders_only_those_gaussians_outside_training(demo_viewer) -> None:
    pipeline = demo_viewer.pipeline
    model = pipeline.model
    cameras = pipeline.datamanager.train_dataparser_outputs.cameras[0:1]
    W, H = int(cameras.width[0]), int(cameras.height[0])
    session = pipeline.viewer_control.panel.session
    mask = session.proposals.masks[0]
    # Under the viewer's lock: the panel labels in a background thread when the run has cached features (another
    # test may have written them), and its renders switch the model between train and eval mode.
    with session.model_lock:
        _check_highlight(model, cameras, W, H, mask)


def _check_highlight(model, cameras, W: int, H: int, mask) -> None:
    try:
        model.eval()
        whole = model.get_outputs(cameras)["rgb"]
        model.highlight_mask = mask
        only = model.get_outputs(cameras)["rgb"]
        want = model.render_poses(cameras.camera_to_worlds, cameras.get_intrinsics_matrices(), W, H, mask)["rgb"][0]
        assert torch.equal(only, want) and not torch.equal(only, whole)
        model.highlight_mask = torch.zeros_like(mask)
        empty = model.get_outputs(cameras)["rgb"]
        assert torch.equal(empty, model.background_color.expand(H, W, 3).to(empty))
        # Training draws a random background from torch's global generator, which other threads (the panel's
        # background labelling builds CLIP) may draw from too: a fixed one makes the two renders comparable.
        model._get_background_color = lambda: torch.full((3,), 0.25, device=model.device)
        model.train()
        trained_view = model.get_outputs(cameras)["rgb"]
        model.highlight_mask = None
        assert torch.equal(trained_view, model.get_outputs(cameras)["rgb"])  # ignored while training
    finally:
        model.__dict__.pop("_get_background_color", None)
        model.highlight_mask = None
        model.eval()


@pytest.mark.slow
def test_panel_without_proposals_says_so(demo_viewer, monkeypatch) -> None:
    import dataclasses

    import viser

    from nvsmask3d.data.scene_metadata import SceneMetadata
    from nvsmask3d.viewer.panel import NVSMask3DPanel
    from nvsmask3d.viewer.session import ViewerSession

    pipeline = demo_viewer.pipeline
    metadata = pipeline.datamanager.train_dataparser_outputs.metadata
    monkeypatch.setitem(metadata, "scene", dataclasses.replace(SceneMetadata.of(metadata), proposals_path=None))
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        panel = NVSMask3DPanel(server, ViewerSession(pipeline))
        assert panel.session.num_proposals == 0
        assert "No proposals" in panel.status.content and "no proposals file" in panel.status.content
        assert panel.instance_dropdown.disabled and panel.query_button.disabled
        with pytest.raises(IndexError):
            panel.select_instance(0)
        panel.close()
    finally:
        server.stop()
