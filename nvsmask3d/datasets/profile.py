"""What a dataset is to nvsmask3d: one :class:`DatasetProfile` per dataset folder of :mod:`nvsmask3d.datasets`.

A profile gathers everything that differs between datasets, so nothing outside ``datasets/`` compares a dataset's
name: its dataparser config, how its scenes are listed and found, the paper's defaults for it (carried into every
scene's :class:`~nvsmask3d.data.scene_metadata.SceneMetadata` as :class:`DatasetDefaults`), its class list and
benchmark format (in those defaults), and the scenes a benchmark runs when none are named.

Profiles are cheap to import: the callables import the dataset's dataparser (and so nerfstudio) only when called,
which keeps ``nvsmask3d --help`` and ``nvsmask3d ap`` fast.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, List, Mapping, Optional, Tuple

from nvsmask3d.data.classes import ClassListFiles
from nvsmask3d.data.scene_metadata import DatasetDefaults
from nvsmask3d.settings.headline import DEFAULT_HEADLINE, Headline, check_headline
from nvsmask3d.settings.ranges import check_option

ParserConfigFn = Callable[[Path, str, Path], Any]
"""(dataset root, scene name, cache folder) -> the scene's nerfstudio ``DataParserConfig``; the cache folder takes
the files the dataparser derives (fused clouds, remapped depth, converted ground truth)."""


@dataclass(frozen=True)
class DatasetProfile:
    """One dataset: its dataparser, its scenes, and the paper's settings for it."""

    name: str
    """The name ``--dataset`` takes and results carry (lower case, no spaces)."""
    description: str
    """One line for ``--help`` and the dataparser's listing."""
    defaults: DatasetDefaults
    """Depth tolerance, top-k, class list and export format of every scene of the dataset."""
    dataparser_config: ParserConfigFn
    """Builds the scene's dataparser config (see :data:`ParserConfigFn`)."""
    list_scenes: Callable[[Path], List[str]]
    """The scene names under a dataset root, sorted (an empty list when there are none)."""
    resolve_scene_dir: Callable[[Path, str], Path]
    """The folder of one scene under a dataset root; a missing scene is a ``UserInputError`` naming it."""
    default_scenes: Callable[[Path, List[str]], Optional[List[str]]] = field(default=lambda root, found: None)
    """(dataset root, scenes found) -> the scenes a benchmark runs when ``--scenes`` is not given (the paper's
    scenes or the dataset's validation split), or None for every scene found."""
    frame_stride: int = 1
    """The frame stride the dataparser uses when its ``--frame-stride`` is left at None (the paper's sampling of
    the sequence)."""
    class_lists: Mapping[str, ClassListFiles] = field(default_factory=dict)
    """The class lists the dataset packages, by name (``get_class_list`` of the registry finds them); its
    ``defaults.class_list`` names one of these or another registered dataset's."""
    aliases: Tuple[str, ...] = ()
    """Other spellings ``--dataset`` accepts (e.g. 'scannet++')."""
    headline: Headline = DEFAULT_HEADLINE
    """Which AP the dataset's literature reports and results lead with (:mod:`nvsmask3d.settings.headline`):
    'scene-mean' (the NVSMask3D paper on Replica and ScanNet++; a profile that names none) or 'pooled' (ScanNet's
    benchmark, OpenMask3D and Open-YOLO 3D on ScanNet and ScanNet200). Copied into ``defaults.headline``."""

    def __post_init__(self) -> None:
        if not self.name or self.name != self.name.strip().lower() or " " in self.name:
            raise ValueError(f"DatasetProfile.name must be lower case without spaces, got {self.name!r}")
        # The defaults are the options' values when left unset: the options' ranges hold for them.
        check_option("--top-k", self.defaults.top_k)
        check_option("--depth-threshold", self.defaults.depth_tolerance)
        check_option("--frame-stride", self.frame_stride)
        check_headline(self.headline, f"DatasetProfile {self.name!r} headline")
        if self.defaults.headline is None:  # the profile gives it: every scene's defaults carry it
            object.__setattr__(self, "defaults", replace(self.defaults, headline=self.headline))
        elif self.defaults.headline != self.headline:
            raise ValueError(f"DatasetProfile {self.name!r}: headline {self.headline!r} but its defaults say "
                             f"{self.defaults.headline!r}")
