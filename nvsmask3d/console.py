"""The package's one rich console, and user-facing errors."""

from __future__ import annotations

import sys

from rich.console import Console

CONSOLE = Console(width=120)


def progress_bar(description: str, transient: bool = True, disable: bool = False):
    """The package's progress bar (description, bar, n/total, time left) on the shared console."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn(f"[bold]{description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=CONSOLE,
        transient=transient,
        disable=disable,
    )


class UserInputError(ValueError):
    """A problem with what the user gave us (paths, files, options).

    Command-line entry points print its message as one line and exit with status 2, without a traceback.
    """


_previous_hook = sys.__excepthook__


def _user_error_hook(exc_type, exc, tb) -> None:
    if issubclass(exc_type, UserInputError):
        CONSOLE.print(f"[bold red]error:[/bold red] {exc}", soft_wrap=True, highlight=False)
        return
    _previous_hook(exc_type, exc, tb)


def install_user_error_hook() -> None:
    """Make an uncaught ``UserInputError`` print one line instead of a traceback (also under ``ns-train``).

    Other exceptions go to the previously installed hook unchanged. Idempotent.
    """
    global _previous_hook
    if sys.excepthook is not _user_error_hook:
        _previous_hook = sys.excepthook
        sys.excepthook = _user_error_hook
