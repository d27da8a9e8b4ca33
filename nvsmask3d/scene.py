"""A trained nvsmask3d scene as tensors: the one adapter from a trained pipeline (or its ``config.yml``) to what the
view, prompt and labelling stages read (docs/method.md#scene-representation).

:class:`TrainedScene` holds the trained model, the training cameras with their points and depth
(:class:`~nvsmask3d.nvs.views.SceneCameras`) and the dataparser's :class:`~nvsmask3d.data.scene_metadata.SceneMetadata`;
the dataset (and with it the paper's defaults) comes from that record, never from the dataparser's class.
"""

from __future__ import annotations

import contextlib
import re
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, List, Literal, Optional

import numpy as np
import torch
from jaxtyping import Bool, Float
from PIL import Image
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError, exception_line
from nvsmask3d.data.benchmark_io import read_ids
from nvsmask3d.data.depth import sensor_depth_raw
from nvsmask3d.data.io import read_ply_points
from nvsmask3d.data.proposals import Proposals, filter_proposals, load_proposals, proposals_from_ground_truth
from nvsmask3d.data.run_config_yaml import MAX_BYTES, load_run_config_text
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.data.untrusted import allow_numpy_in_checkpoints, refused_torch_load
from nvsmask3d.data.vocabulary import labelling_classes, vocabulary_names
from nvsmask3d.datasets.registry import get_class_list, plugin_modules
from nvsmask3d.nvs.views import SceneCameras
from nvsmask3d.nvs.visibility import RENDER_DEPTH_CHUNK, render_depth_maps
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.proposal_filter import ProposalFilterConfig
from nvsmask3d.settings.ranges import check_options
from nvsmask3d.settings.run import RunSettings, resolve_run_settings

if TYPE_CHECKING:  # the model imports nerfstudio; the scene record and the labelling stages do not need it
    from nvsmask3d.model import NVSMask3DModel

DepthSource = Literal["sensor", "rendered"]


@dataclass
class TrainedScene:
    """What the view, prompt and labelling stages need from a trained scene."""

    model: NVSMask3DModel
    """The trained anchored-Gaussian model (Gaussian i = point i); it renders the interpolated views."""
    scene: SceneCameras
    """The training cameras (poses, intrinsics, image size), the points and the depth maps of the visibility test."""
    metadata: SceneMetadata
    """The dataparser's record of the scene (dataset, name, proposals, ground truth, depth files)."""
    image_filenames: List[Path]
    """Dataset image of every training camera."""
    cache_dir: Optional[Path] = None
    """Where prompt features are cached (beside the run's config.yml); None: no caching."""
    checkpoint_dir: Optional[Path] = None
    """The run's checkpoints (part of the cache key)."""
    depth_source: Optional[DepthSource] = None
    """The depth of the visibility test: 'sensor' (the dataset's maps) or 'rendered' (from the Gaussians)."""
    model_lock: Optional[AbstractContextManager] = None
    """Held around every render (the viewer's train lock, so that renders never interleave with the viewer's);
    None: renders run unguarded."""

    @property
    def dataset(self) -> str:
        """The scene's dataset profile name (its settings: ``metadata.defaults``)."""
        return self.metadata.dataset

    @property
    def name(self) -> str:
        """Scene name (results, exports, messages)."""
        return self.metadata.scene_name

    def load_image(self, camera: int) -> Tensor:
        """[H, W, 3] uint8 dataset image of a training camera."""
        with Image.open(self.image_filenames[camera]) as im:
            return torch.from_numpy(np.array(im.convert("RGB")))

    def render(
        self,
        c2w: Float[Tensor, "c 3 4"],
        K: Float[Tensor, "c 3 3"],
        width: int,
        height: int,
        point_mask: Optional[Bool[Tensor, " n"]] = None,
        depth_only: bool = False,
    ) -> dict:
        """The model's ``render_poses`` (the views stage's RenderFn); see :func:`render_locked`."""
        return render_locked(self.model, self.model_lock, c2w, K, width, height, point_mask, depth_only=depth_only)


def run_settings(trained: TrainedScene, options: EvalConfig) -> RunSettings:
    """The scene's :class:`~nvsmask3d.settings.run.RunSettings`: the command's options with the scene's dataset
    defaults filled in. The one place a scene's settings are resolved; results.json and the caches record it.
    Whether the scene is scored (:func:`scene_is_scored`) decides the confidence the options leave unset."""
    meta = trained.metadata
    vocabulary = tuple(vocabulary_names(options.vocabulary)) if options.vocabulary is not None else None
    return resolve_run_settings(options, meta.defaults, trained.dataset, meta.has_sensor_depth, vocabulary,
                                scored=scene_is_scored(trained, options), unit_scale=meta.unit_scale)


