"""The smaller fixes of the bad-input catalogue, unit by unit: reasons shortened at a word, the CLIP pre-flight
checks without a model, the folders a refused run made removed again, and two processes writing one feature-cache
entry at once."""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import pytest
import torch

from nvsmask3d.console import UserInputError


def test_shorten_cuts_at_a_word_boundary() -> None:
    from nvsmask3d.console import shorten

    assert shorten("short  enough\n text", 40) == "short enough text"
    reason = "cannot find module 'nerfstudio.no.such' (No module named 'nerfstudio')"
    assert shorten(reason, 50) == "cannot find module 'nerfstudio.no.such' (No…"  # not "(No modul"
    assert shorten(reason, 40) == "cannot find module 'nerfstudio.no.such'…"  # the cut is at a word's end already
    assert shorten("alpha beta, gamma delta", 14) == "alpha beta…"  # no dangling comma before the ellipsis
    assert shorten("x" * 50, 10) == "x" * 9 + "…"  # one long word: cut inside it
    assert len(shorten("word " * 100, 100)) <= 100


def test_exception_line_names_the_type_once() -> None:
    from nvsmask3d.console import exception_line

    assert exception_line(EOFError()) == "EOFError"
    assert exception_line(EOFError("EOFError")) == "EOFError"
    assert exception_line(OSError("[Errno 22] Invalid argument")) == "OSError: [Errno 22] Invalid argument"
    assert exception_line(ValueError("a\n  b")) == "ValueError: a b"
    assert exception_line(ValueError("many words " * 30), 40) == "ValueError: many words many words many…"


def test_unreadable_config_reason_ends_at_a_word(tmp_path: Path) -> None:
    from nvsmask3d.scene import read_run_config

    config = tmp_path / "config.yml"
    config.write_text("!!python/object:nerfstudio.no.such.Thing {}\n")
    with pytest.raises(UserInputError) as exc:
        read_run_config(config)
    assert str(exc.value) == (
        f"{config}: not a readable nerfstudio config.yml (ConstructorError: while constructing a Python object "
        "cannot find module 'nerfstudio.no.such' (No module named 'nerfstudio.no') in \"<unicode string>\", line 1…; "
        "pass the config.yml that ns-train nvsmask3d wrote in the run's folder)"
    )


def test_empty_cache_entry_names_only_the_type(tmp_path: Path, capsys) -> None:
    from nvsmask3d.eval.feature_cache import load_entry

    entry = tmp_path / "features_0123456789abcdef.pt"
    entry.write_bytes(b"")
    assert load_entry(entry) is None
    assert capsys.readouterr().out == f"{entry}: unreadable feature cache entry (EOFError); discarded, recomputing\n"
    assert not entry.exists()


def test_clip_pre_flight_checks_build_no_model(tmp_path: Path, monkeypatch) -> None:
    import open_clip

    from nvsmask3d.features.clip import TINY_TEST_MODEL, check_clip_config, register_tiny_test_model
    from nvsmask3d.settings.clip_options import ClipConfig

    def no_model(*_a, **_k):
        raise AssertionError("the pre-flight checks must not create a model")

    register_tiny_test_model()
    monkeypatch.setattr(open_clip, "create_model", no_model)
    plan = check_clip_config(ClipConfig(model=TINY_TEST_MODEL, pretrained=None, device="cpu"))
    assert plan.random_weights and plan.weights is None and plan.precision == "fp32"
    assert plan.weights_source == f"{TINY_TEST_MODEL} (random weights)"
    missing = tmp_path / "clip.pt"
    with pytest.raises(UserInputError) as exc:
        check_clip_config(ClipConfig(model=TINY_TEST_MODEL, checkpoint=missing, device="cpu"))
    assert str(exc.value) == (f"CLIP checkpoint {missing} does not exist: pass --clip.checkpoint an existing weights "
                              f"file of {TINY_TEST_MODEL} (.pt/.bin/.safetensors)")
    with pytest.raises(UserInputError) as exc:
        check_clip_config(ClipConfig(model="ViT-Nope-0", pretrained=None, device="cpu"))
    assert str(exc.value) == ("unknown open_clip model 'ViT-Nope-0': pick one of open_clip.list_models() "
                              "(e.g. ViT-L-14-336)")


