"""The ``nvsmask3d`` command line (tyro subcommands).

nerfstudio 1.1.5 calls torch APIs this torch reports as deprecated (``torch.jit.script`` at import, ``custom_fwd``
and ``GradScaler`` when training in-process). The notices are nerfstudio's, not actionable by a user, and they
would break the rule that a mistake prints exactly one line, so the command silences exactly those
(:mod:`nvsmask3d.quiet`); ``ns-train`` prints the import-time ones before it loads the nvsmask3d method.
"""

from nvsmask3d.quiet import quiet_known_warnings

quiet_known_warnings()
