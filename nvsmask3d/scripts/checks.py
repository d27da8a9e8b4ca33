"""Checks every command runs on its inputs before any rendering or CLIP work: each failure is one
:class:`~nvsmask3d.console.UserInputError` line naming the thing and the fix.

The output checks create the folders an output needs and record them (:func:`created_folders`); when a later
check refuses the run, the command removes them again (:func:`remove_created_folders`), so a refused run leaves
no empty folder behind.

The scene, ground-truth and CLIP modules are imported inside the checks that use them: ``nvsmask3d ap`` and
``nvsmask3d --help`` import this module and must not import torch.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.io import NAME_MAX, fits_file_name
from nvsmask3d.data.scene_metadata import DatasetDefaults, SceneMetadata
from nvsmask3d.data.vocabulary import vocabulary_names
from nvsmask3d.settings.protocols import filled

_created: List[Path] = []
"""Folders the output checks created since :func:`forget_created_folders` (absolute paths, in creation order)."""


def created_folders() -> List[Path]:
    """The folders the output checks created since the last :func:`forget_created_folders`, in creation order."""
    return list(_created)


def forget_created_folders() -> None:
    """Start a new record (a command starts, or its outputs are to stay)."""
    _created.clear()


def remove_created_folders() -> None:
    """Remove the folders the output checks created, deepest first and only while they are still empty (a file
    written into one keeps it); then forget them."""
    for folder in sorted(set(_created), key=lambda p: len(p.parts), reverse=True):
        try:
            folder.rmdir()
        except OSError:
            pass
    _created.clear()


def _make_folder(folder: Path) -> None:
    """``folder.mkdir(parents=True, exist_ok=True)``, recording every folder it creates."""
    folder = Path(os.path.abspath(folder))
    missing = []
    p = folder
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    finally:
        _created.extend(q for q in reversed(missing) if q.is_dir())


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
    Creates the folder (recorded, see :func:`remove_created_folders`). Returns ``path``."""
    path = Path(path)
    if path.is_dir():
        raise UserInputError(f"{option} {path}: is a folder; pass a file name (e.g. {path / 'results.json'})")
    parent = path.parent
    _check_writable_base(path, parent, option)
    try:
        _make_folder(parent)
    except OSError as err:
        raise UserInputError(f"{option} {path}: cannot create {parent} ({err.strerror}); pass another path") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise UserInputError(f"{option} {path}: exists and is not writable; pass another path")
    return path


def check_output_dir(path: Path, option: str) -> Path:
    """``path`` is (or can be created as) a writable folder; created (recorded, see
    :func:`remove_created_folders`). Returns ``path``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserInputError(f"{option} {path}: is a file; pass a folder")
    _check_writable_base(path, path, option)
    try:
        _make_folder(path)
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
    from nvsmask3d.scene import read_run_config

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
    if not fits_file_name(f"{name}_{10 ** 6}.txt"):  # its mask files: pred_mask/<scene>_<i>.txt
        raise UserInputError(
            f"{where}: scene name of {len(name.encode('utf-8', 'surrogateescape'))} bytes is too long to be exported "
            f"(the mask files <scene>_<i>.txt must fit in {NAME_MAX} bytes); rename the scene folder, or drop "
            "--export-predictions"
        )


def check_features_scene_name(name: str, where: str) -> None:
    """A scene name that can name its exported features, ``<scene>_features.npy`` and ``.json``."""
    if not name or name in (".", "..") or "/" in name or os.sep in name or "\0" in name:
        raise UserInputError(f"{where}: scene name {name!r} cannot name its features file; rename the scene folder, "
                             "or drop --export-features")
    if not fits_file_name(f"{name}_features.json"):
        raise UserInputError(f"{where}: scene name of {len(name.encode('utf-8', 'surrogateescape'))} bytes is too "
                             f"long for its features file (<scene>_features.json must fit in {NAME_MAX} bytes); "
                             "rename the scene folder, or drop --export-features")


def check_eval_settings(settings: Any) -> None:
    """An :class:`~nvsmask3d.settings.eval_options.EvalConfig`: its own checks (``validate``: option ranges,
    confidence, template), its vocabulary and SAM weights."""
    settings.validate()
    if settings.vocabulary is not None:
        vocabulary_names(settings.vocabulary)  # an empty or repeated name: one line before any scene is read
    if filled(settings).sam and not Path(settings.sam_checkpoint).is_file():
        raise UserInputError(f"--sam-checkpoint {settings.sam_checkpoint}: not found; pass the SAM weights file")


def check_eval_inputs(command: Any) -> List[Any]:
    """What ``nvsmask3d eval`` checks before any scene is looked at: settings, configs (none twice), the output
    file and the export folder. Returns the run configs (for :func:`check_scenes`)."""
    check_eval_settings(command.settings)
    if not command.load_config:
        raise UserInputError("--load-config: no run given; pass the config.yml of at least one trained scene")
    configs = check_run_configs(command.load_config)
    check_output_file(command.output, "--output")
    if command.export_predictions is not None:
        check_output_dir(command.export_predictions, "--export-predictions")
    return configs


@dataclass(frozen=True)
class CheckedScene:
    """A scene as :func:`check_scenes` found it in its run's dataparser outputs."""

    where: str
    """The ``--load-config`` it came from (messages)."""
    name: str
    """Scene name."""
    dataset: str
    """The scene's dataset profile name."""
    num_points: int
    """Points of the scene (one Gaussian each)."""
    has_ground_truth: bool = False
    """Whether the scene has ground truth (is scored)."""
    defaults: Optional[DatasetDefaults] = None
    """The dataset's evaluation settings (class list, export format), its profile's; None: not read."""


