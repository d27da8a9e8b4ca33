"""Sensor depth of a scene, read once: 16-bit depth PNGs → [C, Hd, Wd] metres (``docs/method.md#visibility``).

:func:`sensor_depth` reads the maps a dataparser listed in its :class:`~nvsmask3d.data.scene_metadata.SceneMetadata`;
:func:`load_depth_maps` reads any list of files. Depth 0 means "no measurement".
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from jaxtyping import Float, UInt16
from torch import Tensor

from nvsmask3d.console import UserInputError, progress_bar
from nvsmask3d.data.images import image_size as read_image_size
from nvsmask3d.data.images import open_image
from nvsmask3d.data.io import read_depth_png
from nvsmask3d.data.scene_metadata import SceneMetadata


def _checked_paths(paths: Optional[Sequence[Optional[Union[str, Path]]]], unit_scale: float) -> List[Path]:
    if paths is None or len(paths) == 0:
        raise UserInputError("sensor depth requested but the cameras have no depth maps (use depth_source='rendered')")
    missing = [i for i, p in enumerate(paths) if p is None]
    if missing:
        raise UserInputError(
            f"sensor depth requested but camera(s) {missing[:10]}{' ...' if len(missing) > 10 else ''} have no depth "
            "map (use depth_source='rendered')"
        )
    if not (unit_scale > 0 and math.isfinite(unit_scale)):
        raise ValueError(f"load_depth_maps: unit_scale must be a positive number, got {unit_scale}")
    out = [Path(p) for p in paths]
    for p in out:
        if not p.is_file():
            raise UserInputError(f"{p}: depth map not found")
    return out


def _read_all(paths: List[Path], size: Optional[Tuple[int, int]], num_workers: int, dtype: torch.dtype,
              store: Callable[[np.ndarray, np.ndarray], None]) -> Tensor:
    """[C, Hd, Wd] of ``dtype``, ``store(raw [Hd, Wd] uint16, out_i as numpy)`` filling each map, read in parallel."""
    if size is None:
        size = read_image_size(paths[0], "depth map")
    wd, hd = int(size[0]), int(size[1])
    out = torch.empty((len(paths), hd, wd), dtype=dtype)

    def read(i: int) -> None:
        raw = read_depth_png(paths[i])
        if raw.shape != (hd, wd):
            raise UserInputError(
                f"{paths[i]}: depth map is {raw.shape[1]}x{raw.shape[0]}, expected {wd}x{hd} like the other frames"
            )
        store(raw, out[i].numpy())

    with progress_bar("reading depth maps", unit="maps") as progress:
        task = progress.add_task("depth", total=len(paths))
        with ThreadPoolExecutor(max_workers=max(1, min(num_workers, len(paths)))) as pool:
            futures = [pool.submit(read, i) for i in range(len(paths))]
            try:
                for fut in futures:
                    fut.result()  # re-raises the first failure in camera order
                    progress.advance(task)
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    return out


def load_depth_maps(
    paths: Optional[Sequence[Optional[Union[str, Path]]]],
    unit_scale: float,
    device: Optional[Union[str, torch.device]] = None,
    size: Optional[Tuple[int, int]] = None,
    num_workers: int = 8,
) -> Float[Tensor, "c hd wd"]:
    """Read all depth maps of a scene once, in parallel, as metres.

    Args:
        paths: one 16-bit depth PNG per camera, in camera order. None (or a None entry) means the cameras have
            no sensor depth, which is a user error here.
        unit_scale: metres per stored unit (e.g. 1 / 6553.5 for Replica, 0.001 for millimetres).
        device: where the result lives (default CPU).
        size: expected (width, height) of every map; None: that of the first file.
        num_workers: reader threads (OpenCV decodes without the GIL).

    Returns:
        [C, Hd, Wd] float32 depth in metres; 0 where there is no measurement.

    Raises:
        UserInputError: no depth maps, a missing or unreadable file, or a file of unexpected size (the message
            names the file).
    """
    files = _checked_paths(paths, unit_scale)
    scale = np.float32(unit_scale)

    def store(raw: np.ndarray, out: np.ndarray) -> None:
        np.multiply(raw, scale, out=out, dtype=np.float32, casting="unsafe")

    out = _read_all(files, size, num_workers, torch.float32, store)
    return out if device is None else out.to(device)


@dataclass(frozen=True)
class RawDepth:
    """A scene's depth maps as the files store them: 16-bit values, ``unit_scale`` metres per value, 0 = none."""

    values: UInt16[Tensor, "c hd wd"]
    """[C, Hd, Wd] torch.uint16 stored values."""
    unit_scale: float
    """Metres per stored value (1 / the dataset's depth scale, e.g. 1 / 6553.5 for Replica, 0.001 for mm)."""

    def __post_init__(self) -> None:
        if self.values.dtype != torch.uint16 or self.values.ndim != 3:
            raise ValueError(f"RawDepth.values must be [C, Hd, Wd] uint16, got {tuple(self.values.shape)} "
                             f"{self.values.dtype}")
        if not (self.unit_scale > 0 and math.isfinite(self.unit_scale)):
            raise ValueError(f"RawDepth.unit_scale must be a positive number, got {self.unit_scale}")

    @property
    def shape(self) -> torch.Size:
        return self.values.shape

    @property
    def device(self) -> torch.device:
        return self.values.device

    def to(self, device: Union[str, torch.device]) -> "RawDepth":
        """The same maps on ``device`` (still 16-bit)."""
        return RawDepth(self.values.to(device), self.unit_scale)

    def metres(self, index: Union[slice, Tensor, int, None] = None) -> Float[Tensor, "k hd wd"]:
        """float32 metres of the maps ``index`` selects (all when None), on the maps' device: exactly
        :func:`load_depth_maps`' values."""
        if index is None:
            return depth_to_metres(self.values, self.unit_scale)
        # CUDA has no gather kernels for uint16: gather the same bits as int16
        return depth_to_metres(self.values.view(torch.int16)[index].view(torch.uint16), self.unit_scale)