def scene_is_scored(trained: TrainedScene, options: EvalConfig) -> bool:
    """Whether AP is computed for the scene under ``options``: it has ground truth, and every ``--vocabulary`` name
    is a class of its dataset's list (:func:`~nvsmask3d.data.vocabulary.labelling_classes`, as ``eval`` decides;
    ``eval`` evaluates scored and unscored scenes only apart, so this is the command's answer too)."""
    meta = trained.metadata
    dataset = get_class_list(meta.defaults.class_list)
    return labelling_classes(options.vocabulary, dataset, bool(meta.gt_path))[1] is None


def render_locked(
    model: NVSMask3DModel,
    lock: Optional[AbstractContextManager],
    c2w: Float[Tensor, "c 3 4"],
    K: Float[Tensor, "c 3 3"],
    width: int,
    height: int,
    point_mask: Optional[Bool[Tensor, " n"]] = None,
    depth_only: bool = False,
) -> dict:
    """``model.render_poses`` in eval mode under ``lock`` (None: no lock); the model's train/eval mode is restored
    afterwards (the viewer switches modes between its own frames)."""
    with lock if lock is not None else contextlib.nullcontext():
        was_training = model.training
        model.eval()
        try:
            return model.render_poses(c2w, K, width, height, point_mask, depth_only=depth_only)
        finally:
            model.train(was_training)


def read_run_config(path: Path):
    """The nerfstudio ``TrainerConfig`` of a trained nvsmask3d run's ``config.yml``; a missing, empty, truncated,
    binary, foreign or hostile file (code in its tags, an alias bomb, more than
    :data:`~nvsmask3d.data.run_config_yaml.MAX_BYTES`) is one line, as is a dataparser option out of its range.
    Hand the returned config to :func:`load_trained_scene`: nerfstudio's own loader would read the file again."""
    import yaml
    from nerfstudio.engine.trainer import TrainerConfig

    path = Path(path)
    fix = "pass the config.yml that ns-train nvsmask3d wrote in the run's folder"
    if not path.is_file():
        raise UserInputError(f"{path}: not found ({fix})")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)  # at most: a file of gigabytes is not read whole
    except OSError as err:
        raise UserInputError(f"{path}: unreadable ({err.strerror}; {fix})") from None
    if len(data) > MAX_BYTES:
        raise UserInputError(f"{path}: larger than {MAX_BYTES} bytes, not a run config ({fix})")
    if not data.strip():
        raise UserInputError(f"{path}: empty ({fix})")
    if b"\0" in data:
        raise UserInputError(f"{path}: not a text file (it holds NUL bytes; {fix})")
    try:
        # nerfstudio writes config.yml with PyYAML's python tags; only what a run config holds is built, so a
        # handed-over file cannot run code (nerfstudio's own loader then reads the file this one accepted).
        config = load_run_config_text(data.decode("utf-8"), plugin_modules())
    except (yaml.YAMLError, UnicodeDecodeError, TypeError, ValueError, AttributeError, ImportError) as err:
        raise UserInputError(
            f"{path}: not a readable nerfstudio config.yml ({exception_line(err, 160)}; {fix})"
        ) from None
    if not isinstance(config, TrainerConfig):
        raise UserInputError(f"{path}: not a nerfstudio run config (found {type(config).__name__}; {fix})")
    missing = _missing_fields(config)
    if missing:
        raise UserInputError(f"{path}: truncated or incomplete config.yml (no {missing}; {fix})")
    if config.method_name != "nvsmask3d":
        raise UserInputError(f"{path}: a {config.method_name!r} run, not an nvsmask3d one ({fix})")
    try:  # the dataparser's options as ns-train checks them (an edited config.yml may hold others)
        check_options(config.pipeline.datamanager.dataparser)
    except UserInputError as err:
        raise UserInputError(f"{path}: the run's dataparser option {err} ({fix})") from None
    return config