def training_dataparser_outputs(config: Any) -> Any:
    """The training split's ``DataparserOutputs`` of a run config, as nerfstudio's datamanager makes them when the
    run loads, without loading a checkpoint or any image (the dataparser reads poses, image headers and points).
    What the dataparser prints (a warning about dropped frames) is held back, since it is printed again when the
    scene loads; it is shown when the dataparser fails."""
    parser_config = copy.deepcopy(config.pipeline.datamanager.dataparser)
    data = getattr(config.pipeline.datamanager, "data", None)
    if data is not None:  # the datamanager's --data overrides the dataparser's, as when the run loads
        parser_config.data = Path(data)
    capture = CONSOLE.capture()
    try:
        with capture:
            outputs = parser_config.setup().get_dataparser_outputs(split="train")
    except Exception:  # the refusal follows what the dataparser printed (a Ctrl-C is its one line alone)
        CONSOLE.file.write(capture.get())
        raise
    return outputs


def check_scenes(configs: Sequence[Any], paths: Sequence[Path], export: bool) -> List[CheckedScene]:
    """Every scene of a multi-scene ``eval`` before any is loaded or labelled, from its run's dataparser
    outputs: the scene names are distinct (and exportable with ``export``), every ground truth covers its
    scene's points, and all scenes are of one dataset (they are pooled). ``configs``: the run configs of
    ``paths`` (:func:`check_run_configs`). Returns what was found, per scene."""
    from nvsmask3d.data.benchmark_io import read_ground_truth

    checked: List[CheckedScene] = []
    names: Dict[str, str] = {}
    datasets: set = set()
    for config, path in zip(configs, paths):
        where = str(path)
        outputs = training_dataparser_outputs(config)
        meta = SceneMetadata.of(outputs.metadata)
        num_points = int(outputs.metadata["points3D_xyz"].shape[0])
        check_unique_scene(meta.scene_name, names, where)
        if export:
            check_export_scene_name(meta.scene_name, where)
        if meta.gt_path:
            read_ground_truth(meta.gt_path, num_points)
        datasets.add(meta.dataset)
        if len(datasets) > 1:
            raise UserInputError(f"{where}: scenes of different datasets ({sorted(datasets)}) cannot be pooled")
        checked.append(CheckedScene(where, meta.scene_name, meta.dataset, num_points, bool(meta.gt_path),
                                    meta.defaults))
    check_all_or_none_scored(checked)
    return checked


def check_all_or_none_scored(checked: Sequence[CheckedScene]) -> None:
    """Scenes with ground truth and scenes without are not evaluated together: the AP would cover only the
    former, a number for fewer scenes than the command names (the ``ap`` command refuses the same mismatch)."""
    without = [c for c in checked if not c.has_ground_truth]
    if not without or len(without) == len(checked):
        return
    first = without[0]
    more = f" (and {len(without) - 1} more: {', '.join(c.name for c in without[1:])})" if len(without) > 1 else ""
    raise UserInputError(
        f"{first.where}: scene {first.name} has no ground truth{more}, the other scenes have: the AP would cover "
        "only those. Evaluate the scenes without ground truth in a run of their own"
    )


def check_loaded_scene(trained: Any, checked: CheckedScene, others: Sequence[CheckedScene], export: bool) -> None:
    """A scene :func:`check_scenes` checked, once loaded: when its name or point count is not what its
    dataparser gave then (the run's points differ from the dataset's), it is checked again (see
    :func:`check_scene`) against the other scenes' names."""
    if trained.name == checked.name and trained.scene.points.shape[0] == checked.num_points:
        return
    check_scene(trained, checked.where, {c.name: c.where for c in others if c is not checked}, export)


def check_scene(trained: Any, where: str, seen: Dict[str, str], export: bool) -> None:
    """A loaded scene, before its labelling: its name is new (and exportable with ``export``), and its ground
    truth covers its points."""
    check_unique_scene(trained.name, seen, where)
    if export:
        check_export_scene_name(trained.name, where)
    gt_path = trained.metadata.gt_path
    if gt_path:
        from nvsmask3d.data.benchmark_io import read_ground_truth

        read_ground_truth(gt_path, trained.scene.points.shape[0])
