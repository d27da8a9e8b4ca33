"""Small readers and writers for scene data: PLY points, depth PNGs, poses and intrinsics.

Plain numpy (plus plyfile and OpenCV, imported where used); no nerfstudio import. Every reader raises
:class:`nvsmask3d.console.UserInputError` with one line naming the file and what was expected. Colour images and
image headers are read in :mod:`nvsmask3d.data.images`.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from nvsmask3d.console import UserInputError, print_error
from nvsmask3d.data.ply_header import check_ply_counts

# OpenCV camera axes (x right, y down, z forward) -> OpenGL/nerfstudio axes (x right, y up, z backward):
# flip the camera's y and z axes, i.e. right-multiply camera-to-world by diag(1, -1, -1, 1).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def opencv_c2w_to_opengl(c2w: np.ndarray) -> np.ndarray:
    """Convert OpenCV camera-to-world poses to OpenGL (nerfstudio) camera-to-world.

    Args:
        c2w: [..., 4, 4] or [..., 3, 4] camera-to-world, OpenCV camera axes.

    Returns:
        The same shape, OpenGL camera axes (camera y and z columns negated); the camera centre is unchanged.
    """
    c2w = np.asarray(c2w, dtype=np.float64)
    assert c2w.shape[-2:] in ((4, 4), (3, 4)), c2w.shape
    return c2w @ _CV_TO_GL  # [..., R, 4] @ [4, 4]


# ----------------------------------------------------------------------------------------------------------------
# PLY points
# ----------------------------------------------------------------------------------------------------------------


def read_ply_points(path: Path) -> Tuple[np.ndarray, np.ndarray]:
    """Read the vertices of a PLY file (point cloud or mesh) in file order.

    Faces, normals and other properties are ignored; nothing is sorted, deduplicated or shuffled.

    Args:
        path: the .ply file.

    Returns:
        xyz: [N, 3] float32 positions, all finite (else a one-line error with the count); rgb: [N, 3] uint8
        colours (mid grey where the file has none).
    """
    from plyfile import PlyData, PlyElementParseError, PlyParseError

    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path}: PLY file not found")
    try:
        check_ply_counts(path)  # before plyfile allocates what the header claims
        try:
            # Triangle faces can be memory-mapped instead of parsed one by one (a big speed-up on meshes).
            ply = PlyData.read(str(path), known_list_len={"face": {"vertex_indices": 3, "vertex_index": 3}})
        except PlyElementParseError:
            ply = PlyData.read(str(path))  # polygon faces of other sizes: slow generic path
    except UserInputError:
        raise
    except (PlyParseError, ValueError, OSError, EOFError) as err:
        raise UserInputError(f"{path}: not a readable PLY file ({err})") from None
    if "vertex" not in ply:
        raise UserInputError(f"{path}: PLY file has no 'vertex' element")
    vertex = ply["vertex"].data
    names = vertex.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise UserInputError(f"{path}: PLY vertices lack x, y, z properties (found: {', '.join(names)})")
    with np.errstate(over="ignore"):  # beyond float32: inf, refused below
        xyz = np.stack([np.asarray(vertex[k], dtype=np.float32) for k in ("x", "y", "z")], axis=1)
    bad = int(np.count_nonzero(~np.isfinite(xyz).all(axis=1)))
    if bad:  # one Gaussian per vertex: a NaN position would break the scene box, the k-NN scales and rendering
        raise UserInputError(
            f"{path}: {bad} of {len(xyz)} vertices have NaN or infinite coordinates; repair or re-export the points"
        )
    colour_keys = next(
        (keys for keys in (("red", "green", "blue"), ("r", "g", "b")) if set(keys) <= set(names)),
        None,
    )
    if colour_keys is None:
        rgb = np.full((len(xyz), 3), 128, dtype=np.uint8)
    else:
        cols = np.stack([np.asarray(vertex[k]) for k in colour_keys], axis=1)
        if np.issubdtype(cols.dtype, np.floating):
            scale = 255.0 if cols.size and float(np.nanmax(cols)) <= 1.0 else 1.0
            cols = np.round(np.nan_to_num(cols.astype(np.float64)) * scale)
        rgb = np.clip(cols, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(xyz), np.ascontiguousarray(rgb)


def write_ply_points(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """Write a binary little-endian PLY point cloud (x, y, z float32; red, green, blue uint8), atomically.

    The file is written to a temporary name in the same folder and renamed into place, so readers never see a
    half-written file and a failure leaves nothing behind. The parent folder must exist.

    Args:
        path: destination .ply file.
        xyz: [N, 3] positions.
        rgb: [N, 3] uint8 colours.
    """
    from plyfile import PlyData, PlyElement

    xyz = np.asarray(xyz)
    rgb = np.asarray(rgb)
    assert xyz.ndim == 2 and xyz.shape[1] == 3, xyz.shape
    assert rgb.shape == xyz.shape, (rgb.shape, xyz.shape)
    vertex = np.empty(
        len(xyz),
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")],
    )
    for i, key in enumerate(("x", "y", "z")):
        vertex[key] = xyz[:, i].astype(np.float32)
    for i, key in enumerate(("red", "green", "blue")):
        vertex[key] = rgb[:, i].astype(np.uint8)
    buf = io.BytesIO()  # in memory first: the size is known, so a full disk says how much it needed
    PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<").write(buf)
    atomic_write_bytes(Path(path), buf.getvalue())


def read_json(path: Path, what: str):
    """Parse a JSON file; a missing or unreadable file is one UserInputError line naming it and ``what`` it is."""
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path}: {what} not found")
    try:
        with open(path, "r", encoding="utf-8") as handle:
            return json.load(handle)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserInputError(f"{path}: not a readable JSON {what} ({type(err).__name__}: {err})") from None


def _umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


NAME_MAX = 255
"""The longest file name, in bytes, of the filesystems the project writes to (ext4, xfs, btrfs, tmpfs)."""

_TEMP_PREFIX_MAX = 64
"""Temporary names beside a file keep at most this many bytes of the file's name (tempfile adds 8 random
characters and a suffix), so a file name that fits :data:`NAME_MAX` always has a temporary name that fits too."""


def short_prefix(prefix: str) -> str:
    """``prefix`` for a temporary name, cut to :data:`_TEMP_PREFIX_MAX` bytes with a hash of the whole when longer
    (still telling which file it is for, and distinct for names that share their start)."""
    raw = prefix.encode("utf-8", "surrogateescape")
    if len(raw) <= _TEMP_PREFIX_MAX:
        return prefix
    digest = hashlib.sha256(raw).hexdigest()[:8]
    head = raw[: _TEMP_PREFIX_MAX - len(digest) - 2].decode("utf-8", "ignore")  # never half a character
    return f"{head}~{digest}."


def fits_file_name(name: str) -> bool:
    """``name`` is short enough to be a file name (:data:`NAME_MAX` bytes in UTF-8)."""
    return len(name.encode("utf-8", "surrogateescape")) <= NAME_MAX


# ----------------------------------------------------------------------------------------------------------------
# Atomic writes, and a full disk in one line
# ----------------------------------------------------------------------------------------------------------------

_FULL_DISK = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded"}
"""The errors of a write that did not fit, and how the one line words them."""


def format_bytes(n: int) -> str:
    """A byte count for people, in decimal units: ``0 B``, ``512 B``, ``1.5 kB``, ``12.3 MB``."""
    if n < 1000:
        return f"{int(n)} B"
    units = ("kB", "MB", "GB", "TB")
    power = 1
    while power < len(units) and n / 1000**power >= 999.95:  # 999.96 kB would print as "1000.0 kB"
        power += 1
    return f"{n / 1000**power:.1f} {units[power - 1]}"


def free_bytes(path: Path) -> Optional[int]:
    """Bytes an unprivileged user can still write on the filesystem of ``path`` (or of its nearest existing
    folder); None when that cannot be told."""
    path = Path(path).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def full_disk_cause(exc: BaseException) -> Optional[OSError]:
    """The ENOSPC / EDQUOT ``OSError`` behind ``exc``: itself, or one in its cause/context chain (torch.save turns
    a failed write of a real file into a RuntimeError whose context is the OSError)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in _FULL_DISK:
            return exc
        exc = exc.__cause__ or exc.__context__
    return None