def _missing_fields(obj, prefix: str = "", depth: int = 0) -> Optional[str]:
    """The first field (dotted) a loaded config lacks; None when complete. PyYAML builds the objects without
    ``__init__``, so a file cut short silently lacks fields. The trainer's own fields (written by the pinned
    nerfstudio) must all be there; nested configs need only their fields without a plain default (a field added
    in a later version of the package has one, so older runs still load)."""
    import dataclasses

    if depth > 8 or not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        return None
    state = getattr(obj, "__dict__", {})
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        if f.name not in state:
            if depth == 0 or f.default is dataclasses.MISSING:
                return prefix + f.name
            continue
        found = _missing_fields(state[f.name], f"{prefix}{f.name}.", depth + 1)
        if found:
            return found
    return None


def load_trained_scene(config_path: Path, depth_source: Optional[DepthSource] = None) -> TrainedScene:
    """Load a trained nvsmask3d run (``config.yml``) as nerfstudio's ``eval_setup`` does, from the config
    :func:`read_run_config` checked (nerfstudio's ``eval_setup`` would read the file again with PyYAML's unsafe
    loader, so a file swapped after the check would run), and gather its cameras.

    Args:
        config_path: the run's config.yml.
        depth_source: 'sensor' or 'rendered'; None: sensor depth when the dataset has it, rendered otherwise.
    """
    from nvsmask3d.model import NVSMask3DModel

    config_path = Path(config_path)
    config = read_run_config(config_path)  # read once: a broken config.yml is one line, before any set-up
    allow_numpy_in_checkpoints()  # nerfstudio's schedulers leave numpy floats in the checkpoint
    try:
        pipeline, checkpoint = _setup_pipeline(config)
    except Exception as err:  # noqa: BLE001 - only a refused checkpoint load is reworded; the rest propagates
        refused = refused_torch_load(err)  # nerfstudio loads the checkpoint as data only (torch's default)
        if refused is None:
            raise
        found = sorted(config.get_checkpoint_dir().glob("step-*.ckpt"))
        raise UserInputError(
            f"{found[-1] if found else config.get_checkpoint_dir()}: this checkpoint holds {refused}, not loaded "
            f"for safety; pass the config.yml of a run whose checkpoints ns-train nvsmask3d wrote"
        ) from None
    if not isinstance(pipeline.model, NVSMask3DModel):
        raise UserInputError(f"{config_path}: not an nvsmask3d run (model {type(pipeline.model).__name__})")
    return trained_scene_from_pipeline(pipeline, config_path.parent / "nvsmask3d_cache", Path(checkpoint).parent,
                                       depth_source)


_CHECKPOINT_NAME = re.compile(r"step-(\d{9})\.ckpt")  # as nerfstudio names them


def _setup_pipeline(config):
    """nerfstudio's ``eval_setup(test_mode="inference")`` on a config already read: the method's datamanager,
    the pipeline on CUDA when there is one, in eval mode, with the run's latest checkpoint (``load_step`` when the
    config names one). Returns (pipeline, checkpoint path)."""
    from nerfstudio.configs.method_configs import all_methods
    from nerfstudio.utils.eval_utils import eval_load_checkpoint  # heavy: nerfstudio's pipeline and datamanager

    config.pipeline.datamanager._target = all_methods[config.method_name].pipeline.datamanager._target
    config.load_dir = config.get_checkpoint_dir()
    if config.load_step is None:  # nerfstudio would take every file name there for a step number
        steps = sorted(int(m.group(1)) for p in (config.load_dir.iterdir() if config.load_dir.is_dir() else ())
                       if (m := _CHECKPOINT_NAME.fullmatch(p.name)))
        if not steps:
            raise UserInputError(f"{config.load_dir}: no checkpoint (step-*.ckpt) of the run; train it first, or "
                                 "pass the config.yml of a finished run")
        config.load_step = steps[-1]
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    pipeline = config.pipeline.setup(device=device, test_mode="inference")
    pipeline.eval()
    checkpoint, _ = eval_load_checkpoint(config, pipeline)
    return pipeline, checkpoint


