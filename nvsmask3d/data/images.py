"""Colour images and depth-map headers, read one way: with Pillow, the pixels as stored in the file.

Every size, every pixel the package reads (the dataparsers' checks, RGB-D fusion, the views) and nerfstudio's
training loader (``InputDataset.get_numpy_image``, Pillow too) see the same pixel grid, so intrinsics, poses and
pixels agree. Each problem is one :class:`~nvsmask3d.console.UserInputError` line naming the file:

- **EXIF orientation** is refused, not applied (:data:`ORIENTATIONS`). A file tagged "rotate 90°" stores its pixels
  unrotated; nerfstudio trains on the stored grid, COLMAP solves its poses on it, but other tools (and every image
  viewer) turn the image first, and nothing in the file tells which grid the poses and intrinsics describe. Reading
  either one would silently train a rotated scene when the guess is wrong (a 180° turn keeps the size, so no check
  could catch it); the one line says how to make the file say what it is.
- **Pillow's pixel limit** (``Image.MAX_IMAGE_PIXELS``, its decompression-bomb guard) is one line for a file over
  it, not the traceback of ``DecompressionBombError`` (or the warning below twice the limit).
- **A colour image nerfstudio cannot train on** (palette, 16-bit grey, CMYK, ...: :data:`COLOUR_MODES`).
- **A listed size of another aspect** than the image (:func:`check_listed_size`): intrinsics scaled to it would be
  stretched.

Pillow is imported where used, so importing this module stays cheap.
"""

from __future__ import annotations

import os
import re
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Tuple

import numpy as np

from nvsmask3d.console import UserInputError

ORIENTATION_TAG = 0x0112
"""The EXIF tag of the orientation (1: as stored)."""

ORIENTATIONS = {2: "mirrored", 3: "rotated 180°", 4: "mirrored vertically", 5: "mirrored and rotated 90° clockwise",
                6: "rotated 90° clockwise", 7: "mirrored and rotated 90° counter-clockwise",
                8: "rotated 90° counter-clockwise"}
"""EXIF orientations other than 1, as a viewer turns the stored pixels to show them."""

COLOUR_MODES = ("RGB", "RGBA", "L")
"""Pillow modes of the colour images read: what nerfstudio's loader turns into 3 (or 4) 8-bit channels. A palette
(``P``) would train on its indices, ``LA`` stops its loader, CMYK passes for RGBA, 16-bit grey wraps around."""

SIZE_ROUNDING_PX = 1.0
"""How far (pixels) each side of a rescaled image may be from the exact scale of the size listed for it: a
downscaled copy rounds its sides to whole pixels (ns-process-data's ``images_2/`` of an odd width)."""

ASPECT_TOLERANCE = 0.01
"""Relative aspect difference a rescale may make beyond rounding: ScanNet's exporter resizes its 1296x968 colour
frames to 640x480 (0.4 %), and the intrinsics follow per axis, which is right for such a resize."""

_TAIL_BYTES = 64
"""How far from a file's end its end marker is looked for (encoders may pad a few bytes after it)."""

_PIXELS = re.compile(r"\((\d+) pixels\)")


def _too_large(path: Path, what: str, err: Exception) -> UserInputError:
    from PIL import Image

    found = _PIXELS.search(str(err))
    size = f"{int(found.group(1)):,} pixels" if found else "too many pixels"
    return UserInputError(
        f"{path}: {what} of {size}, over the {Image.MAX_IMAGE_PIXELS:,} the image reader opens (Pillow's "
        "decompression-bomb limit); downscale it"
    )


