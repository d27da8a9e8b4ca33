"""The registry of dataset profiles: one line per dataset, as nerfstudio's ``dataparser_configs`` is one entry per
dataparser. ``--dataset`` choices, the benchmark and the entry points come from it.

Adding a dataset: a folder ``datasets/<name>/`` exporting a :class:`DatasetProfile` (and its dataparser), one line in
:data:`PROFILES`, and one ``nerfstudio.dataparser_configs`` entry point in ``pyproject.toml`` (for ``ns-train``).

Outside the package, a profile is added without touching it, as nerfstudio adds dataparsers: an entry point of the
group ``nvsmask3d.datasets`` in the plugin's own package, or ``NVSMASK3D_DATASETS=module:ATTR[,module:ATTR…]``
in the environment (inherited by benchmark workers), each naming a :class:`DatasetProfile`; or, in one process,
:func:`register_profile`.
"""

from __future__ import annotations

import importlib
import os
from functools import lru_cache
from importlib.metadata import entry_points
from typing import Dict, List

from nvsmask3d.console import UserInputError, exception_line
from nvsmask3d.data.classes import ClassList, ClassListFiles
from nvsmask3d.datasets import capture, replica, scannet, scannetpp
from nvsmask3d.datasets.profile import DatasetProfile
from nvsmask3d.settings.headline import DEFAULT_HEADLINE, Headline

PROFILES: Dict[str, DatasetProfile] = {
    "replica": replica.PROFILE,
    "scannetpp": scannetpp.PROFILE,
    "scannet200": scannet.PROFILE, "scannet": scannet.SCANNET20,  # one dataparser, two class lists
    "capture": capture.PROFILE,
}


DEFAULT_DATASET = "replica"
"""The dataset commands assume when none is named (the method config's default dataparser is Replica's), and whose
defaults a scene of no registered profile gets."""


ENTRY_POINT_GROUP = "nvsmask3d.datasets"
ENV_VAR = "NVSMASK3D_DATASETS"
_plugins_loaded = False
_plugin_modules: List[str] = []


def _load_object(spec: str, where: str) -> DatasetProfile:
    module, _, attr = spec.strip().partition(":")
    _plugin_modules.append(module)
    try:
        obj = importlib.import_module(module)
        for part in filter(None, attr.split(".")):
            obj = getattr(obj, part)
    except Exception as err:  # a broken plugin is one line naming it, whatever it raised
        raise UserInputError(f"{where} {spec}: cannot load the dataset profile ({exception_line(err, 160)})") from None
    if not isinstance(obj, DatasetProfile):
        raise UserInputError(f"{where} {spec}: not a DatasetProfile (found {type(obj).__name__})")
    return obj


def load_plugins() -> None:
    """Register the profiles of the ``nvsmask3d.datasets`` entry points and of ``NVSMASK3D_DATASETS`` (once)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        register_profile(_load_object(ep.value, f"entry point {ep.name} ="), replace=True)
    for spec in filter(None, (s.strip() for s in os.environ.get(ENV_VAR, "").split(","))):
        register_profile(_load_object(spec, f"{ENV_VAR}"), replace=True)


def plugin_modules() -> List[str]:
    """The modules the dataset plugins were loaded from (their run configs name classes there)."""
    load_plugins()
    return list(dict.fromkeys(_plugin_modules))


def profile_names() -> List[str]:
    """The registered dataset names, in registration order (the plugins' after the built-in ones)."""
    load_plugins()
    return list(PROFILES)


def register_profile(profile: DatasetProfile, replace: bool = False) -> DatasetProfile:
    """Add a profile (a plugin's or a test's dataset); an existing name is refused unless ``replace``."""
    if profile.name in PROFILES and not replace and PROFILES[profile.name] is not profile:
        raise ValueError(f"a dataset profile named {profile.name!r} is already registered")
    PROFILES[profile.name] = profile
    return profile


def fallback_profile() -> DatasetProfile:
    """The profile of a scene that names none (:data:`DEFAULT_DATASET`'s): its defaults are the ones used."""
    return get_profile(DEFAULT_DATASET)


def get_profile(name: str) -> DatasetProfile:
    """The profile of a dataset name (case-insensitive, aliases accepted); an unknown name is one line listing the
    registered ones."""
    load_plugins()
    key = str(name).strip().lower()
    if key in PROFILES:
        return PROFILES[key]
    for profile in PROFILES.values():
        if key in profile.aliases:
            return profile
    raise UserInputError(f"--dataset {name}: unknown dataset (registered: {', '.join(profile_names())})")


def class_list_headline(name: str) -> Headline:
    """The headline of the dataset whose class list ``name`` is (the first profile that packages it, as
    :func:`get_class_list` finds it); the scene mean for a name no profile packages."""
    load_plugins()
    for profile in PROFILES.values():
        if name in profile.class_lists:
            return profile.headline
    return DEFAULT_HEADLINE


def class_list_names() -> List[str]:
    """The names of the registered class lists (every profile's ``class_lists``), in registration order."""
    load_plugins()
    return list(dict.fromkeys(name for profile in PROFILES.values() for name in profile.class_lists))


def get_class_list(name: str) -> ClassList:
    """The class list ``name`` of the registered profiles (the first that names it); an unknown name is one line
    listing the registered ones."""
    load_plugins()
    for profile in PROFILES.values():
        if name in profile.class_lists:
            return _load_class_list(str(name), profile.class_lists[name])
    raise UserInputError(f"unknown class list {name!r}: choose one of {', '.join(class_list_names())}")


@lru_cache(maxsize=None)
def _load_class_list(name: str, files: ClassListFiles) -> ClassList:
    return files.load(name)
