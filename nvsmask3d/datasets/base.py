"""What the nvsmask3d dataparsers share: the parsed scene record, pose checks, splits and the outputs builder.

A dataset's parser (``replica.py``, ``scannetpp.py``) finds and validates its files and returns one
:class:`ParsedScene`; :class:`SceneDataParser` caches it per configuration and builds nerfstudio's
``DataparserOutputs`` from it for each split with :func:`dataparser_outputs`. The outputs' metadata holds exactly:

- ``dataset`` and ``scene`` (a :class:`~nvsmask3d.data.scene_metadata.SceneMetadata`), what nvsmask3d reads;
- ``points3D_xyz`` / ``points3D_rgb``, which nerfstudio's splatfacto initialisation reads;
- ``depth_filenames`` / ``depth_unit_scale_factor``, which nerfstudio's ``DepthDataset`` reads (depth-supervised
  methods trained on these dataparsers); nvsmask3d itself reads them from ``scene``.

World = the dataset's mesh frame in metres, untouched; poses are OpenCV camera-to-world until the builder converts
them once to nerfstudio's OpenGL axes; K follows the continuous pixel convention (``docs/method.md#conventions``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar, List, Optional, Sequence, Tuple, Type

import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.dataparsers.base_dataparser import DataParser, DataParserConfig, DataparserOutputs
from nerfstudio.data.scene_box import SceneBox
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data import io as dio
from nvsmask3d.data.images import check_complete, image_size
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.datasets.profile import DatasetProfile
from nvsmask3d.settings.ranges import check_options

RIGID_TOLERANCE = 1e-2
"""A pose's rotation R counts as rigid when its singular values are within this of 1 and det R > 0 (real trackers
write rotations orthonormal only to a few 1e-4, text files with 3 decimals to ~1e-3), and its last row is within
this of (0, 0, 0, 1). Such poses are re-orthonormalised (:func:`nearest_rotations`); others are refused."""

F32_MAX = float(np.finfo(np.float32).max)
"""The largest float32; the cameras (nerfstudio's, and every render) hold poses in float32."""

ORTHONORMAL_NOISE = 1e-6
"""Rotations with max|RᵀR − I| above this are replaced by their nearest rotation (and counted in the note)."""


@dataclass
class SceneDataParserConfig(DataParserConfig):
    """The options every nvsmask3d dataparser takes; a dataset's config adds its own."""

    _target: Type = field(default_factory=lambda: SceneDataParser)
    """Target class to instantiate."""
    frame_stride: Optional[int] = None
    """Use every N-th frame of the sequence (positions 0, N, 2N, ..., before the train/eval split). None: the
    dataset's own sampling (its profile's frame_stride: the paper's protocol)."""
    eval_interval: int = 0
    """0: every frame trains and the eval split is the same frames (the method needs all views). N >= 2: every
    N-th frame (positions 0, N, 2N, ... after the stride) is held out of training and forms the eval split."""
    cache_dir: Optional[Path] = None
    """Folder for the files the dataparser derives (fused point clouds, remapped depth maps, converted ground truth,
    generated proposals). None: outputs/<scene>/ under the working directory; ns-train nvsmask3d sets it under its
    --output-dir."""
    proposals_path: Optional[Path] = None
    """Class-agnostic 3D mask proposals, in the point order of the scene cloud (.pt, .npy or .npz). None: the
    dataset's own file when it exists (Replica <root>/replica_masks/<scene>.pt, ScanNet++
    <root>/mask3d_processed/<scene>.pt, ScanNet <root>/scannet_masks/<scene>.pt or <scene>/<scene>_masks.pt), for
    a capture the built-in geometric generator's, cached under cache_dir."""
    gt_path: Optional[Path] = None
    """Instance ground truth, one label_id*1000+instance per point, in the label ids of the scene's class list.
    None: the dataset's own file when it exists (<root>/ground_truth/<scene>.txt; ScanNet++ also <root>/gt/; ScanNet
    only for ScanNet200), else, where gt_from_annotation is on, converted once from the annotation into cache_dir;
    a capture has none."""
    scene_box_margin: float = 0.1
    """Margin (scene units: metres for the scanned datasets) added on every side of the points' bounding box to
    form the scene box."""

    cache_dir_field: ClassVar[str] = "cache_dir"
    """The field ns-train nvsmask3d points under the run's --output-dir when it is left at None."""

    def cache_folder(self, scene: str) -> Path:
        """Where the derived files of ``scene`` go (see :attr:`cache_dir`)."""
        return Path(self.cache_dir) if self.cache_dir is not None else Path("outputs") / scene

    def stride(self, profile: DatasetProfile) -> int:
        """The frame stride used: ``frame_stride``, or the dataset profile's when it is None."""
        return profile.frame_stride if self.frame_stride is None else int(self.frame_stride)


@dataclass
class ParsedScene:
    """A scene as a dataparser found it: the usable frames, their cameras, the points and the side files."""

    meta: SceneMetadata
    """The scene record over *all* usable frames (split by :func:`dataparser_outputs`)."""
    image_paths: List[Path]
    """One colour image per usable frame."""
    c2w_cv: np.ndarray
    """[F, 4, 4] camera-to-world, OpenCV axes, mesh frame."""
    K: np.ndarray
    """[F, 3, 3] camera matrices at ``image_size``, continuous pixel convention."""
    image_size: Tuple[int, int]
    """(width, height) of the images."""
    xyz: np.ndarray
    """[N, 3] float32 scene points in file order."""
    rgb: np.ndarray
    """[N, 3] uint8 colours of the points."""
    train: List[int]
    """Positions (into the frames) of the training split."""
    evals: List[int]
    """Positions of the eval split."""


def require(path: Path, what: str, is_dir: bool = False) -> Path:
    """``path`` if it exists as a folder (``is_dir``) or file; else a one-line error naming it and ``what``."""
    ok = path.is_dir() if is_dir else path.is_file()
    if not ok:
        raise UserInputError(f"{path}: missing ({what})")
    return path


def optional_file(given: Optional[Path], default: Path, what: str = "file") -> Optional[Path]:
    """``given`` (which must exist), else ``default`` when it exists, else None."""
    if given is not None:
        given = Path(given)
        if not given.is_file():
            raise UserInputError(f"{given}: {what} not found")
        return given
    return default if is_file(default) else None


def is_file(path: Path) -> bool:
    """``path.is_file()``, False for a name too long to exist (a default named after a long scene name) instead
    of the OSError ``stat`` raises for it."""
    return dio.fits_file_name(path.name) and path.is_file()


def stride_positions(n: int, stride: int) -> List[int]:
    """Positions 0, stride, 2·stride, ... below ``n``."""
    return list(range(0, n, stride))


def check_split_options(data: Path, eval_interval: int, frame_stride: Optional[int]) -> None:
    """One-line errors for an ``eval_interval`` other than 0 or >= 2, and a ``frame_stride`` below 1."""
    if eval_interval < 0 or eval_interval == 1:
        raise UserInputError(
            f"{data}: eval_interval must be 0 (eval on the training frames) or >= 2, got {eval_interval}"
        )
    if frame_stride is not None and frame_stride < 1:
        raise UserInputError(f"{data}: frame_stride must be >= 1, got {frame_stride}")


def split_positions(n: int, eval_interval: int) -> Tuple[List[int], List[int]]:
    """Train and eval positions among ``n`` frames: ``eval_interval`` 0 gives all frames to both; N >= 2 holds
    positions 0, N, 2N, ... out of training as the eval split."""
    all_pos = list(range(n))
    if eval_interval == 0:
        return all_pos, all_pos
    return [i for i in all_pos if i % eval_interval != 0], [i for i in all_pos if i % eval_interval == 0]


def checked_split(where: Path, n: int, eval_interval: int) -> Tuple[List[int], List[int]]:
    """:func:`split_positions`, with a one-line error when a split would be empty."""
    train, evals = split_positions(n, eval_interval)
    if not train or not evals:
        raise UserInputError(
            f"{where}: {n} usable frame(s) leave no {'training' if not train else 'eval'} frames with "
            f"eval_interval={eval_interval}"
        )
    return train, evals


def nearest_rotations(R: np.ndarray) -> np.ndarray:
    """[F, 3, 3] the rotation nearest to each matrix in the Frobenius norm: U Vᵀ of its SVD R = U S Vᵀ, with the
    last column of U negated where det(U Vᵀ) would be -1 (so det is +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    flip = np.linalg.det(U @ Vt) < 0
    U[flip, :, 2] *= -1
    return U @ Vt


def orthonormal_deviation(R: np.ndarray) -> np.ndarray:
    """[F] max|RᵀR − I| of [F, 3, 3] matrices."""
    R = np.asarray(R, dtype=np.float64)
    return np.abs(np.einsum("fji,fjk->fik", R, R) - np.eye(3)).max(axis=(1, 2))


def pose_problem(c2w: np.ndarray, tol: float = RIGID_TOLERANCE) -> Optional[str]:
    """Why a finite [4, 4] camera-to-world is not a rigid pose within ``tol`` (see :data:`RIGID_TOLERANCE`), in
    words (reflection, scale, shear, last row), or None when it is one (:func:`valid_poses` refuses the former)."""
    c2w = np.asarray(c2w, dtype=np.float64)
    R = c2w[:3, :3]
    det = float(np.linalg.det(R))
    sv = np.linalg.svd(R, compute_uv=False)
    if det < 0:
        return f"rotation is a reflection (det {det:.3g})"
    if np.abs(sv - 1.0).max() > tol:
        if sv.max() - sv.min() <= tol:  # the same stretch along every axis
            return f"rotation has scale {float(sv.mean()):.3f}"
        return f"rotation has shear (singular values {', '.join(f'{v:.3f}' for v in sv)})"
    last = c2w[3]
    if np.abs(last - [0.0, 0.0, 0.0, 1.0]).max() > tol:
        return f"last row is ({', '.join(f'{v:.4g}' for v in last)}), not (0, 0, 0, 1)"
    return None


def finite_in_float32(c2w: np.ndarray) -> np.ndarray:
    """[F] bool: every entry of each [4, 4] pose is finite once cast to float32, as the cameras hold it (a
    translation of 1e308 is finite in float64, inf in float32)."""
    with np.errstate(over="ignore"):
        return np.isfinite(np.asarray(c2w, dtype=np.float64).astype(np.float32)).all(axis=(-2, -1))


def valid_poses(c2w: np.ndarray, names: Sequence[str], where: Path) -> Tuple[np.ndarray, np.ndarray]:
    """The frames to keep and their poses made exactly rigid.

    Non-finite poses (NaN/inf, some Replica releases have such rows) are dropped with one warning naming them; no
    finite pose at all is a one-line error. A finite pose beyond float32's range (a translation of 1e308: finite
    here, inf in the float32 cameras) is a one-line error naming the frame. A finite pose that is not rigid within
    :data:`RIGID_TOLERANCE` (a scaled, sheared or mirrored matrix: nothing downstream could render it, and it means
    the poses are not what they claim) is a one-line error naming the frame and what is wrong. The rotations of the others are replaced by
    their nearest rotation where they deviate from one (tracker noise, rounding), with one note saying how many.

    Args:
        c2w: [F, 4, 4] camera-to-world.
        names: [F] how each pose is named in messages.
        where: the file or folder the poses come from (messages).

    Returns:
        keep: [F] bool, the finite poses; poses: [F, 4, 4] float64, rotations orthonormal (det +1) where kept and
        the last row (0, 0, 0, 1).
    """
    c2w = np.array(c2w, dtype=np.float64, copy=True)
    finite = np.isfinite(c2w).all(axis=(1, 2))
    huge = finite & ~finite_in_float32(c2w)
    if huge.any():  # finite numbers the float32 cameras cannot hold: not a tracker's missing pose, a broken one
        k = int(np.flatnonzero(huge)[0])
        more = f" (and {int(huge.sum()) - 1} more frame(s))" if huge.sum() > 1 else ""
        largest = float(np.abs(c2w[k]).max())
        raise UserInputError(
            f"{where}: {names[k]}: {largest:.3g} does not fit in float32 (at most {F32_MAX:.3g}), in which the cameras "
            f"hold poses (not a usable pose){more}; fix the pose or remove the frame"
        )
    if not finite.any():
        raise UserInputError(f"{where}: every selected frame has a non-finite pose ({len(finite)} frames)")
    if not finite.all():
        listed = [names[k] for k in np.flatnonzero(~finite)]
        CONSOLE.print(
            f"[bold yellow]Warning:[/bold yellow] {escape(str(where))}: dropping {len(listed)} frame(s) with "
            f"non-finite poses: {escape(dio.format_frames(listed, 50))}",
            soft_wrap=True,
            highlight=False,
        )
    kept = np.flatnonzero(finite)
    problems = [(k, pose_problem(c2w[k])) for k in kept]
    bad = [(k, why) for k, why in problems if why is not None]
    if bad:
        k, why = bad[0]
        more = f" (and {len(bad) - 1} more frame(s))" if len(bad) > 1 else ""
        raise UserInputError(
            f"{where}: {names[k]}: {why} (not a rigid pose){more}; fix the pose or remove the frame"
        )
    deviation = orthonormal_deviation(c2w[kept, :3, :3])
    fix = kept[deviation > ORTHONORMAL_NOISE]
    if len(fix):
        c2w[fix, :3, :3] = nearest_rotations(c2w[fix, :3, :3])
        CONSOLE.print(
            f"{escape(str(where))}: re-orthonormalised the rotations of {len(fix)} of {len(kept)} frame(s) "
            f"(largest max|RᵀR − I| {deviation.max():.2g})",
            soft_wrap=True,
            highlight=False,
        )
    c2w[kept, 3, :] = [0.0, 0.0, 0.0, 1.0]
    return finite, c2w


def check_sizes(paths: Sequence[Path], what: str) -> Tuple[int, int]:
    """The (width, height) shared by every file (read from the headers); one-line error naming an odd one or a
    truncated one (:func:`~nvsmask3d.data.images.check_complete`: the file's last bytes)."""
    size = image_size(paths[0], what)
    check_complete(paths[0], what)
    for path in paths[1:]:
        other = image_size(path, what)
        check_complete(path, what)
        if other != size:
            raise UserInputError(
                f"{path}: {what} size {other[0]}x{other[1]} differs from {paths[0].name}'s {size[0]}x{size[1]}"
            )
    return size


def _take(values: Optional[List], pos: Sequence[int]) -> Optional[List]:
    return None if values is None else [values[i] for i in pos]


def dataparser_outputs(scene: ParsedScene, split: str, scene_box_margin: float) -> DataparserOutputs:
    """nerfstudio's outputs for one split of a parsed scene (see the module docstring for the metadata)."""
    if split not in ("train", "val", "test"):
        raise ValueError(f"unknown split {split!r} (expected train, val or test)")
    pos = scene.train if split == "train" else scene.evals
    n = len(pos)
    c2w_gl = dio.opencv_c2w_to_opengl(scene.c2w_cv[pos])[:, :3, :]  # [n, 3, 4]
    K = torch.from_numpy(np.ascontiguousarray(scene.K[pos])).float()  # [n, 3, 3]
    cameras = Cameras(
        camera_to_worlds=torch.from_numpy(c2w_gl).float(),
        fx=K[:, 0, 0:1].clone(),
        fy=K[:, 1, 1:2].clone(),
        cx=K[:, 0, 2:3].clone(),
        cy=K[:, 1, 2:3].clone(),
        width=torch.full((n, 1), scene.image_size[0], dtype=torch.long),
        height=torch.full((n, 1), scene.image_size[1], dtype=torch.long),
        camera_type=CameraType.PERSPECTIVE,
    )
    margin = float(scene_box_margin)
    aabb = np.stack([scene.xyz.min(axis=0) - margin, scene.xyz.max(axis=0) + margin]).astype(np.float32)
    m = scene.meta
    meta = replace(
        m,
        frame_indices=[m.frame_indices[i] for i in pos],
        frame_names=_take(m.frame_names, pos),
        depth_filenames=_take(m.depth_filenames, pos),
    )
    metadata = {
        "dataset": meta.dataset,
        "scene": meta,
        "points3D_xyz": torch.from_numpy(scene.xyz.copy()),  # [N, 3] float32, file order
        "points3D_rgb": torch.from_numpy(scene.rgb.copy()),  # [N, 3] uint8
        "depth_filenames": meta.depth_filenames,
        "depth_unit_scale_factor": meta.depth_unit_scale_factor,
    }
    return DataparserOutputs(
        image_filenames=[scene.image_paths[i] for i in pos],
        cameras=cameras,
        scene_box=SceneBox(aabb=torch.from_numpy(aabb)),
        dataparser_scale=1.0,
        dataparser_transform=torch.eye(4)[:3, :],
        metadata=metadata,
    )


class SceneDataParser(DataParser):
    """A dataparser that parses its scene once per configuration (:meth:`parse_scene`) and splits it.

    The configuration must have ``scene_box_margin``. ``profile``: the dataset the parser reads (its name and
    defaults go into every scene's ``SceneMetadata``).
    """

    profile: ClassVar[DatasetProfile]

    def __init__(self, config):
        try:  # every numeric option in its range before any file is read (however the config was made)
            check_options(config)
        except UserInputError as err:
            raise UserInputError(f"{getattr(config, 'data', 'the dataparser')}: {err}") from None
        super().__init__(config=config)
        self._parsed_key: Optional[str] = None
        self._parsed: Optional[ParsedScene] = None

    def parse_scene(self) -> ParsedScene:
        """Find, validate and read the scene (the dataset's own parser)."""
        raise NotImplementedError

    def parsed(self) -> ParsedScene:
        """The parsed scene of the current configuration (parsed again when the configuration changed)."""
        key = repr(self.config)
        if self._parsed is None or self._parsed_key != key:
            self._parsed = self.parse_scene()
            self._parsed_key = key
        return self._parsed

    def _generate_dataparser_outputs(self, split: str = "train", **kwargs) -> DataparserOutputs:
        return dataparser_outputs(self.parsed(), split, self.config.scene_box_margin)
