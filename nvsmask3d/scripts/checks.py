"""Checks every command runs on its inputs before any rendering or CLIP work: each failure is one
:class:`~nvsmask3d.console.UserInputError` line naming the thing and the fix."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from nvsmask3d.console import UserInputError
from nvsmask3d.data.benchmark_io import read_ids
from nvsmask3d.features.clip import format_text
from nvsmask3d.scene import read_run_config


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable_base(path: Path, folder: Path, option: str) -> None:
    """The nearest existing ancestor of ``folder`` (the folder ``path`` will be written into) is a writable
    folder."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise UserInputError(f"{option} {path}: {base} is a file, not a folder; pass a path inside a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UserInputError(f"{option} {path}: {base} is not writable; pass a path in a writable folder")


def check_output_file(path: Path, option: str) -> Path:
    """``path`` can be written as a file: not a folder, its folder exists or can be created, and is writable.
    Creates the folder. Returns ``path``."""
    path = Path(path)
    if path.is_dir():
        raise UserInputError(f"{option} {path}: is a folder; pass a file name (e.g. {path / 'results.json'})")
    parent = path.parent
    _check_writable_base(path, parent, option)
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserInputError(f"{option} {path}: cannot create {parent} ({err.strerror}); pass another path") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise UserInputError(f"{option} {path}: exists and is not writable; pass another path")
    return path


def check_output_dir(path: Path, option: str) -> Path:
    """``path`` is (or can be created as) a writable folder; created. Returns ``path``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserInputError(f"{option} {path}: is a file; pass a folder")
    _check_writable_base(path, path, option)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserInputError(f"{option} {path}: cannot create it ({err.strerror}); pass another folder") from None
    return path


def _scene_identity(config: Any) -> Tuple[str, Optional[str]]:
    parser = config.pipeline.datamanager.dataparser
    data = getattr(parser, "data", None)
    return (str(Path(data).resolve()) if data is not None else "", getattr(parser, "sequence", None))


def check_run_configs(paths: Sequence[Path]) -> List[Any]:
    """Every ``--load-config`` readable (see :func:`read_run_config`), none given twice, no scene trained twice
    (the same dataset folder and sequence). Returns the configs."""
    seen: Dict[Path, Path] = {}
    scenes: Dict[Tuple[str, Optional[str]], Path] = {}
    configs = []
    for path in paths:
        resolved = Path(path).resolve()
        if resolved in seen:
            raise UserInputError(f"--load-config {path}: given twice; pass each scene once")
        seen[resolved] = Path(path)
        config = read_run_config(path)
        ident = _scene_identity(config)
        if ident in scenes and len(paths) > 1:
            name = ident[1] or Path(ident[0]).name
            raise UserInputError(
                f"--load-config {path}: scene {name} is also the scene of {scenes[ident]}; pass each scene once"
            )
        scenes[ident] = Path(path)
        configs.append(config)
    return configs


def check_unique_scene(name: str, seen: Dict[str, str], where: str) -> None:
    """A scene name not met before (pooled scenes must be distinct); records it."""
    if name in seen:
        raise UserInputError(f"{where}: scene {name} is also the scene of {seen[name]}; pass each scene once")
    seen[name] = where


def check_export_scene_name(name: str, where: str) -> None:
    """A scene name the benchmark formats can hold (their file names): non-empty, no spaces, no separators."""
    if not name or any(ch.isspace() for ch in name) or "/" in name or os.sep in name:
        raise UserInputError(
            f"{where}: scene name {name!r} cannot be exported (the benchmark files need a name without spaces or "
            f"path separators); rename the scene folder, or drop --export-predictions"
        )


def check_template(template: Optional[str]) -> None:
    """A text template with exactly one ``{}`` (see :func:`nvsmask3d.features.clip.format_text`)."""
    format_text("x", template)


def check_range(option: str, value: Optional[float], low: Optional[float] = None, high: Optional[float] = None,
                low_open: bool = False) -> None:
    """``value`` (when given) within [low, high] (``low_open``: (low, high])."""
    if value is None:
        return
    if value != value:  # NaN
        raise UserInputError(f"{option} must be a number, got {value}")
    if low is not None and (value <= low if low_open else value < low):
        raise UserInputError(f"{option} must be {'>' if low_open else '>='} {low}, got {value}")
    if high is not None and value > high:
        raise UserInputError(f"{option} must be <= {high}, got {value}")


def check_eval_settings(settings: Any) -> None:
    """The option ranges of an :class:`~nvsmask3d.eval.labelling.EvalConfig` beyond its own ``validate``."""
    settings.validate()
    check_range("--depth-threshold", settings.depth_threshold, 0.0, low_open=True)
    check_template(settings.template)
    if settings.sam and settings.sam_checkpoint is not None and not Path(settings.sam_checkpoint).is_file():
        raise UserInputError(f"--sam-checkpoint {settings.sam_checkpoint}: not found; pass the SAM weights file")


def check_eval_inputs(command: Any) -> None:
    """Everything ``nvsmask3d eval`` can check before the first scene is loaded: settings, configs, scene
    uniqueness, the output file and the export folder."""
    check_eval_settings(command.settings)
    if not command.load_config:
        raise UserInputError("--load-config: no run given; pass the config.yml of at least one trained scene")
    check_run_configs(command.load_config)
    check_output_file(command.output, "--output")
    if command.export_predictions is not None:
        check_output_dir(command.export_predictions, "--export-predictions")


def check_scene(trained: Any, where: str, seen: Dict[str, str], export: bool) -> None:
    """A loaded scene, before its labelling: its name is new (and exportable with ``export``), and its ground
    truth covers its points."""
    check_unique_scene(trained.name, seen, where)
    if export:
        check_export_scene_name(trained.name, where)
    gt_path = trained.metadata.gt_path
    if gt_path:
        read_ids(gt_path, trained.scene.points.shape[0])
