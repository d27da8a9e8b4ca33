"""Files from elsewhere: no pickled code runs, no read leaves the folder it belongs to.

A user's inputs may come from a colleague or a download. Torch files are read with ``weights_only`` (tensors,
numbers and containers only; :func:`load_torch_file`), and a path is read only once its links are resolved and it
is found inside its root: :func:`resolve_inside` for the folders a user names (predictions, ground truth),
:func:`resolve_listed` for the paths a dataset's files list (frames, ``file_path`` entries).
"""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

from nvsmask3d.console import UserInputError
from nvsmask3d.data.io import NAME_MAX, fits_file_name

PATH_MAX = 4096
"""The longest path, in bytes, Linux opens (``PATH_MAX``)."""

_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def printable_path(path: os.PathLike | str) -> str:
    """``path`` for a one-line message: NUL bytes, newlines and other control characters written as escapes
    (``\\x00``), so a path from a listing cannot break the line or hide part of itself."""
    return _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", os.fspath(path))


def unusable_path(path: os.PathLike | str) -> Optional[str]:
    """Why no file can have this path, in words (a NUL byte, a name over :data:`~nvsmask3d.data.io.NAME_MAX`
    bytes, a path over :data:`PATH_MAX` bytes), or None. The operating system refuses such a path with an error
    that names nothing (``ValueError: embedded null byte``, ``OSError: File name too long``)."""
    text = os.fspath(path)
    if "\0" in text:
        return "it holds a NUL byte"
    size = len(text.encode("utf-8", "surrogateescape"))
    if size >= PATH_MAX:
        return f"it is {size} bytes long, more than the {PATH_MAX - 1} a path can have"
    long = next((part for part in text.split(os.sep) if not fits_file_name(part)), None)
    if long is not None:
        return (f"a name in it is {len(long.encode('utf-8', 'surrogateescape'))} bytes long, more than the "
                f"{NAME_MAX} a file name can have")
    return None


def _resolved_inside(path, root) -> Tuple[Path, bool]:
    """(``path`` with every link resolved, whether that is ``root`` or inside it, ``root`` resolved too)."""
    resolved, base = Path(os.path.realpath(path)), Path(os.path.realpath(root))
    return resolved, resolved == base or base in resolved.parents


def resolve_inside(path: Path, root: Path, what: str) -> Path:
    """``path`` with every symbolic link resolved, refused when it ends outside ``root`` (itself resolved, so a
    linked root the user named is followed): a link inside a folder must not make a reader open, and quote in its
    messages, a file elsewhere. ``what`` names the root in the message ("predictions folder"). A path no file can
    have (:func:`unusable_path`) is refused by name.

    Returns:
        The resolved path (read that one, not ``path``, so the link is followed once).
    """
    why = unusable_path(path)
    if why is not None:
        raise UserInputError(f"{printable_path(path)}: cannot name a file in the {what} {root} ({why})")
    resolved, inside = _resolved_inside(path, root)
    if not inside:
        raise UserInputError(
            f"{path}: resolves to {resolved}, outside the {what} {root}; copy the file into {root} instead of "
            "linking to it"
        )
    return resolved


def resolve_listed(path: os.PathLike | str, root: os.PathLike | str, what: str) -> Path:
    """``path`` with its links resolved, when it stays inside ``root`` (itself resolved); else one UserInputError
    line naming ``what`` the path is, the path and the root.

    For paths that a file of the dataset names (a transforms listing, a folder's entries): an absolute path, a
    ``..`` or a symlink must not make the package read a file outside the data the user pointed it at, and a path
    no file can have (:func:`unusable_path`: a NUL byte, a name too long) is refused by name, not with the
    operating system's nameless error.
    """
    why = unusable_path(path)
    if why is not None:
        raise UserInputError(f"{printable_path(path)}: {what} cannot name a file ({why}); correct it where it is listed")
    resolved, inside = _resolved_inside(path, root)
    if not inside:
        via = "" if Path(path) == resolved else f" (it resolves to {resolved})"
        raise UserInputError(f"{path}: {what} leads outside {root}{via}; only files inside it are read")
    return resolved


