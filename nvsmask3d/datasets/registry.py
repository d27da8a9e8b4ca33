"""The registry of dataset profiles: one line per dataset, as nerfstudio's ``dataparser_configs`` is one entry per
dataparser. ``--dataset`` choices, the benchmark and the entry points come from it.

Adding a dataset: a folder ``datasets/<name>/`` exporting a :class:`DatasetProfile` (and its dataparser), one line in
:data:`PROFILES`, and one ``nerfstudio.dataparser_configs`` entry point in ``pyproject.toml`` (for ``ns-train``).
A profile can also be added at run time with :func:`register_profile` (plugins, tests).
"""

from __future__ import annotations

from typing import Dict, List

from nvsmask3d.console import UserInputError
from nvsmask3d.datasets import replica, scannetpp
from nvsmask3d.datasets.profile import DatasetProfile

PROFILES: Dict[str, DatasetProfile] = {
    "replica": replica.PROFILE,
    "scannetpp": scannetpp.PROFILE,
}


DEFAULT_DATASET = "replica"
"""The dataset commands assume when none is named (the method config's default dataparser is Replica's)."""


def profile_names() -> List[str]:
    """The registered dataset names, in registration order."""
    return list(PROFILES)


def register_profile(profile: DatasetProfile, replace: bool = False) -> DatasetProfile:
    """Add a profile (a plugin's or a test's dataset); an existing name is refused unless ``replace``."""
    if profile.name in PROFILES and not replace and PROFILES[profile.name] is not profile:
        raise ValueError(f"a dataset profile named {profile.name!r} is already registered")
    PROFILES[profile.name] = profile
    return profile


def get_profile(name: str) -> DatasetProfile:
    """The profile of a dataset name (case-insensitive, aliases accepted); an unknown name is one line listing the
    registered ones."""
    key = str(name).strip().lower()
    if key in PROFILES:
        return PROFILES[key]
    for profile in PROFILES.values():
        if key in profile.aliases:
            return profile
    raise UserInputError(f"--dataset {name}: unknown dataset (registered: {', '.join(PROFILES)})")
