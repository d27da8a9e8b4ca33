"""The package's one rich console, and user-facing errors."""

from __future__ import annotations

import os
import sys
from typing import Optional

from rich.console import Console
from rich.markup import escape

CONSOLE = Console(width=120, emoji=False)
"""The package's console. Emoji codes are off, so a path such as ``a:x:b`` prints as it is; rich markup stays on
for the package's own styles, so text from users (paths, names, messages) goes through ``escape`` or
:func:`print_warning` / :func:`print_error`."""


def progress_bar(description: str, transient: bool = True, disable: bool = False, unit: str = "it"):
    """The package's progress bar on the shared console: description, bar, done/total, the rate (``unit``/s) and
    the time left. None is drawn when the console is not a terminal (a log file, CI), so logs stay short."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn(f"[bold]{escape(description)}"),
        BarColumn(),
        MofNCompleteColumn(),
        _rate_column(unit),
        TimeRemainingColumn(),
        console=CONSOLE,
        transient=transient,
        disable=disable or not CONSOLE.is_terminal,
    )


def format_rate(speed: Optional[float], unit: str) -> str:
    """A rate as the bars show it: ``"12.5 prompts/s"``, ``"1,234 prompts/s"``, ``"0.25 frames/s"``, ``"? it/s"``
    while unknown."""
    if speed is None:
        return f"? {unit}/s"
    if speed >= 100:
        return f"{speed:,.0f} {unit}/s"
    return f"{speed:.1f} {unit}/s" if speed >= 1 else f"{speed:.2f} {unit}/s"


def _rate_column(unit: str):
    """A rich column of a task's rate (rich's own speed columns are for bytes)."""
    from rich.progress import ProgressColumn
    from rich.text import Text

    class RateColumn(ProgressColumn):
        def render(self, task) -> Text:
            speed = task.finished_speed if task.finished else task.speed
            return Text(format_rate(speed, unit), style="progress.data.speed")

    return RateColumn()


class UserInputError(ValueError):
    """A problem with what the user gave us (paths, files, options).

    Command-line entry points print its message as one line and exit with status 2, without a traceback.
    """


def shorten(text: str, limit: int) -> str:
    """``text`` whitespace-collapsed to one line of at most ``limit`` characters: cut at a word boundary and ended
    with "…" when longer (mid-word only when no space falls in the second half of the kept part)."""
    text = " ".join(str(text).split())
    if len(text) <= limit:
        return text
    cut = text[: max(limit - 1, 1)]
    if text[len(cut)] != " ":  # the cut falls inside a word: end at the last word boundary instead
        space = cut.rfind(" ")
        if space >= limit // 2:
            cut = cut[:space]
    return cut.rstrip(" ,;:") + "…"


def exception_line(exc: BaseException, limit: int = 200) -> str:
    """``"Type: message"`` of an exception on one line of at most ``limit`` characters (see :func:`shorten`); only
    ``"Type"`` when the message is empty or merely repeats the type's name."""
    name = type(exc).__name__
    message = " ".join(str(exc).split())
    if not message or message == name:
        return name
    return shorten(f"{name}: {message}", limit)


INTERRUPTED = "interrupted: stopped before the end; files already written are complete, nothing half-written was left"
"""The one line printed on Ctrl-C (every file is written atomically, so none is left half-written)."""


def print_error(message: object) -> None:
    """One red ``error:`` line; the message's own brackets are printed as they are (no rich markup)."""
    CONSOLE.print(f"[bold red]error:[/bold red] {escape(str(message))}", soft_wrap=True, highlight=False)


def print_warning(message: object) -> None:
    """One yellow line; the message is printed as it is (no rich markup), unwrapped (a path in it stays copyable)."""
    CONSOLE.print(f"[yellow]{escape(str(message))}[/yellow]", soft_wrap=True, highlight=False)


def print_interrupted() -> None:
    """The one yellow line of a Ctrl-C."""
    CONSOLE.print(f"[bold yellow]{escape(INTERRUPTED)}[/bold yellow]", soft_wrap=True, highlight=False)


_previous_hook = sys.__excepthook__


def _user_error_hook(exc_type, exc, tb) -> Optional[int]:
    """The one line of an uncaught ``UserInputError`` (or Ctrl-C), and the exit status it calls for (2, or 130);
    any other exception goes to the previous hook (None)."""
    if issubclass(exc_type, UserInputError):
        print_error(exc)
        return 2
    if issubclass(exc_type, KeyboardInterrupt):
        print_interrupted()
        return 130
    _previous_hook(exc_type, exc, tb)
    return None


def _exit_now(status: int) -> None:
    """End the process with ``status`` from inside ``sys.excepthook`` (where ``sys.exit`` has no effect and the
    interpreter would exit with 1): the ``atexit`` handlers run and the streams are flushed first, as on a normal
    exit."""
    import atexit

    try:
        atexit._run_exitfuncs()  # what the interpreter runs on its way out; os._exit skips it
    except Exception:  # noqa: BLE001 - the handlers' own errors are printed by atexit; the status stays
        pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


def _exiting_user_error_hook(exc_type, exc, tb) -> None:
    """``sys.excepthook`` of the ``ns-*`` commands: :func:`_user_error_hook`'s line, then exit status 2 for a
    ``UserInputError`` and 130 for Ctrl-C, as every ``nvsmask3d`` command exits (an interactive interpreter, where
    the hook reports each uncaught exception of a statement, only gets the line)."""
    status = _user_error_hook(exc_type, exc, tb)
    if status is not None and not (hasattr(sys, "ps1") or sys.flags.interactive):
        _exit_now(status)


def install_user_error_hook() -> None:
    """Make an uncaught ``UserInputError`` (or Ctrl-C) print one line instead of a traceback and end the process
    with status 2 (130 for Ctrl-C), also under ``ns-train``.

    Other exceptions go to the previously installed hook unchanged. Idempotent.
    """
    global _previous_hook
    if sys.excepthook is not _exiting_user_error_hook:
        _previous_hook = sys.excepthook
        sys.excepthook = _exiting_user_error_hook
