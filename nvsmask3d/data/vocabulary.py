"""Your own words: the class names ``--vocabulary`` gives, as a :class:`~nvsmask3d.data.classes.ClassList`.

``--vocabulary "chair, lamp, potted plant"`` (comma-separated, newlines too) or ``--vocabulary FILE`` (one name per
line or comma-separated; blank lines are skipped). The file is read as untrusted text: UTF-8, at most
:data:`MAX_FILE_BYTES`. An existing folder (``--vocabulary vdir``, with or without a slash) is one line, never a
class named after it. An empty name or a name given twice is one line naming it. No torch: the command's options
are built from this module.

Names are NFC-normalised (Unicode's composed form): "café" typed with a composed é and "café" typed as e plus a
combining accent are one string, the one CLIP reads and the one matched, case-sensitively, against the dataset's
class names. Two names equal after that normalisation (or after folding spaces and case) are refused as a repeated
name rather than merged: merging would silently drop one of the names the user listed and shift the ids 0..K-1 of
the names after it, and the user typed them as two classes, so a line that says which name repeats which is the
answer that changes nothing they did not ask for.
"""

from __future__ import annotations

import os
import re
import unicodedata
from pathlib import Path
from typing import List, Optional, Tuple

from nvsmask3d.console import UserInputError
from nvsmask3d.data.classes import ClassList

MAX_FILE_BYTES = 1 << 20
"""A vocabulary file larger than this is refused (a class list is a few kilobytes)."""

VOCABULARY = "vocabulary"
"""The ``ClassList.name`` of a vocabulary."""


def _read_file(path: Path) -> str:
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise UserInputError(f"--vocabulary {path}: {size} bytes, larger than a class list can be "
                             f"({MAX_FILE_BYTES} at most); pass a file with one class name per line")
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise UserInputError(f"--vocabulary {path}: not UTF-8 text; pass a text file with one class name per line"
                             ) from None


def _looks_like_a_path(value: str) -> bool:
    text = value.strip()
    return os.sep in text or "/" in text or text.lower().endswith((".txt", ".csv", ".json", ".yaml", ".yml"))


def vocabulary_names(value: str) -> List[str]:
    """The class names of a ``--vocabulary`` value: a file's lines, or the text itself, split at commas, each
    NFC-normalised.

    Raises:
        UserInputError: no name at all, an empty name (",," or a trailing comma), a name given twice (the same
        name once NFC-normalised and spaces and case are folded), a folder, or a file that is not small UTF-8 text.
    """
    source = value
    one_item = "\n" not in value and "," not in value
    if one_item and os.path.isfile(value):
        source = _read_file(Path(value))
        where = f"--vocabulary {value}"
    elif one_item and (os.path.isdir(value) or _looks_like_a_path(value)):
        # a folder, or a mistyped file name, is not one class named after it
        what = "a folder, not a file" if os.path.isdir(value) else "no such file"
        raise UserInputError(f"--vocabulary {value}: {what}; pass a text file with one class name per line, or the "
                             'names themselves ("chair, lamp")')
    else:
        where = "--vocabulary"
    lines = [line for line in source.splitlines() if line.strip()]
    raw_names = [item.strip() for line in lines for item in line.split(",")]
    names = [unicodedata.normalize("NFC", name) for name in raw_names]
    if not names:
        raise UserInputError(f'{where}: no class names; pass names separated by commas ("chair, lamp") or a file '
                             "with one name per line")
    if "" in names:
        raise UserInputError(f"{where}: name {names.index('') + 1} of {len(names)} is empty; remove the extra comma")
    seen = {}
    for raw, name in zip(raw_names, names):
        key = unicodedata.normalize("NFC", re.sub(r"\s+", " ", name).casefold())
        if key in seen:
            first_raw, first = seen[key]
            how = " in another Unicode form" if first_raw != raw and first == name else ""
            raise UserInputError(f"{where}: {name!r} is given twice (as {first!r} before{how}); list each class once")
        seen[key] = (raw, name)
    return names


def parse_vocabulary(value: str) -> ClassList:
    """``--vocabulary`` as a class list with ids 0..K-1, every name evaluated, in the order given."""
    names = tuple(vocabulary_names(value))
    return ClassList(name=VOCABULARY, names=names, ids=tuple(range(len(names))), eval_names=names)


def labelling_classes(vocabulary: Optional[str], dataset_classes: ClassList, has_ground_truth: bool
                      ) -> Tuple[ClassList, Optional[str]]:
    """The classes a scene is labelled with, and why no AP can be computed (None when it can).

    Without a vocabulary: the dataset's class list. With one: its names, scored against the ground truth only when
    the scene has one and every name is a class of the dataset's list (then with the dataset's label ids);
    otherwise with ids 0..K-1 and the reason in words.
    """
    if vocabulary is None:
        return dataset_classes, None if has_ground_truth else "the scenes have no ground truth"
    words = parse_vocabulary(vocabulary)
    if not has_ground_truth:
        return words, "the scenes have no ground truth"
    lookup = dataset_classes.name_to_id
    unknown = [name for name in words.names if name not in lookup]
    if unknown:
        more = f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""
        return words, (f"{unknown[0]!r}{more} is not a class of the ground truth's {dataset_classes.name} list, so "
                       "the ground truth cannot score it")
    return ClassList(name=VOCABULARY, names=words.names, ids=tuple(lookup[n] for n in words.names),
                     eval_names=words.names), None
