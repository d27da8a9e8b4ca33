"""A labelled scene as files people open (docs/export.md): per scene, into ``DIR/<scene>/``,

- ``<scene>_instances.ply`` and ``<scene>_classes.ply``: the points coloured by instance and by predicted class,
  each with the vertex properties ``instance`` (the proposal id, -1 none), ``label`` (label id, -1 none) and
  ``score`` (:data:`~nvsmask3d.data.labelled_ply.POINT_PROPERTIES`);
- ``<scene>_legend.png``: each class present, its colour and its instance count;
- ``<scene>_splat.ply``: the trained Gaussians in the 3D Gaussian Splatting PLY layout that nerfstudio's
  ``ns-export gaussian-splat`` writes (:func:`splat_properties`), every Gaussian of an instance in its class colour.

A point in several proposals belongs to the highest-scoring one (ties: the first,
:func:`~nvsmask3d.data.labelled_ply.point_instances`). The scene's files are built in a staging folder inside
``DIR`` and moved into place together: an earlier export of the scene stays whole until the new one is complete.
``DIR/<scene>/`` carries the marker of an export (:mod:`nvsmask3d.data.ownership`); a folder of that name without
it, or holding other files, is the user's and is never replaced. Staging folders a killed export left are removed
by the next export into ``DIR``.
"""

from __future__ import annotations

import os
import shutil
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
from torch import Tensor

from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.io import fsync_directory, full_disk_reported
from nvsmask3d.data.labelled_ply import point_instances, write_labelled_ply, write_legend_png, write_splat_ply
from nvsmask3d.data.ownership import EXPORT, check_owned_folder, owned_staging, remove_stale_staging, write_marker
from nvsmask3d.data.palette import NONE_COLOUR, class_colours, instance_colours
from nvsmask3d.eval.label_cache import CachedLabels

SH_C0 = 0.28209479177387814
"""The degree-0 spherical-harmonics constant: colour = SH_DC · C0 + 0.5."""

STAGING_PREFIX = ".exporting-"
"""Prefix of the staging folder of a scene's export inside the export folder."""

FILE_SUFFIXES = ("_instances.ply", "_classes.ply", "_legend.png", "_splat.ply")
"""The files of one scene, ``<scene><suffix>``."""

COMMAND = "nvsmask3d export"
"""What writes the scene folders (their marker names it)."""


@dataclass(frozen=True)
class SceneLabels:
    """A scene's labelled proposals, as the export draws them."""

    masks: np.ndarray
    """[K, N] bool proposals that got a label."""
    proposal_ids: np.ndarray
    """[K] int64 proposal ids (the proposals file's columns)."""
    label_ids: np.ndarray
    """[K] int64 label ids."""
    scores: np.ndarray
    """[K] float64 scores."""
    class_list: ClassList
    """The classes the labels come from."""

    @property
    def num_points(self) -> int:
        return int(self.masks.shape[1])


def scene_labels(proposal_masks: Tensor, source_index: Tensor, cached: CachedLabels) -> SceneLabels:
    """The :class:`SceneLabels` of cached labels over the scene's proposals ([M, N] masks, [M] ids)."""
    rows = torch.as_tensor(cached.rows, dtype=torch.long)
    return SceneLabels(proposal_masks[rows].cpu().numpy(), source_index[rows].cpu().numpy().astype(np.int64),
                       cached.label_ids, cached.scores, cached.class_list)


@dataclass(frozen=True)
class PointLabels:
    """What each point of a scene shows."""

    owner: np.ndarray
    """[N] int32 row of :class:`SceneLabels` the point belongs to (-1: none)."""
    instance: np.ndarray
    """[N] int32 proposal id (-1: none)."""
    label: np.ndarray
    """[N] int32 label id (-1: none)."""
    score: np.ndarray
    """[N] float32 score (0: none)."""