def depth_to_metres(raw: UInt16[Tensor, "..."], unit_scale: float) -> Float[Tensor, "..."]:
    """float32 metres of stored 16-bit depth values: value · float32(unit_scale) in float32, the product
    :func:`load_depth_maps` computes (bit-identical), on the values' device. 0 stays 0 (no measurement)."""
    if raw.dtype != torch.uint16:
        raise ValueError(f"depth_to_metres: expected uint16 stored values, got {raw.dtype}")
    # uint16 -> int32 through the int16 bits (CUDA lacks most uint16 kernels): exact, as every value is an integer
    value = raw.view(torch.int16).to(torch.int32).bitwise_and_(0xFFFF).to(torch.float32)
    return value * torch.tensor(unit_scale, dtype=torch.float32, device=raw.device)


def load_raw_depth_maps(
    paths: Optional[Sequence[Optional[Union[str, Path]]]],
    unit_scale: float,
    device: Optional[Union[str, torch.device]] = None,
    size: Optional[Tuple[int, int]] = None,
    num_workers: int = 8,
) -> RawDepth:
    """:func:`load_depth_maps` keeping the 16-bit values (half the memory; :meth:`RawDepth.metres` converts a chunk
    where it is read, bit-identical). Same arguments and errors."""
    files = _checked_paths(paths, unit_scale)

    def store(raw: np.ndarray, out: np.ndarray) -> None:
        out[...] = raw

    values = _read_all(files, size, num_workers, torch.uint16, store)
    return RawDepth(values if device is None else values.to(device), float(unit_scale))


def sensor_depth_raw(
    meta: SceneMetadata, num_cameras: Optional[int] = None, device: Optional[Union[str, torch.device]] = None
) -> RawDepth:
    """:func:`sensor_depth` as :class:`RawDepth` (16-bit values and the scene's ``depth_unit_scale_factor``)."""
    paths = _sensor_paths(meta, num_cameras)
    return load_raw_depth_maps(paths, float(meta.depth_unit_scale_factor), device=device, size=meta.depth_size)