_REFUSED_GLOBAL = re.compile(r"GLOBAL (\S+) (?:was not an allowed global|whose module \S+ is blocked)")
_REFUSED_BUILD = "Can only build Tensor, Parameter, OrderedDict or types allowlisted"


def refused_torch_load(err: BaseException) -> Optional[str]:
    """What a ``weights_only`` ``torch.load`` refused to build, in words ("pickled Python objects (io.open)"); None
    when ``err`` is another failure (a missing, torn or foreign file)."""
    message = str(err)
    if isinstance(err, pickle.UnpicklingError):
        names = sorted(set(_REFUSED_GLOBAL.findall(message)))
        if names:
            return f"pickled Python objects ({', '.join(names)})"
        return "pickled Python data other than tensors" if _REFUSED_BUILD in message else None
    if isinstance(err, RuntimeError) and "TorchScript archives" in message:
        return "a TorchScript archive (code)"
    return None


def numpy_globals() -> List[Tuple[object, str]]:
    """What ``torch.save`` of numeric numpy arrays and numbers needs to load back: numpy's array, number and dtype
    constructors, which build arrays and numbers from raw bytes and nothing else, and the numeric and boolean
    dtype classes (object, string and structured dtypes stay refused), under numpy 2's module names and numpy 1's."""
    try:
        from numpy._core.multiarray import _reconstruct, scalar
    except ImportError:  # numpy 1
        from numpy.core.multiarray import _reconstruct, scalar

    codes = "?" + np.typecodes["AllInteger"] + np.typecodes["AllFloat"]
    dtype_classes = {type(np.dtype(code)) for code in codes}
    names: List = [(np.ndarray, "numpy.ndarray"), (np.dtype, "numpy.dtype")]
    names += sorted(dtype_classes, key=lambda cls: cls.__name__)
    for module in ("numpy._core", "numpy.core"):
        names += [(_reconstruct, f"{module}.multiarray._reconstruct"), (scalar, f"{module}.multiarray.scalar")]
    return names


def allow_numpy_in_checkpoints() -> None:
    """Let every ``weights_only`` ``torch.load`` of the process (nerfstudio's own too) read numpy numbers and
    arrays: nerfstudio's learning-rate schedulers leave numpy floats in a checkpoint's scheduler and optimizer
    state, which ``weights_only`` refuses by default. Only :func:`numpy_globals` is added. Idempotent."""
    import torch

    torch.serialization.add_safe_globals(numpy_globals())


def load_torch_file(path: os.PathLike | str, what: str, instead: str, numpy: bool = False):
    """``torch.load`` (on CPU) of a file someone may have handed over: tensors, numbers, strings, None and
    containers of them only (``weights_only=True``), so no code in the file ever runs.

    Args:
        path: the file.
        what: what it is, for the message ("proposals file").
        instead: what to pass instead, for the message ("save the masks as a .npy array").
        numpy: also accept numpy arrays and numbers (tools that use numpy save them with ``torch.save``).

    A file holding anything more is one UserInputError line naming it, saying what it holds and ``instead``;
    other failures (missing, truncated, not a torch file) propagate for the caller to word.
    """
    import torch

    # Only what is not allowed yet: leaving the context removes its globals, also ones the process had allowed.
    present = torch.serialization.get_safe_globals()
    allowed = [item for item in numpy_globals() if item not in present] if numpy else []
    try:
        with torch.serialization.safe_globals(allowed):
            return torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError) as err:
        refused = refused_torch_load(err)
        if refused is not None:
            raise UserInputError(f"{path}: this {what} holds {refused}, not loaded for safety; {instead}") from None
        if isinstance(err, pickle.UnpicklingError):  # torch's text would advise weights_only=False: not for users
            raise pickle.UnpicklingError("not a torch.save file, or a damaged one") from None
        raise
