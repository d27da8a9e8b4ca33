"""Images read one way (nvsmask3d/data/images.py): EXIF-turned frames, images over Pillow's pixel limit and colour
modes nerfstudio cannot train on are one line naming the file, before any work and with the user's files as they
were; the pixels are the stored ones everywhere; the real Replica frames read as before, bit for bit."""

from __future__ import annotations

import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from helpers.refused_inputs import ns_train, one_error_line, tree_digest
from PIL import Image

from nvsmask3d.console import UserInputError

# SHARED_DATA of tests/conftest.py (the name "conftest" here is this folder's own conftest.py)
ROOM0 = Path(__file__).resolve().parents[3] / "shared" / "data" / "replica-room0"
needs_room0 = pytest.mark.skipif(not ROOM0.is_dir(), reason=f"real Replica frames not found at {ROOM0}")


def _demo_copy(tiny_demo_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "root"
    shutil.copytree(tiny_demo_root, root)
    return root


def _refusal(root: Path, tmp_path: Path) -> str:
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    with pytest.raises(UserInputError) as err:
        ReplicaDataParserConfig(data=root, sequence="demo", cache_dir=tmp_path / "points").setup().parsed()
    return str(err.value)


def _turn_tag(path: Path, orientation: int) -> None:
    """Re-save a JPEG with an EXIF orientation tag, its pixels as they were stored."""
    with Image.open(path) as img:
        exif = Image.Exif()
        exif[0x0112] = orientation
        img.save(path, quality=95, exif=exif)


def _png_of_zeros(path: Path, width: int, height: int, bit_depth: int = 8) -> None:
    """A valid grey PNG of ``width`` x ``height`` zeros, written without holding its pixels (zlib stream by row)."""
    row = b"\x00" * (1 + width * bit_depth // 8)  # filter byte + the row
    z = zlib.compressobj(1)
    data = b"".join(z.compress(row) for _ in range(height)) + z.flush()

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", data) + chunk(b"IEND", b""))


TURNED = ("EXIF orientation {n} ({what}): viewers show the image turned, nerfstudio and COLMAP read it as stored, and "
          "nothing tells which one the poses describe; remove the tag if the poses were computed on the stored pixels "
          "(as COLMAP does: exiftool -Orientation= -overwrite_original <images>), else save the pixels turned and "
          "compute the poses again")


def test_an_exif_turned_capture_frame_stops_ns_train_in_one_line(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.testing.capture import write_capture_from_demo

    capture = write_capture_from_demo(tiny_demo_root, "demo", tmp_path / "capture", depth=True, ply=False)
    frame = capture / "images" / "frame_00004.jpg"
    _turn_tag(frame, 6)
    before = tree_digest(capture)
    out = tmp_path / "out"
    proc = ns_train(out, ["nvsmask3d-capture", "--data", capture])
    assert one_error_line(proc) == f"error: {frame}: " + TURNED.format(n=6, what="rotated 90° clockwise")
    assert tree_digest(capture) == before
    assert list(out.rglob("*.ckpt")) == [] and list(out.rglob("*.ply")) == []  # nothing fused, nothing trained


@pytest.mark.parametrize("orientation, what", [(3, "rotated 180°"), (8, "rotated 90° counter-clockwise"),
                                               (2, "mirrored")])
def test_an_exif_turned_replica_frame_is_one_line(tiny_demo_root: Path, tmp_path: Path, orientation: int,
                                                  what: str) -> None:
    root = _demo_copy(tiny_demo_root, tmp_path)
    frame = root / "demo" / "color" / "7.jpg"
    _turn_tag(frame, orientation)
    before = tree_digest(root)
    assert _refusal(root, tmp_path) == f"{frame}: " + TURNED.format(n=orientation, what=what)
    assert tree_digest(root) == before and not (tmp_path / "points").exists()


def test_pixels_are_the_stored_ones_whatever_the_exif_tag(tmp_path: Path) -> None:
    from nvsmask3d.data.images import image_size, read_rgb

    path = tmp_path / "tall.jpg"
    pixels = np.zeros((30, 40, 3), np.uint8)
    pixels[:, :20] = 255  # the left half white, as stored
    Image.fromarray(pixels).save(path, quality=100)
    plain = read_rgb(path)
    assert image_size(path) == (40, 30)
    _turn_tag(path, 6)
    turned = read_rgb(path)
    assert turned.shape == (30, 40, 3)  # not the 40 x 30 a viewer shows: the grid nerfstudio trains on
    assert np.array_equal(turned, plain)
    with pytest.raises(UserInputError, match="EXIF orientation 6"):
        image_size(path)


def test_a_20000_by_20000_frame_stops_ns_train_in_one_line_not_a_traceback(tiny_demo_root: Path,
                                                                          tmp_path: Path) -> None:
    root = _demo_copy(tiny_demo_root, tmp_path)
    (root / "demo" / "color" / "5.jpg").unlink()
    huge = root / "demo" / "color" / "5.png"
    _png_of_zeros(huge, 20000, 20000)
    before = tree_digest(root)
    out = tmp_path / "out"
    proc = ns_train(out, [], ["--data", root / "demo"])
    assert one_error_line(proc) == (
        f"error: {huge}: image of 400,000,000 pixels, over the 89,478,485 the image reader opens (Pillow's "
        "decompression-bomb limit); downscale it")
    assert "DecompressionBomb" not in proc.stdout + proc.stderr
    assert tree_digest(root) == before
    assert list(out.rglob("*.ckpt")) == []


@pytest.mark.parametrize("folder, size, bits, what, pixels", [
    ("color", (10000, 9000), 8, "image", "90,000,000"),  # Pillow only warns below twice its limit
    ("depth", (20000, 20000), 16, "depth map", "400,000,000"),
])
def test_an_image_over_the_pixel_limit_is_one_line(tiny_demo_root: Path, tmp_path: Path, folder: str, size, bits: int,
                                                   what: str, pixels: str) -> None:
    root = _demo_copy(tiny_demo_root, tmp_path)
    for old in (root / "demo" / folder).glob("3.*"):
        old.unlink()
    huge = root / "demo" / folder / "3.png"
    _png_of_zeros(huge, *size, bit_depth=bits)
    before = tree_digest(root)
    assert _refusal(root, tmp_path) == (
        f"{huge}: {what} of {pixels} pixels, over the 89,478,485 the image reader opens (Pillow's "
        "decompression-bomb limit); downscale it")
    assert tree_digest(root) == before


@pytest.mark.parametrize("mode", ["P", "LA", "CMYK", "I;16"])
def test_a_colour_image_nerfstudio_cannot_train_on_is_one_line(tiny_demo_root: Path, tmp_path: Path,
                                                               mode: str) -> None:
    root = _demo_copy(tiny_demo_root, tmp_path)
    jpg = root / "demo" / "color" / "2.jpg"
    with Image.open(jpg) as img:
        converted = img.convert("I").convert(mode) if mode == "I;16" else img.convert(mode)
    jpg.unlink()
    frame = jpg if mode == "CMYK" else jpg.with_suffix(".png")  # JPEG holds CMYK too; the others as PNG
    converted.save(frame)
    before = tree_digest(root)
    assert _refusal(root, tmp_path) == (
        f"{frame}: colour image of Pillow mode {mode}, not 8-bit RGB, RGBA or grey; save it as an 8-bit RGB JPEG or "
        "PNG")
    assert tree_digest(root) == before


@needs_room0
def test_the_real_replica_frames_read_as_before_sizes_pixels_and_fused_points(monkeypatch) -> None:
    import cv2

    from nvsmask3d.data import rgbd_fusion
    from nvsmask3d.data.images import check_complete, image_size, read_rgb
    from nvsmask3d.data.io import read_cam_params_json, read_trajectory_txt
    from nvsmask3d.data.rgbd_fusion import RGBDFrame, fuse_rgbd

    frames = sorted((ROOM0 / "results").glob("frame*.jpg"))
    assert len(frames) == 20
    for path in frames:
        assert image_size(path) == (1200, 680)
        check_complete(path)
        # the reader before this one: OpenCV's decoder (which would apply an EXIF turn; these frames have none)
        assert np.array_equal(read_rgb(path), cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1])
    cam = read_cam_params_json(ROOM0 / "cam_params.json")
    K = np.array([[cam["fx"], 0, cam["cx"] + 0.5], [0, cam["fy"], cam["cy"] + 0.5], [0, 0, 1]])
    poses = read_trajectory_txt(ROOM0 / "traj.txt")
    rgbd = [RGBDFrame(p, ROOM0 / "results" / p.name.replace("frame", "depth").replace(".jpg", ".png"), K, poses[i])
            for i, p in enumerate(frames[::4])]
    xyz, rgb = fuse_rgbd(rgbd, cam["scale"], voxel_size=0.02, pixel_stride=4, show_progress=False)
    monkeypatch.setattr(rgbd_fusion, "read_rgb", lambda p: np.ascontiguousarray(
        cv2.imread(str(p), cv2.IMREAD_COLOR)[..., ::-1]))
    xyz_before, rgb_before = fuse_rgbd(rgbd, cam["scale"], voxel_size=0.02, pixel_stride=4, show_progress=False)
    assert len(xyz) > 10000
    assert xyz.tobytes() == xyz_before.tobytes() and rgb.tobytes() == rgb_before.tobytes()
