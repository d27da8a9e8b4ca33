"""A PLY header's element counts checked against the file's size, before plyfile allocates what they claim.

plyfile sizes every element's rows by its header's count before reading any of them: an ASCII header of 10¹²
vertices asks for terabytes. :func:`check_ply_counts` parses the header with plyfile's own parser (the reader's)
and refuses counts that the bytes after it cannot hold. Plain numpy and plyfile; no torch, no nerfstudio.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from nvsmask3d.console import UserInputError

PLY_HEADER_MAX = 1 << 20
"""Bytes searched for a PLY header (real headers: a few hundred bytes; comments rarely more than a few KB)."""


def check_ply_counts(path: Path) -> None:
    """Refuse a PLY whose header declares more elements than the file's data can hold. Each row takes at least
    its scalar properties' bytes and its lists' length fields (binary), or a character and a separator per
    property (ASCII). The header is parsed by plyfile's own parser (the reader's), within its first
    :data:`PLY_HEADER_MAX` bytes.

    Raises:
        UserInputError: one line naming the file, the element and its count; plyfile's ``PlyParseError`` (or a
        ``ValueError``) for a header it cannot parse, as :meth:`plyfile.PlyData.read` raises it.
    """
    from plyfile import PlyData, PlyListProperty

    size = path.stat().st_size
    with open(path, "rb") as f:
        stream = io.BytesIO(f.read(PLY_HEADER_MAX))
    ply = PlyData._parse_header(stream)  # the header alone; the rows are read by PlyData.read once checked
    data = size - stream.tell() + (1 if ply.text else 0)  # ASCII: the last row may lack its newline
    needed = 0
    for element in ply.elements:
        if element.count < 0:
            raise UserInputError(f"{path}: PLY header declares {element.count} '{element.name}' elements; re-export "
                                 "the file")
        if ply.text:
            row = max(2 * len(element.properties), 1)
        else:
            row = sum(np.dtype(p.list_dtype(ply.byte_order)[0] if isinstance(p, PlyListProperty)
                               else p.dtype(ply.byte_order)).itemsize for p in element.properties)
        needed += element.count * row
        if needed > data:
            raise UserInputError(
                f"{path}: PLY header declares {element.count} '{element.name}' elements, more than the file's "
                f"{max(size - stream.tell(), 0)} bytes of data can hold (truncated or damaged); re-export the file"
            )
