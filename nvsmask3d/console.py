"""The package's one rich console, and user-facing errors."""

from __future__ import annotations

from rich.console import Console

CONSOLE = Console(width=120)


class UserInputError(ValueError):
    """A problem with what the user gave us (paths, files, options).

    Command-line entry points print its message as one line and exit with status 2, without a traceback.
    """
