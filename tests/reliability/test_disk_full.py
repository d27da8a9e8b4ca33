"""A full disk, end to end through ``nvsmask3d eval`` on the demo scene: one ``error:`` line naming the path and
the bytes needed, exit status 2, the outputs that fit still written, the feature cache only warned about, and an
earlier export left byte for byte as it was, with no staging or partial file beside it."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Dict, List

import pytest
import torch
from helpers.runs import run_copy

from nvsmask3d.data import io as dio

CACHE = "nvsmask3d_cache"


class _LimitedHandle:
    """A file handle on the simulated disk: a write past the space left writes what fits, then fails with
    ENOSPC, as the kernel's write does."""

    def __init__(self, handle, disk: "FullDisk") -> None:
        self._handle, self._disk = handle, disk

    def write(self, data) -> int:
        data = bytes(data)
        room = self._disk.free - self._disk.written
        if len(data) > room:
            self._handle.write(data[: max(room, 0)])
            self._disk.written += max(room, 0)
            self._disk.refused.append(len(data))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._disk.written += len(data)
        return self._handle.write(data)

    def __getattr__(self, name):
        return getattr(self._handle, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._handle.close()


class FullDisk:
    """Files opened for writing under ``root`` live on a disk that had ``free`` bytes left when the test began;
    the free space reported for paths under ``root`` is that less what is still stored there now."""

    def __init__(self, monkeypatch, root: Path, free: int = 0) -> None:
        self.root, self.free, self.written, self.refused = Path(root).resolve(), free, 0, []
        self._stored_at_start = self._stored()
        real_fdopen, real_free_bytes = os.fdopen, dio.free_bytes

        def fdopen(fd, *args, **kwargs):
            handle = real_fdopen(fd, *args, **kwargs)
            if self._under_root(Path(os.readlink(f"/proc/self/fd/{handle.fileno()}"))):
                return _LimitedHandle(handle, self)
            return handle

        def free_bytes(path: Path):
            if self._under_root(Path(path).resolve()):
                return max(self.free - (self._stored() - self._stored_at_start), 0)
            return real_free_bytes(path)

        monkeypatch.setattr(os, "fdopen", fdopen)
        monkeypatch.setattr(dio, "free_bytes", free_bytes)

    def _under_root(self, path: Path) -> bool:
        return path == self.root or self.root in path.parents

    def _stored(self) -> int:
        return sum(p.stat().st_size for p in self.root.rglob("*") if p.is_file()) if self.root.is_dir() else 0


def _tree(folder: Path) -> Dict[str, bytes]:
    """Every file under ``folder`` (hidden ones included) by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _errors(result) -> List[str]:
    assert not any("Traceback" in line for line in result.lines), result.text
    return [line for line in result.lines if line.startswith("error:")]


@pytest.fixture
def run_config(tiny_trained_demo, tmp_path: Path) -> Path:
    _, config_path = tiny_trained_demo
    return run_copy(config_path, tmp_path)


def test_full_feature_cache_is_one_warning_and_results_are_written(cli, run_config, tiny_clip_args,
                                                                   monkeypatch, tmp_path: Path) -> None:
    cache = run_config.parent / CACHE
    cache.mkdir()
    disk = FullDisk(monkeypatch, cache, free=0)
    out = tmp_path / "results" / "r.json"
    r = cli("eval", "--load-config", run_config, "--output", out, *tiny_clip_args)
    assert r.code == 0, r.text
    assert _errors(r) == []
    entry_size, labels_size = disk.refused
    warnings = [line for line in r.lines if line.startswith("warning:")]
    assert len(warnings) == 2, r.text
    assert warnings[0].startswith(f"warning: {cache}/features_") and warnings[0].endswith(
        f".pt: prompt features not cached: no space left on the device (needs about {dio.format_bytes(entry_size)},"
        " 0 B free); the evaluation goes on without the cache")
    assert warnings[1].startswith(f"warning: {cache}/labels_") and warnings[1].endswith(
        f".json: labels not cached: no space left on the device (needs about {dio.format_bytes(labels_size)},"
        " 0 B free)")
    report = json.loads(out.read_text())
    assert report["results"]["AP"] >= 0 and report["scenes"]["demo"]["cached_features"] is False
    assert list(cache.iterdir()) == []  # no temporary file left


def test_full_disk_at_output_is_one_line_and_the_export_is_still_written(cli, run_config, tiny_clip_args,
                                                                          monkeypatch, tmp_path: Path) -> None:
    out, export = tmp_path / "results" / "r.json", tmp_path / "pred"
    out.parent.mkdir()
    disk = FullDisk(monkeypatch, out.parent, free=0)
    r = cli("eval", "--load-config", run_config, "--output", out, "--export-predictions", export, *tiny_clip_args)
    assert r.code == 2, r.text
    needed_csv, needed = disk.refused  # the labels CSV beside results.json, then results.json
    assert needed > 1000 and needed_csv > 0  # results.json, the whole of it
    csv = out.with_name("r_labels.csv")
    assert _errors(r) == [f"error: {csv}: no space left on the device (needs about {dio.format_bytes(needed_csv)}, "
                          "0 B free); free some space or pass another --output",
                          f"error: {out}: no space left on the device (needs about {dio.format_bytes(needed)}, "
                          "0 B free); free some space or pass another --output"]
    assert r.lines[-1] == _errors(r)[1]
    assert list(out.parent.iterdir()) == []  # neither results.json, nor the CSV, nor a temporary file
    lines = (export / "demo.txt").read_text().splitlines()
    assert len(lines) == len(list((export / "pred_mask").iterdir())) > 0
    assert [p.name for p in export.iterdir() if p.name.startswith(".")] == [".nvsmask3d-owner.json"]  # no staging


def test_full_disk_in_the_middle_of_a_re_export_keeps_the_earlier_export(cli, run_config, tiny_clip_args,
                                                                        monkeypatch, tmp_path: Path) -> None:
    out, export = tmp_path / "r.json", tmp_path / "pred"
    # The earlier export: the ground-truth instances as proposals (other masks, other labels than the re-export).
    r = cli("eval", "--load-config", run_config, "--output", out, "--export-predictions", export, "--proposals",
            "gt", *tiny_clip_args)
    assert r.code == 0, r.text
    before = _tree(export)
    num_points = len(before["pred_mask/demo_0.txt"]) // 2
    out.unlink()

    # Room for three and a half masks: the re-export fails while writing its fourth mask.
    free = 7 * num_points
    disk = FullDisk(monkeypatch, export, free=free)
    r = cli("eval", "--load-config", run_config, "--output", out, "--export-predictions", export, *tiny_clip_args)
    assert r.code == 2, r.text
    assert disk.refused == [2 * num_points] and disk.written == free  # a fourth mask was cut half-way
    (line,) = _errors(r)
    assert r.lines[-1] == line
    prefix = f"error: {export}: no space left on the device (needs about "
    assert line.startswith(prefix) and line.endswith(
        f", {dio.format_bytes(free)} free); free some space or pass another --export-predictions"), line
    assert _tree(export) == before  # byte for byte; no staging folder, no cut mask, no temporary file
    assert json.loads(out.read_text())["results"] is not None  # results.json is on another disk: written

    # With room again the same re-export replaces the earlier one whole; it is what the message said it needed.
    disk.free = 1 << 40
    r = cli("eval", "--load-config", run_config, "--output", out, "--export-predictions", export, *tiny_clip_args)
    assert r.code == 0, r.text
    after = _tree(export)
    assert after.pop(".nvsmask3d-owner.json") == before[".nvsmask3d-owner.json"]  # the folder's marker, kept
    assert after != before and not any(name.startswith(".") for name in after)
    masks = [ln.split()[0] for ln in after["demo.txt"].decode().splitlines()]
    assert sorted(masks) == sorted(name for name in after if name != "demo.txt")
    assert line == f"{prefix}{dio.format_bytes(sum(map(len, after.values())))}, {dio.format_bytes(free)} free); " \
                   "free some space or pass another --export-predictions"


def test_full_disk_everywhere_is_one_line_per_output(cli, run_config, tiny_clip_args, monkeypatch,
                                                     tmp_path: Path) -> None:
    disk_root = tmp_path / "full"
    disk_root.mkdir()
    out, export = disk_root / "r.json", disk_root / "pred"
    FullDisk(monkeypatch, disk_root, free=0)
    r = cli("eval", "--load-config", run_config, "--output", out, "--export-predictions", export, *tiny_clip_args)
    assert r.code == 2, r.text
    errors = _errors(r)
    assert len(errors) == 3 and r.lines[-1] == errors[2]
    assert errors[0].startswith(f"error: {export}: no space left on the device (needs about ")
    assert errors[0].endswith(", 0 B free); free some space or pass another --export-predictions")
    for error, path in zip(errors[1:], (out.with_name("r_labels.csv"), out)):  # the labels CSV, results.json
        assert error.startswith(f"error: {path}: no space left on the device (needs about ")
        assert error.endswith(", 0 B free); free some space or pass another --output")
    assert _tree(disk_root) == {}  # nothing half-written: the export folder may exist, but empty


def test_a_full_disk_inside_torch_save_is_found_behind_its_runtime_error(tmp_path: Path) -> None:
    """torch.save into a real file that cannot grow raises a RuntimeError; the OSError behind it is the cause."""
    handle = open("/dev/full", "wb")  # noqa: SIM115 - closed below, where its own flush fails too
    with pytest.raises(RuntimeError) as raw:
        torch.save({"a": torch.zeros(100_000)}, handle)
    with pytest.raises(OSError):
        handle.close()
    assert dio.full_disk_cause(raw.value).errno == errno.ENOSPC
    with pytest.raises(dio.DiskFullError) as caught, dio.full_disk_reported(tmp_path / "x.pt", 12_345_678,
                                                                             option="--output"):
        raise raw.value
    free = dio.format_bytes(dio.free_bytes(tmp_path))
    assert str(caught.value) == (f"{tmp_path / 'x.pt'}: no space left on the device (needs about 12.3 MB, {free} "
                                 "free); free some space or pass another --output")


def test_disk_full_wording() -> None:
    assert [dio.format_bytes(n) for n in (0, 999, 1000, 1499, 999_949, 999_960, 12_345_678, 4 * 10**12)] == [
        "0 B", "999 B", "1.0 kB", "1.5 kB", "999.9 kB", "1.0 MB", "12.3 MB", "4.0 TB"]
    quota = dio.DiskFullError(Path("/x/r.json"), 2048, errno.EDQUOT, option="--output")
    assert str(quota) == "/x/r.json: disk quota exceeded (needs about 2.0 kB); free some space or pass another --output"
    # Other write failures are left as they are.
    with pytest.raises(PermissionError), dio.full_disk_reported(Path("/x"), 1):
        raise PermissionError(errno.EACCES, "Permission denied")


def test_unwritable_feature_cache_is_one_warning(tmp_path: Path, capsys, monkeypatch) -> None:
    from nvsmask3d.eval import feature_cache

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(dio.tempfile, "mkstemp", read_only)
    entry = tmp_path / "features_x.pt"
    assert feature_cache.store_entry(entry, torch.rand(2, 4), torch.zeros(2, dtype=torch.bool), torch.arange(2),
                                     torch.arange(2)) is False
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert lines == [f"warning: {entry}: prompt features not cached: Read-only file system; the evaluation goes on "
                     "without the cache"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_a_full_disk_at_a_checkpoint_is_one_line_and_leaves_no_staging(tiny_demo_root: Path, tmp_path: Path,
                                                                       monkeypatch) -> None:
    """torch's zip writer reports a write that did not fit as "file write failed" (no errno): with the disk full
    that is the one line of a full disk, naming the checkpoint folder, and the staging folder is gone."""
    import torch

    import nvsmask3d.data.io as dio
    import nvsmask3d.trainer as trainer_module
    from nvsmask3d.data.io import DiskFullError
    from nvsmask3d.train_run import build_trainer_config, train

    def no_room(*args, **kwargs):
        raise RuntimeError("[enforce fail at inline_container.cc:664] . unexpected pos 64 vs 0 "
                           "PytorchStreamWriter failed writing file data/0: file write failed")

    config = build_trainer_config(tiny_demo_root, "demo", tmp_path / "out", steps=2, rasterizer="torch",
                                  device_type="cpu", timestamp="t")
    monkeypatch.setattr(torch, "save", no_room)
    monkeypatch.setattr(dio, "free_bytes", lambda path: 0)
    monkeypatch.setattr(trainer_module, "free_bytes", lambda path: 0)
    with pytest.raises(DiskFullError) as err:
        train(config)
    models = config.get_base_dir() / "nerfstudio_models"
    assert str(err.value) == (f"{models}: no space left on the device (0 B free); free some space or pass another "
                              "--output-dir")
    run = config.get_base_dir()
    assert not list(models.glob("*.ckpt")) and not [p for p in run.iterdir() if p.name.startswith(".saving")]