def test_created_folders_are_removed_deepest_first_while_empty(tmp_path: Path) -> None:
    from nvsmask3d.scripts import checks

    (tmp_path / "there").mkdir()
    checks.forget_created_folders()
    checks.check_output_file(tmp_path / "a" / "b" / "r.json", "--output")
    checks.check_output_dir(tmp_path / "a" / "b" / "c" / "d", "--export-predictions")
    checks.check_output_dir(tmp_path / "there" / "e", "--save-prompts")
    checks.check_output_dir(tmp_path / "full" / "f", "--save-prompts")
    assert checks.created_folders() == [tmp_path / "a", tmp_path / "a" / "b", tmp_path / "a" / "b" / "c",
                                        tmp_path / "a" / "b" / "c" / "d", tmp_path / "there" / "e",
                                        tmp_path / "full", tmp_path / "full" / "f"]
    (tmp_path / "full" / "f" / "kept.txt").write_text("written before the refusal")
    checks.remove_created_folders()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full", "there"]
    assert list((tmp_path / "there").iterdir()) == []
    assert (tmp_path / "full" / "f" / "kept.txt").is_file()
    assert checks.created_folders() == []


def _write_entry(path: str, value: float, rows: int, start, done) -> None:
    """One writer process: wait for the other, then store a feature-cache entry filled with ``value``."""
    from nvsmask3d.eval.feature_cache import store_entry

    features = torch.full((rows, 256), value)
    start.wait(timeout=120)
    for _ in range(3):
        store_entry(Path(path), features, torch.zeros(rows, dtype=torch.bool), torch.arange(rows),
                    torch.full((rows,), int(value)))
    done.put(value)


def test_two_processes_writing_one_entry_leave_one_complete_entry(tmp_path: Path) -> None:
    from nvsmask3d.eval.feature_cache import load_entry

    ctx = multiprocessing.get_context("spawn")
    entry = tmp_path / "nvsmask3d_cache" / "features_0123456789abcdef.pt"
    rows = 20_000  # 20 MB of features per write: long enough for the two writes to overlap
    start, done = ctx.Barrier(2), ctx.Queue()
    writers = [ctx.Process(target=_write_entry, args=(str(entry), float(v), rows, start, done)) for v in (1, 2)]
    for w in writers:
        w.start()
    for w in writers:
        w.join(timeout=300)
    assert [w.exitcode for w in writers] == [0, 0]
    assert sorted(done.get(timeout=5) for _ in writers) == [1.0, 2.0]
    # One entry, no temporary file, and it is one writer's whole entry (not a mix of the two).
    assert [p.name for p in entry.parent.iterdir()] == [entry.name]
    loaded = load_entry(entry)
    assert loaded is not None
    value = float(loaded["features"][0, 0])
    assert value in (1.0, 2.0)
    assert torch.equal(loaded["features"], torch.full((rows, 256), value))
    assert torch.equal(loaded["camera"], torch.full((rows,), int(value)))
    assert torch.equal(loaded["instance"], torch.arange(rows))


def test_scene_pre_check_holds_back_the_dataparser_lines(tiny_demo_root: Path, tmp_path: Path, capsys) -> None:
    import shutil
    from types import SimpleNamespace

    import numpy as np

    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig
    from nvsmask3d.scripts.checks import training_dataparser_outputs

    root = tmp_path / "root"
    shutil.copytree(tiny_demo_root, root)
    pose = root / "demo" / "poses" / "3.txt"
    c2w = np.loadtxt(pose)
    c2w[:3, :3] *= 1.001  # tracker noise: the dataparser corrects the rotation and says so
    np.savetxt(pose, c2w)
    config = SimpleNamespace(pipeline=SimpleNamespace(datamanager=SimpleNamespace(
        data=None, dataparser=ReplicaDataParserConfig(data=tmp_path / "elsewhere", sequence="demo"))))
    config.pipeline.datamanager.data = root  # the datamanager's data wins, as when the run loads
    capsys.readouterr()
    outputs = training_dataparser_outputs(config)
    assert capsys.readouterr().out == ""  # printed again when the scene loads, not twice
    assert len(outputs.image_filenames) == 60
    assert config.pipeline.datamanager.dataparser.data == tmp_path / "elsewhere"  # the run config is left as it was
    jpg = root / "demo" / "color" / "7.jpg"
    data = jpg.read_bytes()
    jpg.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserInputError) as exc:
        training_dataparser_outputs(config)
    assert str(exc.value) == (f"{jpg}: truncated JPEG image ({len(data) // 2} bytes, no end marker); restore the "
                              "file from the dataset")
