"""The prompt kinds' names, apart from :mod:`nvsmask3d.nvs.prompts` (whose package imports torch): the command-line
options take them, and ``nvsmask3d --help`` must not import torch."""

from typing import Literal

#: The prompt kinds as command-line choices (``PromptConfig.kind``, ``nvsmask3d eval --prompt``); equal to the keys
#: of :data:`~nvsmask3d.nvs.prompts.kinds.PROMPT_KINDS` (a test checks they agree).
PromptKind = Literal["crop", "blur", "segmented-gaussian"]
