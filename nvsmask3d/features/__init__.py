"""Image and text features of the prompts (docs/method.md#clip, #fusion, #labels).

``encoder`` (the :class:`~nvsmask3d.features.encoder.EncoderProtocol` every reader uses), ``clip`` (its open_clip
implementation, :class:`~nvsmask3d.features.clip.ClipConfig` and the ``build_encoder`` factory), ``fusion``
(per-proposal feature fusion) and ``labels`` (classes and free-text queries by cosine similarity).
"""
