"""Hostile files are bounded work: one line each, before anything is allocated or written beyond their size.

A run's ``config.yml`` with an alias bomb, a recursive alias, deep nesting or megabytes of text; a PLY header that
claims 10¹² vertices; a NUL byte in a listed ``file_path``; a pose finite in float64 but not in the float32 cameras.
Each goes through the real command (``nvsmask3d eval``, ``ns-train nvsmask3d``), which exits 2 with one ``error:``
line, and the user's files (the dataset scene, the run) are byte-identical afterwards. The config.yml that passed
the check is the one nerfstudio sets up: a file swapped after the check is never read.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers.refused_inputs import tree_digest as checksums

from nvsmask3d.console import UserInputError

FIX = "pass the config.yml that ns-train nvsmask3d wrote in the run's folder"


@pytest.fixture(scope="module")
def run(tiny_demo_root: Path, tmp_path_factory) -> SimpleNamespace:
    """A 2-step nvsmask3d run on the tiny demo scene: its folder and config.yml."""
    from nvsmask3d.train_run import build_trainer_config, train

    config = build_trainer_config(tiny_demo_root, "demo", tmp_path_factory.mktemp("hostile_run"), steps=2,
                                  rasterizer="torch", device_type="cpu", timestamp="t")
    train(config)
    return SimpleNamespace(folder=config.get_base_dir(), config=config.get_base_dir() / "config.yml")


@pytest.fixture
def run_copy(run, tmp_path: Path) -> SimpleNamespace:
    """A private copy of the run folder (its config.yml still names the run's checkpoints, by absolute path)."""
    folder = tmp_path / "run"
    shutil.copytree(run.folder, folder)
    return SimpleNamespace(folder=folder, config=folder / "config.yml")


def laughs(levels: int, fanout: int) -> str:
    """YAML lines ``l0: &l0 [x, x, ...]``, ``l1: &l1 [*l0, *l0, ...]``, ...: ``fanout ** levels`` nodes once the
    aliases are expanded, with ``fanout * (levels - 1)`` aliases in the text."""
    lines = [f"l0: &l0 [{', '.join(['x'] * fanout)}]"]
    lines += [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * fanout)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def with_lines_after_the_tag(config: Path, text: str, sequence: str = None) -> None:
    """Insert top-level YAML ``text`` right after the config's first line (its class tag); ``sequence``: the
    dataparser's ``sequence`` set to that YAML value (an alias of the inserted text, which its repr expands)."""
    head, rest = config.read_text().split("\n", 1)
    if sequence is not None:
        assert "      sequence: demo\n" in rest
        rest = rest.replace("      sequence: demo\n", f"      sequence: {sequence}\n")
    config.write_text(f"{head}\n{text}{rest}")


# ----------------------------------------------------------------------------------------------------------------
# config.yml
# ----------------------------------------------------------------------------------------------------------------

_BAD_CONFIGS = {
    # 3 ** 19 = 10⁹ nodes under 55 aliases (nerfstudio's 5 beside them): what the dataparser's repr expanded
    "alias bomb": (lambda c: with_lines_after_the_tag(c, laughs(19, 3), sequence="*l18"),
                   "ComposerError: line 12: more than 100000 nodes once its aliases are expanded (an alias bomb?); a "
                   "run config has a few hundred"),
    "many aliases": (lambda c: with_lines_after_the_tag(c, laughs(3, 40)),
                     "ComposerError: line 4: more than 64 aliases (*name); a run config has a few"),
    "recursive alias": (lambda c: with_lines_after_the_tag(c, "loop: &loop [x, *loop]\n"),
                        "ComposerError: line 2: a recursive alias (a node that holds itself); a run config has none"),
    "deep nesting": (lambda c: with_lines_after_the_tag(c, "deep: " + "[" * 200 + "]" * 200 + "\n"),
                     "ComposerError: line 2: nested more than 64 levels deep; a run config has a few"),
}


@pytest.mark.parametrize("case", sorted(_BAD_CONFIGS))
def test_eval_refuses_a_config_yml_that_is_unbounded_work_in_one_line(cli, run_copy, tmp_path: Path,
                                                                      tiny_demo_root: Path, case: str) -> None:
    damage, reason = _BAD_CONFIGS[case]
    damage(run_copy.config)
    before, dataset = checksums(run_copy.folder), checksums(tiny_demo_root)
    out = tmp_path / "out" / "results.json"
    result = cli("eval", "--load-config", run_copy.config, "--output", out)
    assert (result.code, result.lines) == (2, [
        f"error: {run_copy.config}: not a readable nerfstudio config.yml ({reason}; {FIX})"])
    assert checksums(run_copy.folder) == before and checksums(tiny_demo_root) == dataset
    assert not (tmp_path / "out").exists()


def test_eval_refuses_a_config_yml_of_megabytes_without_reading_it_whole(cli, run_copy, tmp_path: Path) -> None:
    from nvsmask3d.data.run_config_yaml import MAX_BYTES

    with run_copy.config.open("a") as f:
        f.write("#" * MAX_BYTES + "\n")  # a valid YAML comment: only the size is wrong
    before = checksums(run_copy.folder)
    result = cli("eval", "--load-config", run_copy.config, "--output", tmp_path / "out" / "results.json")
    assert (result.code, result.lines) == (2, [
        f"error: {run_copy.config}: larger than {MAX_BYTES} bytes, not a run config ({FIX})"])
    assert checksums(run_copy.folder) == before and not (tmp_path / "out").exists()


def test_eval_refuses_a_config_yml_whose_dataparser_option_is_out_of_range(cli, run_copy, tmp_path: Path) -> None:
    text = run_copy.config.read_text()
    assert "      frame_stride: null\n" in text  # the dataset's own stride
    run_copy.config.write_text(text.replace("      frame_stride: null\n", "      frame_stride: 0\n"))
    before = checksums(run_copy.folder)
    result = cli("eval", "--load-config", run_copy.config, "--output", tmp_path / "out" / "results.json")
    assert (result.code, result.lines) == (2, [
        f"error: {run_copy.config}: the run's dataparser option --frame-stride must be in [1, 10000], got 0 ({FIX})"])
    assert checksums(run_copy.folder) == before and not (tmp_path / "out").exists()


def test_a_config_yml_swapped_after_the_check_is_never_read(run_copy, monkeypatch, tmp_path: Path) -> None:
    """The scene is set up from the config that was checked: nerfstudio's ``eval_setup`` would read the file a
    second time with PyYAML's unsafe loader, which runs what a swapped file names."""
    from nvsmask3d import scene

    marker = tmp_path / "code-ran"
    original = run_copy.config.read_bytes()
    real_read = scene.read_run_config

    def read_then_swap(path):
        config = real_read(path)
        Path(path).write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")  # right after the check
        return config

    monkeypatch.setattr(scene, "read_run_config", read_then_swap)
    trained = scene.load_trained_scene(run_copy.config)
    assert trained.name == "demo" and trained.scene.points.shape[0] > 0
    assert not marker.exists()
    assert run_copy.config.read_bytes() != original  # the swap happened; nothing read it


# ----------------------------------------------------------------------------------------------------------------
# Dataset files through ns-train nvsmask3d
# ----------------------------------------------------------------------------------------------------------------


def ns_train(capsys, *args) -> SimpleNamespace:
    """``ns-train nvsmask3d ARGS`` in this process, as its console script runs: tyro's parse, nerfstudio's
    ``main``; an uncaught error goes through the hook every ``ns-*`` process exits with (one line, status 2).
    Returns the exit status, the output lines and the ``error:`` lines."""
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion
    from nerfstudio.scripts.train import main

    from nvsmask3d.console import _user_error_hook

    config = tyro.cli(AnnotatedBaseConfigUnion, args=["nvsmask3d", *(str(a) for a in args)])
    capsys.readouterr()
    code = 0
    try:
        main(config)
    except SystemExit as exc:
        code = exc.code
    except UserInputError as err:
        code = _user_error_hook(type(err), err, err.__traceback__)
    out = capsys.readouterr()
    lines = [line for line in (out.out + out.err).splitlines() if line.strip()]
    return SimpleNamespace(code=code, lines=lines, errors=[line for line in lines if line.startswith("error:")])


def _train_args(data: Path, out: Path, *more) -> list:
    return ["--output-dir", out, "--vis", "tensorboard", "--machine.device-type", "cpu", "--max-num-iterations", "2",
            "--pipeline.model.rasterizer", "torch", *more, "--data", data]


@pytest.fixture
def demo_copy(tiny_demo_root: Path, tmp_path: Path) -> Path:
    """A private copy of the demo dataset root; the scene is ``demo``."""
    root = tmp_path / "replica"
    shutil.copytree(tiny_demo_root, root)
    return root


def test_ns_train_refuses_a_ply_header_of_a_trillion_vertices_before_allocating(capsys, demo_copy: Path,
                                                                               tmp_path: Path) -> None:
    mesh = demo_copy / "demo" / "demo_mesh.ply"
    mesh.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\n"
                     b"property float z\nend_header\n0 0 0\n")
    before = checksums(demo_copy)
    result = ns_train(capsys, *_train_args(demo_copy / "demo", tmp_path / "out"))
    assert result.code == 2 and "Traceback" not in "\n".join(result.lines)
    assert result.errors == [f"error: {mesh}: PLY header declares 1000000000000 'vertex' elements, more than the "
                             "file's 6 bytes of data can hold (truncated or damaged); re-export the file"]
    assert checksums(demo_copy) == before
    assert list((tmp_path / "out").rglob("*.ckpt")) == []