class DiskFullError(UserInputError):
    """Output that did not fit: its disk (or the user's quota) is full. Printed as the one line
    ``<path>: no space left on the device (needs about 12.3 MB, 0 B free); free some space[ or pass another
    --<option>]`` and exit status 2, like every other refused input."""

    def __init__(self, path: Path, needed: Optional[int] = None, code: int = errno.ENOSPC,
                 option: Optional[str] = None):
        self.path, self.needed, self.code, self.option = Path(path), needed, code, option
        # A quota is per user, not per filesystem: the filesystem's free space would mislead.
        self.free = free_bytes(self.path) if code == errno.ENOSPC else None
        super().__init__(f"{self.path}: {self.reason}; free some space" + (f" or pass another {option}" if option
                                                                          else ""))

    @property
    def reason(self) -> str:
        """``no space left on the device (needs about 12.3 MB, 0 B free)``: what failed, without the path."""
        sizes = ([f"needs about {format_bytes(self.needed)}"] if self.needed is not None else []) + (
            [f"{format_bytes(self.free)} free"] if self.free is not None else [])
        return _FULL_DISK[self.code] + (f" ({', '.join(sizes)})" if sizes else "")

    def replaced(self, path: Optional[Path] = None, needed: Optional[int] = None,
                 option: Optional[str] = None) -> "DiskFullError":
        """The same failure told of ``path`` (needing ``needed``) and pointing at ``option``; None keeps a field."""
        return DiskFullError(self.path if path is None else path, self.needed if needed is None else needed,
                             self.code, self.option if option is None else option)

    def __reduce__(self):
        # Crosses process boundaries (benchmark workers) as the plain one-line error it prints.
        return UserInputError, (str(self),)