def _per_point(values: np.ndarray, owner: np.ndarray, none, dtype) -> np.ndarray:
    """``values[owner]`` where a point has an owner, ``none`` elsewhere."""
    if len(values) == 0:
        return np.full(owner.shape, none, dtype)
    return np.where(owner >= 0, values[np.maximum(owner, 0)], none).astype(dtype)


def point_labels(labels: SceneLabels) -> PointLabels:
    """Each point's instance (the highest-scoring proposal that holds it), label and score."""
    owner = point_instances(labels.masks, labels.scores)
    return PointLabels(owner, _per_point(labels.proposal_ids, owner, -1, np.int32),
                       _per_point(labels.label_ids, owner, -1, np.int32),
                       _per_point(labels.scores, owner, 0.0, np.float32))


def class_colour_table(class_list: ClassList) -> Dict[int, Tuple[int, int, int]]:
    """Label id → colour over a class list (:func:`~nvsmask3d.data.palette.class_colours`)."""
    colours = class_colours(class_list.name, class_list.ids)
    return {int(i): tuple(int(c) for c in colours[k]) for k, i in enumerate(class_list.ids)}


def instance_point_colours(points: PointLabels) -> np.ndarray:
    """[N, 3] uint8: each point in its instance's colour (the K-th labelled proposal: colour K), grey for none."""
    table = np.vstack([np.asarray(NONE_COLOUR, np.uint8)[None], instance_colours(int(points.owner.max()) + 1)])
    return table[points.owner + 1]


def class_point_colours(points: PointLabels, class_list: ClassList) -> np.ndarray:
    """[N, 3] uint8: each point in its class's colour, grey for none."""
    out = np.tile(np.asarray(NONE_COLOUR, np.uint8), (points.label.shape[0], 1))
    for label, rgb in class_colour_table(class_list).items():
        out[points.label == label] = rgb
    return out


def legend_entries(labels: SceneLabels, points: PointLabels) -> List[Tuple[str, Tuple[int, int, int], int]]:
    """(class name, colour, instances) of every class with an instance that owns a point, in class-list order."""
    shown = np.unique(points.owner[points.owner >= 0])
    counts: Dict[int, int] = {}
    for k in shown.tolist():
        counts[int(labels.label_ids[k])] = counts.get(int(labels.label_ids[k]), 0) + 1
    colours, names = class_colour_table(labels.class_list), labels.class_list.id_to_name
    return [(names[i], colours[i], counts[i]) for i in labels.class_list.ids if i in counts]


def splat_properties(model, rgb: Optional[np.ndarray] = None, coloured: Optional[np.ndarray] = None) -> "OrderedDict[str, np.ndarray]":
    """The model's Gaussians as the vertex properties of nerfstudio's ``ns-export gaussian-splat`` (its SH mode),
    in its order: x y z, nx ny nz (zeros), f_dc_0..2, f_rest_* (channel-major, as the original 3DGS code),
    opacity (logit), scale_0..2 (log), rot_0..3 (wxyz), every Gaussian kept (vertex i is point i).

    ``rgb`` ([N, 3] uint8) and ``coloured`` ([N] bool): the Gaussians of ``coloured`` take that colour, as a
    view-independent one (SH DC = (rgb - 0.5) / C0, higher orders zero); the others keep their own."""
    with torch.no_grad():
        means = model.means.detach().float().cpu().numpy()
        dc = model.shs_0.detach().float()  # [N, 3]
        degree = int(model.config.sh_degree)
        if degree == 0:  # the model keeps logit(RGB) without SH (model.py); splat files hold SH DC
            dc = (torch.sigmoid(dc) - 0.5) / SH_C0
        dc = dc.cpu().numpy().copy()
        rest = (model.shs_rest.detach().float().transpose(1, 2).contiguous().cpu().numpy().reshape(len(means), -1)
                if degree > 0 else np.zeros((len(means), 0), np.float32))
        opacity = model.opacities.detach().float().cpu().numpy().reshape(-1)
        scales = model.scales.detach().float().cpu().numpy()
        quats = model.quats.detach().float().cpu().numpy()
    if rgb is not None:
        sel = np.ones(len(means), bool) if coloured is None else np.asarray(coloured, bool)
        dc[sel] = (np.asarray(rgb, np.float64)[sel] / 255.0 - 0.5) / SH_C0
        rest[sel] = 0.0
    props: "OrderedDict[str, np.ndarray]" = OrderedDict()
    for i, axis in enumerate("xyz"):
        props[axis] = means[:, i]
    for axis in ("nx", "ny", "nz"):
        props[axis] = np.zeros(len(means), np.float32)
    for i in range(3):
        props[f"f_dc_{i}"] = dc[:, i]
    for i in range(rest.shape[1]):
        props[f"f_rest_{i}"] = rest[:, i]
    props["opacity"] = opacity
    for i in range(3):
        props[f"scale_{i}"] = scales[:, i]
    for i in range(4):
        props[f"rot_{i}"] = quats[:, i]
    return props


