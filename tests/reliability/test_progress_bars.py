"""Progress bars of the long stages: a count and a rate on a terminal, nothing at all when the output is not one."""

from __future__ import annotations

import io
import re
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from rich.console import Console

import nvsmask3d.console as console_module
from nvsmask3d.console import format_rate, progress_bar

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _use_console(monkeypatch, terminal: bool) -> io.StringIO:
    """Point the package's console at a buffer, a terminal or not; returns the buffer."""
    out = io.StringIO()
    monkeypatch.setattr(console_module, "CONSOLE", Console(file=out, force_terminal=terminal, width=160,
                                                          color_system=None))
    return out


def _text(out: io.StringIO) -> str:
    return ANSI.sub("", out.getvalue())


@pytest.mark.parametrize("speed, text", [(None, "? it/s"), (0.25, "0.25 it/s"), (12.46, "12.5 it/s"),
                                         (1234.4, "1,234 it/s")])
def test_rate_text(speed, text) -> None:
    assert format_rate(speed, "it") == text


def test_the_helper_shows_count_and_rate_on_a_terminal(monkeypatch) -> None:
    out = _use_console(monkeypatch, terminal=True)
    with progress_bar("encoding [things]", unit="prompts") as bar:
        task = bar.add_task("x", total=5)
        for _ in range(5):
            time.sleep(0.01)
            bar.advance(task)
    text = _text(out)
    assert "encoding [things]" in text  # the description is printed as it is, not read as markup
    assert re.search(r"5/5 [\d,]+(\.\d+)? prompts/s", text), text


def test_the_helper_prints_nothing_when_not_a_terminal(monkeypatch) -> None:
    out = _use_console(monkeypatch, terminal=False)
    with progress_bar("encoding", unit="prompts") as bar:
        task = bar.add_task("x", total=5)
        for _ in range(5):
            bar.advance(task)
    assert out.getvalue() == ""


@pytest.fixture(scope="module")
def encoder(tmp_path_factory):
    """The tiny CLIP on the CPU, 4 prompts per chunk."""
    import open_clip

    from nvsmask3d.features.clip import ClipEncoder, register_tiny_test_model
    from nvsmask3d.settings.clip_options import ClipConfig

    name = register_tiny_test_model(tmp_path_factory.mktemp("clip_cfg"))
    torch.manual_seed(0)
    weights = tmp_path_factory.mktemp("clip") / "tiny.pt"
    torch.save(open_clip.create_model(name, pretrained=None).state_dict(), weights)
    return ClipEncoder(ClipConfig(model=name, checkpoint=weights, device="cpu", batch_size=4))


@pytest.mark.parametrize("terminal", [True, False])
def test_clip_encoding_shows_its_progress_on_a_terminal_only(encoder, monkeypatch, terminal: bool) -> None:
    out = _use_console(monkeypatch, terminal)
    size = int(encoder.image_size[0])
    features = encoder.encode_images(torch.rand(10, 3, size, size))
    assert features.shape[0] == 10
    if terminal:
        assert re.search(r"CLIP image features .*10/10 [\d,]+(\.\d+)? prompts/s", _text(out)), _text(out)
    else:
        assert out.getvalue() == ""


def test_clip_text_of_many_classes_shows_its_progress(encoder, monkeypatch) -> None:
    out = _use_console(monkeypatch, terminal=True)
    encoder.encode_text([f"class {i}" for i in range(9)])
    assert re.search(r"CLIP text features .*9/9 [\d,]+(\.\d+)? texts/s", _text(out)), _text(out)
    out = _use_console(monkeypatch, terminal=True)
    encoder.encode_text(["chair", "table"])  # one chunk: no bar
    assert out.getvalue() == ""


@pytest.mark.parametrize("terminal", [True, False])
def test_ap_over_several_scenes_shows_its_progress_on_a_terminal_only(monkeypatch, terminal: bool) -> None:
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.eval.ap import ScenePredictions, evaluate_instances

    a, b = get_class_list("replica").eval_ids[:2]
    gt = np.array([a * 1000 + 1] * 200 + [b * 1000 + 1] * 200 + [0] * 20)
    masks = np.zeros((2, gt.size), dtype=bool)
    masks[0, :200] = masks[1, 200:400] = True
    scenes = [f"scene{i}" for i in range(3)]
    out = _use_console(monkeypatch, terminal)
    result = evaluate_instances({s: gt for s in scenes},
                                {s: ScenePredictions(masks, np.array([a, b]), np.array([0.9, 0.8])) for s in scenes},
                                "replica")
    assert result["pooled"]["AP"] == pytest.approx(1.0)
    if terminal:
        assert re.search(r"matching instances .*3/3 [\d,]+(\.\d+)? scenes/s", _text(out)), _text(out)
    else:
        assert out.getvalue() == ""


@pytest.mark.parametrize("terminal", [True, False])
def test_visibility_scores_over_chunks_show_their_progress_on_a_terminal_only(monkeypatch, terminal: bool) -> None:
    from nvsmask3d.nvs.visibility import visibility_scores

    points = torch.rand(40, 3, dtype=torch.float64) + torch.tensor([0.0, 0.0, -3.0], dtype=torch.float64)
    c2w = torch.eye(4, dtype=torch.float64)[:3].expand(3, 3, 4).clone()
    K = torch.tensor([[20.0, 0, 16], [0, 20.0, 12], [0, 0, 1]], dtype=torch.float64).expand(3, 3, 3).clone()
    depth = torch.full((3, 24, 32), 10.0)
    masks = torch.zeros(2, 40, dtype=torch.bool)
    masks[0, :20] = masks[1, 20:] = True
    out = _use_console(monkeypatch, terminal)
    visibility_scores(points, masks, c2w, K, (32, 24), depth, 100.0, point_chunk=10, progress=True)
    if terminal:
        assert re.search(r"visibility scores .*4/4 [\d,]+(\.\d+)? chunks/s", _text(out)), _text(out)
    else:
        assert out.getvalue() == ""


@pytest.mark.parametrize("terminal", [True, False])
def test_demo_generation_shows_its_frames_on_a_terminal_only(monkeypatch, tmp_path: Path, terminal: bool) -> None:
    from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene

    out = _use_console(monkeypatch, terminal)
    generate_demo_scene(DemoSceneConfig(output=tmp_path, width=32, height=24, num_frames=6, room_spacing=0.3,
                                        object_spacing=0.1, texture_spacing=0.05, min_object_vertices=60))
    text = _text(out)
    bar = re.search(r"rendering demo frames .*6/6 [\d,]+(\.\d+)? frames/s", text)
    assert bool(bar) == terminal, text
    assert "6/6" not in text or terminal
