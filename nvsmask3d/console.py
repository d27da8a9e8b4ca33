"""The package's one rich console, and user-facing errors."""

from __future__ import annotations

import sys

from rich.console import Console
from rich.markup import escape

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


INTERRUPTED = "interrupted: stopped before the end; files already written are complete, nothing half-written was left"
"""The one line printed on Ctrl-C (every file is written atomically, so none is left half-written)."""


def print_error(message: object) -> None:
    """One red ``error:`` line; the message's own brackets are printed as they are (no rich markup)."""
    CONSOLE.print(f"[bold red]error:[/bold red] {escape(str(message))}", soft_wrap=True, highlight=False)


def print_interrupted() -> None:
    """The one yellow line of a Ctrl-C."""
    CONSOLE.print(f"[bold yellow]{escape(INTERRUPTED)}[/bold yellow]", soft_wrap=True, highlight=False)


_previous_hook = sys.__excepthook__


def _user_error_hook(exc_type, exc, tb) -> None:
    if issubclass(exc_type, UserInputError):
        print_error(exc)
        return
    if issubclass(exc_type, KeyboardInterrupt):
        print_interrupted()
        return
    _previous_hook(exc_type, exc, tb)


def install_user_error_hook() -> None:
    """Make an uncaught ``UserInputError`` (or Ctrl-C) print one line instead of a traceback (also under
    ``ns-train``).

    Other exceptions go to the previously installed hook unchanged. Idempotent.
    """
    global _previous_hook
    if sys.excepthook is not _user_error_hook:
        _previous_hook = sys.excepthook
        sys.excepthook = _user_error_hook
