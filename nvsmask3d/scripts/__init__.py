"""The ``nvsmask3d`` command line (tyro subcommands).

nerfstudio 1.1.5 decorates its camera helpers with ``torch.jit.script``, which this torch reports as deprecated on
stderr at import time. The notice is nerfstudio's, not actionable by a user, and it would break the rule that a
mistake prints exactly one line, so the command silences that one warning (``ns-train`` still shows it).
"""

import warnings

warnings.filterwarnings("ignore", message=r"`torch\.jit\.script` is deprecated", category=FutureWarning)