def trained_scene_from_pipeline(
    pipeline,
    cache_dir: Optional[Path] = None,
    checkpoint_dir: Optional[Path] = None,
    depth_source: Optional[DepthSource] = None,
    model_lock: Optional[AbstractContextManager] = None,
) -> TrainedScene:
    """A :class:`TrainedScene` of a loaded nvsmask3d pipeline (its training cameras, points and depth).

    Args:
        pipeline: a nerfstudio pipeline whose model is an :class:`NVSMask3DModel` and whose datamanager holds the
            training dataparser outputs.
        cache_dir: where prompt features are cached; None: no caching.
        checkpoint_dir: the run's checkpoints (part of the cache key).
        depth_source: 'sensor' or 'rendered'; None: sensor depth when the dataset has it, rendered otherwise.
        model_lock: held around every render (see :attr:`TrainedScene.model_lock`).
    """
    model: NVSMask3DModel = pipeline.model
    outputs = pipeline.datamanager.train_dataparser_outputs
    meta = SceneMetadata.of(outputs.metadata)
    cams = outputs.cameras
    if not (bool((cams.width == cams.width[0]).all()) and bool((cams.height == cams.height[0]).all())):
        raise UserInputError("the training cameras have different image sizes (not supported)")
    W, H = int(cams.width[0]), int(cams.height[0])
    device = model.device
    c2w = cams.camera_to_worlds.float().to(device)
    K = cams.get_intrinsics_matrices().float().to(device)
    if depth_source is None:
        depth_source = "sensor" if meta.has_sensor_depth else "rendered"
    if depth_source == "sensor":
        depth = sensor_depth_raw(meta, num_cameras=len(cams))  # 16-bit, as stored: converted where read
    else:
        CONSOLE.print("Depth: rendered from the trained Gaussians")

        def render_depth(c2w_chunk: Tensor, K_chunk: Tensor, w: int, h: int) -> Tensor:
            return render_locked(model, model_lock, c2w_chunk, K_chunk, w, h)["depth"][..., 0]

        depth = render_depth_maps(render_depth, c2w, K, (W, H), chunk=RENDER_DEPTH_CHUNK)
    scene = SceneCameras(
        points=model.means.detach().float(),
        c2w=c2w,
        K=K,
        image_size=(W, H),
        depth=depth,
        frame_indices=torch.as_tensor(meta.frame_indices) if meta.frame_indices else None,
        depth_K=None if depth_source != "sensor" or meta.depth_K is None  # rendered depth: the colour camera's
        else torch.tensor(meta.depth_K, dtype=torch.float32, device=device).expand(len(cams), 3, 3).clone(),
    )
    return TrainedScene(model, scene, meta, list(outputs.image_filenames), cache_dir, checkpoint_dir, depth_source,
                        model_lock)


def scene_proposals(
    metadata: SceneMetadata, num_points: int, source: Literal["file", "gt"] = "file", path: Optional[Path] = None,
    filters: Optional[ProposalFilterConfig] = None,
) -> Proposals:
    """A scene's proposals over its ``num_points`` points: 'file' (the dataset's proposals file, or ``path``) or
    'gt' (the ground-truth instances, the oracle), through ``filters`` when any is on (file proposals only; the
    DBSCAN split reads the coordinates of the scene's points file, the points the masks were made on, not the
    trained Gaussians). Reads no depth and needs no cameras."""
    if source == "file" and filters is not None and filters.active:
        proposals = scene_proposals(metadata, num_points, source, path)
        points = scene_points_xyz(metadata, num_points) if filters.needs_points else None
        return filter_proposals(proposals, filters, points)
    if source == "gt":
        if metadata.gt_path is None:
            raise UserInputError(
                f"scene {metadata.scene_name}: --proposals gt needs ground truth, and the dataset has none"
            )
        return proposals_from_ground_truth(read_ids(metadata.gt_path))
    path = path or metadata.proposals_path
    if not path:
        raise UserInputError(f"scene {metadata.scene_name}: no proposals file found; pass --proposals-path")
    return load_proposals(Path(path), num_points)


def scene_points_xyz(metadata: SceneMetadata, num_points: int) -> np.ndarray:
    """[N, 3] float32 coordinates of the scene's points file (one row per proposal row), for the DBSCAN split."""
    if metadata.points_path is None:
        raise UserInputError(f"scene {metadata.scene_name}: --proposal-dbscan-eps needs the scene's points file, "
                             "and the scene names none")
    xyz, _ = read_ply_points(Path(metadata.points_path))
    if xyz.shape[0] != num_points:
        raise UserInputError(f"{metadata.points_path}: {xyz.shape[0]} points, the scene has {num_points}; "
                             "--proposal-dbscan-eps needs the points the proposals were made on")
    return xyz


def load_scene_proposals(
    trained: TrainedScene, source: Literal["file", "gt"] = "file", path: Optional[Path] = None,
    filters: Optional[ProposalFilterConfig] = None,
) -> Proposals:
    """The trained scene's proposals (see :func:`scene_proposals`)."""
    return scene_proposals(trained.metadata, trained.scene.points.shape[0], source, path, filters)