def test_a_binary_ply_cut_short_is_refused_by_its_counts(tmp_path: Path, tiny_demo_root: Path) -> None:
    from nvsmask3d.data.io import read_ply_points

    mesh = tmp_path / "mesh.ply"
    data = (tiny_demo_root / "demo" / "demo_mesh.ply").read_bytes()
    header_end = data.index(b"end_header\n") + len(b"end_header\n")
    mesh.write_bytes(data[:header_end + 100])
    with pytest.raises(UserInputError) as err:
        read_ply_points(mesh)
    assert str(err.value).startswith(f"{mesh}: PLY header declares ")
    assert str(err.value).endswith(" elements, more than the file's 100 bytes of data can hold (truncated or "
                                   "damaged); re-export the file")
    xyz, _ = read_ply_points(tiny_demo_root / "demo" / "demo_mesh.ply")  # the whole file still reads
    assert len(xyz) > 0


def test_ns_train_refuses_a_nul_byte_in_a_listed_file_path_by_name(capsys, tiny_demo_root: Path,
                                                                   tmp_path: Path) -> None:
    from nvsmask3d.testing.capture import write_capture_from_demo

    capture = write_capture_from_demo(tiny_demo_root, "demo", tmp_path / "capture")
    listing = capture / "transforms.json"
    meta = json.loads(listing.read_text())
    meta["frames"][2]["file_path"] = "images/frame\u000000003.jpg"
    listing.write_text(json.dumps(meta))
    before = checksums(capture)
    result = ns_train(capsys, *_train_args(capture, tmp_path / "out", "nvsmask3d-capture"))
    assert result.code == 2 and "Traceback" not in "\n".join(result.lines)
    assert result.errors == [
        f"error: {capture}/images/frame\\x0000003.jpg: file_path of {listing} frame 2 cannot name a file (it holds "
        "a NUL byte); correct it where it is listed"]
    assert checksums(capture) == before


def test_ns_train_refuses_a_pose_beyond_float32_naming_the_frame(capsys, demo_copy: Path, tmp_path: Path) -> None:
    pose = demo_copy / "demo" / "poses" / "3.txt"
    c2w = np.loadtxt(pose)
    c2w[0, 3] = 1e308  # finite in float64 (the text file), inf in the float32 cameras
    np.savetxt(pose, c2w)
    before = checksums(demo_copy)
    result = ns_train(capsys, *_train_args(demo_copy / "demo", tmp_path / "out"))
    assert result.code == 2 and "Traceback" not in "\n".join(result.lines)
    assert result.errors == [
        f"error: {demo_copy / 'demo'}: poses/3.txt: 1e+308 does not fit in float32 (at most 3.4e+38), in which the "
        "cameras hold poses (not a usable pose); fix the pose or remove the frame"]
    assert checksums(demo_copy) == before
    assert list((tmp_path / "out").rglob("*.ckpt")) == []