@contextmanager
def full_disk_reported(path: Optional[Path] = None, needed: Union[None, int, Callable[[], int]] = None,
                       option: Optional[str] = None) -> Iterator[None]:
    """Make a full disk inside the block the one :class:`DiskFullError` line.

    An ENOSPC / EDQUOT failure (also one wrapped by torch) becomes a DiskFullError naming ``path``; one raised
    already (by :func:`atomic_open`) is told of ``path`` when given, else of its own file. ``needed``: the bytes the
    block writes (or a function that tells them, called only on failure); ``option``: the command-line option that
    names another place for this output. Without ``path``, an OSError that is not yet a DiskFullError passes.
    """
    try:
        yield
    except DiskFullError as err:
        raise err.replaced(path, needed() if callable(needed) else needed, option) from None
    except Exception as exc:
        cause = full_disk_cause(exc)
        if cause is None or path is None:
            raise
        raise DiskFullError(path, needed() if callable(needed) else needed, cause.errno, option) from None


def write_each(writes: Sequence[Tuple[str, Callable[[], None]]]) -> None:
    """Run every ``(option, write)`` even when an earlier one finds its disk full, so each output that fits is
    written; then the full disks: one error line each (pointing at the option), the last raised (exit status 2)."""
    failures = []
    for option, write in writes:
        try:
            with full_disk_reported(option=option):
                write()
        except DiskFullError as err:
            failures.append(err)
    for err in failures[:-1]:
        print_error(err)
    if failures:
        raise failures[-1]


@contextmanager
def atomic_open(path: Path, size: Optional[int] = None) -> Iterator[BinaryIO]:
    """A binary file handle whose content appears at ``path`` only when the block succeeds.

    Written to a temporary name in the same folder, flushed to disk, then renamed into place: readers never see a
    half-written file and a failure (or Ctrl-C) leaves nothing behind. The parent folder must exist. The file
    gets the mode of a plain ``open``: 0666 less the umask. A full disk is a :class:`DiskFullError` naming
    ``path`` and ``size``, the bytes the block writes when the caller knows them.
    """
    path = Path(path)
    with full_disk_reported(path, size):
        fd, tmp = tempfile.mkstemp(prefix=short_prefix(f".{path.name}."), suffix=".tmp", dir=str(path.parent))
        try:
            # mkstemp makes the file 0600; give it the mode a plain open() would (0666 less the umask).
            os.chmod(tmp, 0o666 & ~_umask())
            with os.fdopen(fd, "wb") as handle:
                yield handle
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, len(data)) as handle:
        handle.write(data)