def scene_files(out_dir: Path, scene: str) -> List[Path]:
    """The files :func:`export_scene` writes for ``scene``."""
    return [Path(out_dir) / scene / f"{scene}{suffix}" for suffix in FILE_SUFFIXES]


def check_replaceable(out_dir: Path, scene: str, option: str = "--output") -> None:
    """Refuse (one line) an ``out_dir/scene`` that an export may not replace: one without the export's marker, or
    holding files the export did not write (:func:`~nvsmask3d.data.ownership.check_owned_folder`)."""
    check_owned_folder(Path(out_dir) / scene, EXPORT, COMMAND, option, given=Path(out_dir),
                       allowed=[p.name for p in scene_files(out_dir, scene)])


def _write_files(folder: Path, scene: str, model, labels: SceneLabels, points: PointLabels) -> None:
    xyz = model.means.detach().float().cpu().numpy()
    class_rgb = class_point_colours(points, labels.class_list)
    write_labelled_ply(folder / f"{scene}_instances.ply", xyz, instance_point_colours(points), points.instance,
                       points.label, points.score)
    write_labelled_ply(folder / f"{scene}_classes.ply", xyz, class_rgb, points.instance, points.label, points.score)
    write_legend_png(folder / f"{scene}_legend.png", legend_entries(labels, points))
    write_splat_ply(folder / f"{scene}_splat.ply", splat_properties(model, class_rgb, points.owner >= 0))


def export_scene(out_dir: Path, scene: str, model, labels: SceneLabels) -> Path:
    """Write a scene's files (see the module docstring) into ``out_dir/scene/``, replacing an earlier export of
    the scene whole (only an export: see :func:`check_replaceable`); returns that folder. ``model``: the scene's
    trained Gaussians (one per point)."""
    out_dir = Path(out_dir)
    if labels.num_points != int(model.means.shape[0]):
        raise ValueError(f"{labels.num_points} labelled points, the model has {int(model.means.shape[0])} Gaussians")
    check_replaceable(out_dir, scene)
    points = point_labels(labels)
    target = out_dir / scene
    with full_disk_reported(out_dir, option="--output"):
        out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(out_dir, STAGING_PREFIX)
        with owned_staging(out_dir, f"{STAGING_PREFIX}{scene}.", COMMAND) as staging:
            built = staging / scene
            built.mkdir()
            _write_files(built, scene, model, labels, points)
            write_marker(built, EXPORT, COMMAND)
            fsync_directory(built)
            aside = staging / "replaced"
            if target.exists():
                os.replace(target, aside)  # renames only from here: no room needed, nothing half-written
            try:
                os.replace(built, target)
            except BaseException:
                if aside.exists():
                    os.replace(aside, target)
                raise
            fsync_directory(out_dir)
            shutil.rmtree(aside, ignore_errors=True)
    return target
