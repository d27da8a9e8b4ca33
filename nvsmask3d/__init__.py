"""nvsmask3d: open-vocabulary 3D instance segmentation with hard visual prompts and camera pose interpolation
on 3D Gaussian Splatting, as a nerfstudio plugin.

Kept import-light on purpose: every ``ns-*`` command imports all plugins' entry points.
"""

from nvsmask3d import moved_modules

__version__ = "0.1.0"

moved_modules.install()  # earlier runs' config.yml name classes at their old module paths