def fsync_directory(folder: Path) -> None:
    """Flush a folder's entries (the renames into it) to disk; a no-op where folders cannot be opened."""
    try:
        fd = os.open(str(folder), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def staging_directory(parent: Path, prefix: str) -> Iterator[Path]:
    """A new empty folder inside ``parent`` in which to build files (or folders) that must appear all at once.

    It sits on the destination's filesystem, so its entries can be moved into place with ``os.replace``; it is
    removed, with whatever is still in it, when the block ends (success, failure or Ctrl-C). ``parent`` must exist.
    A long ``prefix`` (one built from a scene name) is shortened (:func:`short_prefix`).
    """
    tmp = Path(tempfile.mkdtemp(prefix=short_prefix(prefix), dir=str(parent)))
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ----------------------------------------------------------------------------------------------------------------
# Images and depth maps
# ----------------------------------------------------------------------------------------------------------------


def cache_file(folder: Path, name: str, kind: str, digest: str, suffix: str) -> Path:
    """``<folder>/<name>_<kind>_<digest><suffix>``, the name shortened where it would not fit a file name (the
    digest keys the file; the scene name is only for people)."""
    file_name = f"{name}_{kind}_{digest}{suffix}"
    if not fits_file_name(file_name):
        file_name = f"{short_prefix(name)}_{kind}_{digest}{suffix}"
    return Path(folder) / file_name


def read_depth_png(path: Path) -> np.ndarray:
    """Read a single-channel 16-bit depth PNG as [H, W] uint16 raw values (divide by the depth scale for metres)."""
    import cv2

    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise UserInputError(f"{path}: unreadable depth map (expected a 16-bit single-channel PNG)")
    if depth.ndim != 2 or depth.dtype != np.uint16:  # 8 bits cannot hold depth at any useful scale
        raise UserInputError(
            f"{path}: depth map must be a single-channel 16-bit PNG, got {depth.dtype} with shape {depth.shape}"
        )
    return depth


# ----------------------------------------------------------------------------------------------------------------
# Poses and intrinsics
# ----------------------------------------------------------------------------------------------------------------


def _load_numbers(path: Path, what: str) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path}: {what} file not found")
    try:
        with open(path, "r", encoding="utf-8") as handle:
            rows = [line.split() for line in handle if line.strip() and not line.lstrip().startswith("#")]
        values = [[float(v) for v in row] for row in rows]
    except (ValueError, UnicodeDecodeError) as err:
        raise UserInputError(f"{path}: {what} must be whitespace-separated numbers ({err})") from None
    if not values or len({len(row) for row in values}) != 1:
        raise UserInputError(f"{path}: {what} must be a table of numbers with the same count on every line")
    return np.asarray(values, dtype=np.float64)


def read_pose_txt(path: Path) -> np.ndarray:
    """Read a 4x4 pose matrix (4 lines of 4 numbers; 3 lines of 4 also accepted). May contain inf/nan.

    Returns:
        [4, 4] float64.
    """
    mat = _load_numbers(path, "pose")
    if mat.shape == (3, 4):
        mat = np.concatenate([mat, [[0.0, 0.0, 0.0, 1.0]]], axis=0)
    if mat.shape != (4, 4):
        raise UserInputError(f"{path}: pose must be a 4x4 matrix, got {mat.shape[0]}x{mat.shape[1]}")
    return mat


def read_trajectory_txt(path: Path) -> np.ndarray:
    """Read a NICE-SLAM style trajectory: one row-major 4x4 matrix (16 numbers) per line.

    Returns:
        [N, 4, 4] float64 (may contain inf/nan; callers decide what to do with those).
    """
    mat = _load_numbers(path, "trajectory")
    if mat.shape[1] != 16:
        raise UserInputError(f"{path}: trajectory lines must hold 16 numbers (a row-major 4x4), got {mat.shape[1]}")
    return mat.reshape(-1, 4, 4)