@contextmanager
def open_image(path: Path, what: str = "image") -> Iterator[Any]:
    """The file opened with Pillow (its header read, its pixels not yet decoded); a file that cannot be opened,
    or one over Pillow's pixel limit, is one line naming it and ``what`` it is ("image", "depth map")."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with warnings.catch_warnings():
            # Below twice the limit Pillow only warns, then decodes it all: refused the same way.
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(path)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as err:
        raise _too_large(path, what, err) from None
    except FileNotFoundError:
        raise UserInputError(f"{path}: {what} not found") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as err:
        raise UserInputError(f"{path}: unreadable {what} ({type(err).__name__})") from None
    with img:
        yield img


def orientation(img) -> int:
    """The EXIF orientation of an opened image (1 when it has none), read from the header only.

    A PNG's ``eXIf`` chunk after its pixel data is not read: Pillow would decode the image to reach it. Such a
    file is still read consistently (stored pixels everywhere), only not refused."""
    if img.format == "PNG" and "exif" not in img.info:
        return 1
    try:
        value = img.getexif().get(ORIENTATION_TAG, 1)
    except Exception:  # noqa: BLE001 - a damaged EXIF block: the pixels are still the stored ones
        return 1
    return int(value) if isinstance(value, int) else 1


def image_size(path: Path, what: str = "image") -> Tuple[int, int]:
    """(width, height) of an image as stored, read from its header only (no decoding).

    Refused in one line: a file Pillow cannot open or over its pixel limit, an EXIF orientation other than 1 (see
    the module docstring), and for colour images (``what`` "image") a mode outside :data:`COLOUR_MODES`.

    Args:
        path: image file (JPEG, PNG, ...).
        what: word used in the error message ("image", "depth map").
    """
    with open_image(path, what) as img:
        turned = orientation(img)
        if turned != 1:
            raise UserInputError(
                f"{path}: EXIF orientation {turned} ({ORIENTATIONS.get(turned, 'unknown')}): viewers show the {what} "
                "turned, nerfstudio and COLMAP read it as stored, and nothing tells which one the poses describe; "
                "remove the tag if the poses were computed on the stored pixels (as COLMAP does: exiftool "
                "-Orientation= -overwrite_original <images>), else save the pixels turned and compute the poses again"
            )
        if what == "image" and img.mode not in COLOUR_MODES:
            raise UserInputError(
                f"{path}: colour image of Pillow mode {img.mode}, not 8-bit RGB, RGBA or grey; save it as an 8-bit "
                "RGB JPEG or PNG"
            )
        return int(img.size[0]), int(img.size[1])


def check_complete(path: Path, what: str = "image") -> None:
    """A JPEG or PNG that ends as one must (JPEG's end-of-image marker FF D9, PNG's IEND chunk near the end);
    a truncated file is one UserInputError line naming it. Reads only the file's last bytes. Other formats pass."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            head = handle.read(8)
            size = handle.seek(0, os.SEEK_END)
            handle.seek(max(0, size - _TAIL_BYTES))
            tail = handle.read()
    except OSError as err:
        raise UserInputError(f"{path}: unreadable {what} ({err.strerror})") from None
    if head[:2] == b"\xff\xd8":
        ok, kind = b"\xff\xd9" in tail, "JPEG"
    elif head == b"\x89PNG\r\n\x1a\n":
        ok, kind = b"IEND" in tail, "PNG"
    else:
        return
    if not ok:
        raise UserInputError(
            f"{path}: truncated {kind} {what} ({size} bytes, no end marker); restore the file from the dataset"
        )


def read_rgb(path: Path) -> np.ndarray:
    """Decode a colour image as [H, W, 3] uint8 RGB, the pixels as stored (no EXIF turn, alpha dropped, grey
    repeated), as nerfstudio's loader reads them."""
    with open_image(path, "image") as img:
        try:
            return np.ascontiguousarray(np.asarray(img.convert("RGB")))
        except (OSError, ValueError, SyntaxError) as err:
            raise UserInputError(f"{path}: unreadable image ({type(err).__name__}: expected an 8-bit colour JPEG or "
                                 "PNG)") from None


def check_listed_size(listed: Tuple[int, int], actual: Tuple[int, int], where: str, image: Path) -> None:
    """One line when an image is not the frame its intrinsics were given for, scaled: ``listed`` (w, h) swapped
    (a frame turned after its intrinsics were written) or of another aspect (intrinsics scaled to it would stretch
    one axis). The same aspect at another scale passes: the caller rescales the intrinsics, as for a downscaled copy.

    Args:
        listed: (w, h) the intrinsics are given for.
        actual: (width, height) of the image, from its header.
        where: the file and frame that lists ``listed`` (messages).
        image: the image (messages).
    """
    w, h = int(listed[0]), int(listed[1])
    width, height = int(actual[0]), int(actual[1])
    if (w, h) == (width, height):
        return
    # The scales each side allows, one pixel of rounding either way: they overlap for a rescaled copy.
    low = max((width - SIZE_ROUNDING_PX) / w, (height - SIZE_ROUNDING_PX) / h)
    high = min((width + SIZE_ROUNDING_PX) / w, (height + SIZE_ROUNDING_PX) / h)
    if low <= high or abs((width / height) / (w / h) - 1.0) <= ASPECT_TOLERANCE:
        return
    if (w, h) == (height, width):
        raise UserInputError(
            f"{where}: intrinsics are for {w}x{h} but {image} is {width}x{height}: w and h are swapped (a frame "
            "turned after its intrinsics were written); turn the image back, or give it intrinsics of its own"
        )
    raise UserInputError(
        f"{where}: intrinsics are for {w}x{h} (aspect {w / h:.3f}) but {image} is {width}x{height} (aspect "
        f"{width / height:.3f}): not a rescaled copy of the frame they describe, so scaling them would stretch one "
        "axis; give the image's own w, h and intrinsics"
    )
