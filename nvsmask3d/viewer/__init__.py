"""nvsmask3d in nerfstudio's viewer: a panel with an instance's reference and interpolated cameras, their prompts,
and free-text queries.

``frustums`` (pure: views → frustum specs), ``session`` (the trained scene, views, features and queries behind the
panel, no GUI), ``panel`` (the viser GUI and scene nodes) and ``control`` (the ``ViewerControl`` the pipeline
exposes). The pipeline imports only ``control``; the panel and the session load when a viewer starts.
"""