def read_intrinsics_txt(path: Path) -> np.ndarray:
    """Read a camera matrix from text: 3x3, or 4x4 (top-left 3x3 used).

    Returns:
        [3, 3] float64 K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    """
    mat = _load_numbers(path, "intrinsics")
    if mat.shape not in ((3, 3), (4, 4)):
        raise UserInputError(f"{path}: intrinsics must be a 3x3 or 4x4 matrix, got {mat.shape[0]}x{mat.shape[1]}")
    K = mat[:3, :3].copy()
    check_camera_matrix(K, str(path))
    return K


def check_camera_matrix(K: np.ndarray, where: str) -> None:
    """One line naming the field of a [3, 3] camera matrix that is wrong: non-finite or non-positive focal
    lengths, a non-finite principal point, any other non-finite entry (skew, last row)."""
    fx, fy = K[0, 0], K[1, 1]
    if not (np.isfinite(fx) and np.isfinite(fy) and fx > 0 and fy > 0):
        raise UserInputError(f"{where}: intrinsics need finite, positive focal lengths (got fx={fx}, fy={fy})")
    cx, cy = K[0, 2], K[1, 2]
    if not (np.isfinite(cx) and np.isfinite(cy)):
        raise UserInputError(f"{where}: intrinsics need a finite principal point (got cx={cx}, cy={cy})")
    if not np.all(np.isfinite(K)):
        raise UserInputError(f"{where}: intrinsics hold a non-finite value (got {K.tolist()})")


def read_cam_params_json(path: Path) -> Dict[str, float]:
    """Read a NICE-SLAM ``cam_params.json`` (``{"camera": {w, h, fx, fy, cx, cy, scale}}``).

    Returns:
        dict with float values for the keys w, h, fx, fy, cx, cy and (if present) scale.
    """
    try:
        with open(path, "r", encoding="utf-8") as handle:
            cam = json.load(handle)["camera"]
        out = {k: float(cam[k]) for k in ("w", "h", "fx", "fy", "cx", "cy")}
        if "scale" in cam:
            out["scale"] = float(cam["scale"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise UserInputError(
            f'{path}: expected JSON {{"camera": {{"w", "h", "fx", "fy", "cx", "cy", "scale"}}}} '
            f"({type(err).__name__}: {err})"
        ) from None
    check_camera_matrix(np.array([[out["fx"], 0.0, out["cx"]], [0.0, out["fy"], out["cy"]], [0.0, 0.0, 1.0]]),
                        str(path))
    if not all(np.isfinite(out[k]) and out[k] >= 1 for k in ("w", "h")):
        raise UserInputError(f"{path}: image size must be at least 1x1 (got w={out['w']}, h={out['h']})")
    return out


# ----------------------------------------------------------------------------------------------------------------
# Numbered files
# ----------------------------------------------------------------------------------------------------------------


def numbered_files(folder: Path, pattern: str) -> List[Tuple[int, Path]]:
    """Files of ``folder`` whose name fully matches ``pattern`` (a regex with one group of digits), sorted by number.

    Sorting is numeric, so ``10.jpg`` comes after ``9.jpg``.

    Returns:
        [(number, path), ...] in increasing number order.
    """
    regex = re.compile(pattern, re.IGNORECASE)
    found: List[Tuple[int, Path]] = []
    for entry in Path(folder).iterdir():
        match = regex.fullmatch(entry.name)
        if match and entry.is_file():
            found.append((int(match.group(1)), entry))
    found.sort(key=lambda item: (item[0], item[1].name))
    numbers = [n for n, _ in found]
    if len(set(numbers)) != len(numbers):
        dup = next(n for n in numbers if numbers.count(n) > 1)
        names = [p.name for n, p in found if n == dup]
        raise UserInputError(f"{folder}: several files have frame number {dup}: {', '.join(names)}")
    return found


def format_frames(names: Sequence[str], limit: int = 20) -> str:
    """Comma-separated names, shortened to ``limit`` entries with a count of the rest."""
    names = list(names)
    if len(names) <= limit:
        return ", ".join(names)
    return ", ".join(names[:limit]) + f" and {len(names) - limit} more"