PLAUSIBLE_DEPTH_M = (0.05, 100.0)
"""The median measured depth of a scene's maps, in metres, lies in this range for any indoor or outdoor capture; one
outside it means the depth scale (values per metre) does not fit the maps."""

DEPTH_CHECK_SAMPLES = 8
"""How many depth maps (spread over the frames) :func:`check_depth_maps` decodes; headers are read for all."""

_DEPTH_MODES = {"I;16": "16-bit", "I;16B": "16-bit", "I;16L": "16-bit", "I": "32-bit integer", "F": "float"}
"""Pillow image modes that can hold depth (other modes are 8-bit or colour)."""


def check_depth_maps(paths: Sequence[Path], units_per_metre: float) -> None:
    """One-line errors for depth maps that cannot be right, before any training: a map that is not single-channel
    16-bit (every header is read), or, over :data:`DEPTH_CHECK_SAMPLES` maps spread over the frames, no valid
    (non-zero) pixel at all or a median depth outside :data:`PLAUSIBLE_DEPTH_M` at ``units_per_metre``.

    Args:
        paths: the scene's depth maps in frame order.
        units_per_metre: the dataset's depth scale (stored value per metre, e.g. 6553.5 for Replica).
    """
    for path in paths:
        with open_image(path, "depth map") as img:
            mode = img.mode
        if mode not in _DEPTH_MODES:
            raise UserInputError(
                f"{path}: depth map is 8-bit or colour (image mode {mode}); expected a single-channel 16-bit PNG "
                "(8 bits cannot hold depth: export the sensor depth at 16 bits)"
            )
    picks = sorted({int(round(k)) for k in np.linspace(0, len(paths) - 1, min(len(paths), DEPTH_CHECK_SAMPLES))})
    valid = [raw[raw > 0] for raw in (read_depth_png(paths[k]) for k in picks)]
    measured = np.concatenate(valid)
    if measured.size == 0:
        raise UserInputError(
            f"{paths[picks[0]]}: depth map has no valid pixel (all 0), nor have the {len(picks) - 1} other depth "
            f"maps checked of {len(paths)}; restore the depth maps from the dataset"
        )
    median = float(np.median(measured)) / units_per_metre
    low, high = PLAUSIBLE_DEPTH_M
    if not low <= median <= high:
        raise UserInputError(
            f"{paths[picks[0]]}: median depth of {len(picks)} depth maps is {median:.3g} m at a depth scale of "
            f"{units_per_metre:g} values per metre, outside the plausible {low:g} to {high:g} m; check the depth "
            "scale (depth_scale) or the depth maps"
        )


def sensor_depth(
    meta: SceneMetadata, num_cameras: Optional[int] = None, device: Optional[Union[str, torch.device]] = None
) -> Float[Tensor, "c hd wd"]:
    """:func:`load_depth_maps` of a scene's sensor depth (``meta.depth_filenames``, ``depth_unit_scale_factor``,
    ``depth_size``).

    Raises:
        UserInputError: the dataset has no sensor depth, or the number of depth maps differs from ``num_cameras``.
    """
    paths = _sensor_paths(meta, num_cameras)
    return load_depth_maps(paths, float(meta.depth_unit_scale_factor), device=device, size=meta.depth_size)


def _sensor_paths(meta: SceneMetadata, num_cameras: Optional[int]) -> Sequence:
    paths = meta.depth_filenames
    if not paths:
        raise UserInputError("sensor depth requested but the dataset has no depth maps (use depth_source='rendered')")
    if num_cameras is not None and len(paths) != num_cameras:
        raise UserInputError(f"{paths[0]}: the dataset lists {len(paths)} depth maps for {num_cameras} cameras")
    return paths
