"""nvsmask3d: open-vocabulary 3D instance segmentation with hard visual prompts and camera pose interpolation
on 3D Gaussian Splatting, as a nerfstudio plugin.

Kept import-light on purpose: every ``ns-*`` command imports all plugins' entry points.
"""

__version__ = "0.1.0"
