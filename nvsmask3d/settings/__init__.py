"""The settings floor: what a run is asked to do, resolved and recorded, with no torch, nerfstudio or open_clip.

- :mod:`.identity`: the one digest, file stamp and CLIP identity every cache and hash is keyed by;
- :mod:`.run`: :class:`~.run.RunSettings`, every value of one evaluation made concrete from the scene's dataset
  defaults and the command's options (:func:`~.run.resolve_run_settings`), and where each came from.
"""
