"""Texture functions of the demo scene: colour as a function of a surface point, shared by renderer and mesh.

A material is called as ``material(face, uv, points, normals) -> rgb [N, 3]`` (floats in [0, 1]) with the face
index and face parameter of :mod:`nvsmask3d.demo.primitives`, world points [N, 3] and unit normals [N, 3].
Baked, view-independent shading (:func:`shade`) is applied on top for materials with ``lit = True``, so the
scene is Lambertian: a photometric fit of the frames can reproduce it exactly.
"""

from __future__ import annotations

import math
from typing import Dict, Sequence

import numpy as np

LIGHT = np.array([0.35, -0.45, 0.82]) / np.linalg.norm([0.35, -0.45, 0.82])
"""Direction towards the (baked) key light."""


def shade(normals: np.ndarray) -> np.ndarray:
    """Half-Lambert brightness [N, 1] of a fixed key light plus ambient; view-independent."""
    ndl = normals @ LIGHT
    return (0.62 + 0.38 * (0.5 + 0.5 * ndl))[:, None]


class Material:
    lit = True

    def __call__(self, face, uv, points, normals) -> np.ndarray:
        raise NotImplementedError


class Smooth(Material):
    """A base colour modulated by a few seeded low-frequency waves in world space (wavelengths >= ~0.25 m)."""

    def __init__(self, base: Sequence[float], rng: np.random.Generator, amp: float = 0.12, waves: int = 3,
                 min_wavelength: float = 0.25, max_wavelength: float = 1.2, tint: float = 0.03):
        self.base = np.asarray(base, dtype=np.float64)
        dirs = rng.normal(size=(waves, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        lam = rng.uniform(min_wavelength, max_wavelength, size=waves)
        self.k = dirs * (2 * math.pi / lam)[:, None]  # [W, 3]
        self.phase = rng.uniform(0, 2 * math.pi, size=waves)
        self.weights = rng.uniform(0.5, 1.0, size=waves) * (amp / waves)
        self.tint = rng.uniform(-tint, tint, size=(waves, 3))  # per-wave colour shift: soft hue variation

    def __call__(self, face, uv, points, normals):
        w = np.sin(points @ self.k.T + self.phase)  # [N, W]
        rgb = self.base * (1.0 + (w * self.weights).sum(1, keepdims=True) + w @ self.tint)
        return np.clip(rgb, 0.0, 1.0)


class Wall(Material):
    """Painted wall: vertical gradient (lighter towards the ceiling), horizontal hue drift and soft blotches."""

    def __init__(self, bottom: Sequence[float], top: Sequence[float], height: float, rng: np.random.Generator):
        self.bottom = np.asarray(bottom, dtype=np.float64)
        self.top = np.asarray(top, dtype=np.float64)
        self.height = float(height)
        self.blotches = Smooth((1.0, 1.0, 1.0), rng, amp=0.10, waves=4, min_wavelength=0.5, max_wavelength=1.6)
        self.drift = rng.uniform(0.5, 1.0, size=3) * 0.05
        self.drift_k = rng.uniform(0.6, 1.2) * 2 * math.pi / 3.0

    def __call__(self, face, uv, points, normals):
        s = np.clip(points[:, 2:3] / self.height, 0.0, 1.0)
        s = s * s * (3 - 2 * s)
        rgb = self.bottom * (1 - s) + self.top * s
        horiz = points[:, 0:1] + points[:, 1:2]
        rgb = rgb + self.drift * np.sin(self.drift_k * horiz)
        return np.clip(rgb * self.blotches(face, uv, points, normals), 0.0, 1.0)


class Floor(Material):
    """Wood-like floor: soft bands along x (boards), slow grain along the boards, a large-scale tone change."""

    def __init__(self, base: Sequence[float], rng: np.random.Generator, board: float = 0.45):
        self.base = np.asarray(base, dtype=np.float64)
        self.board = board
        self.phase = rng.uniform(0, 2 * math.pi, size=3)
        self.large = Smooth((1.0, 1.0, 1.0), rng, amp=0.08, waves=3, min_wavelength=1.5, max_wavelength=3.0)

    def __call__(self, face, uv, points, normals):
        x, y = points[:, 0:1], points[:, 1:2]
        bands = np.sin(2 * math.pi * y / self.board + 0.9 * np.sin(2 * math.pi * x / 2.3 + self.phase[0]))
        grain = np.sin(2 * math.pi * x / 0.7 + 1.7 * np.sin(2 * math.pi * y / 0.9 + self.phase[1]) + self.phase[2])
        rgb = self.base * (1.0 + 0.10 * bands + 0.05 * grain)
        rgb = rgb * self.large(face, uv, points, normals)
        return np.clip(rgb, 0.0, 1.0)


class Ceiling(Material):
    """Near-white ceiling, brighter around a central light."""

    def __init__(self, base: Sequence[float], centre: Sequence[float], radius: float = 1.6):
        self.base = np.asarray(base, dtype=np.float64)
        self.centre = np.asarray(centre, dtype=np.float64)[:2]
        self.radius = radius

    def __call__(self, face, uv, points, normals):
        r2 = ((points[:, :2] - self.centre) ** 2).sum(1, keepdims=True) / self.radius**2
        return np.clip(self.base * (0.78 + 0.30 * np.exp(-r2)), 0.0, 1.0)


class Handles(Material):
    """A base material with soft dark discs (cabinet handles, knobs) and soft vertical seams on one face."""

    def __init__(self, base: Material, face: int, spots: Sequence[Sequence[float]], seams_u: Sequence[float] = (),
                 radius: float = 0.035, seam_width: float = 0.02, darkness: float = 0.55):
        self.base = base
        self.face = face
        self.spots = np.asarray(spots, dtype=np.float64).reshape(-1, 2)
        self.seams = np.asarray(seams_u, dtype=np.float64)
        self.radius = radius
        self.seam_width = seam_width
        self.darkness = darkness

    def __call__(self, face, uv, points, normals):
        rgb = self.base(face, uv, points, normals)
        on = face == self.face
        dark = np.zeros(len(uv))
        if len(self.spots):
            d2 = ((uv[:, None, :] - self.spots[None]) ** 2).sum(-1) / self.radius**2
            dark = np.maximum(dark, np.exp(-d2).max(1))
        for s in self.seams:
            dark = np.maximum(dark, 0.6 * np.exp(-((uv[:, 0] - s) / self.seam_width) ** 2))
        factor = 1.0 - self.darkness * np.where(on, dark, 0.0)
        return rgb * factor[:, None]


class PerFace(Material):
    """Different materials per face index (faces not listed use ``default``); each is shaded as it asks."""

    lit = False  # the parts shade themselves

    def __init__(self, default: Material, faces: Dict[int, Material]):
        self.default = default
        self.faces = faces

    def __call__(self, face, uv, points, normals):
        rgb = np.zeros((len(face), 3))
        rest = np.ones(len(face), dtype=bool)
        for f, m in self.faces.items():
            sel = face == f
            rest &= ~sel
            if sel.any():
                rgb[sel] = colour_at(m, face[sel], uv[sel], points[sel], normals[sel])
        if rest.any():
            rgb[rest] = colour_at(self.default, face[rest], uv[rest], points[rest], normals[rest])
        return rgb


class Photo(Material):
    """A photograph on one face: texels at the face's tessellation grid, sampled bilinearly.

    The image is resized (area filter) to exactly the vertex grid of the face, so a vertex (a cell centre) gets
    exactly one texel and a ray hit between vertices gets the bilinear blend of its neighbours.
    ``border`` texels around the photo take ``border_colour`` (a frame or a bezel).
    """

    lit = False

    def __init__(self, image: np.ndarray, face_size: Sequence[float], grid: Sequence[int], border: int,
                 border_colour: Sequence[float], gain: float = 1.0):
        import cv2

        nu, nv = int(grid[0]), int(grid[1])
        self.size = np.asarray(face_size, dtype=np.float64)
        self.nu, self.nv = nu, nv
        inner_w, inner_h = nu - 2 * border, nv - 2 * border
        if inner_w < 4 or inner_h < 4:
            raise ValueError("photo face too small for its grid")
        img = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
        img = _centre_crop(img[..., :3], inner_w / inner_h)
        img = cv2.resize(np.ascontiguousarray(img), (inner_w, inner_h), interpolation=cv2.INTER_AREA)
        tex = np.empty((nv, nu, 3), dtype=np.float64)
        tex[:] = np.asarray(border_colour, dtype=np.float64)
        tex[border : nv - border, border : nu - border] = np.clip(img.astype(np.float64) / 255.0 * gain, 0, 1)
        self.tex = tex[::-1].copy()  # row 0 = v at the bottom (v grows upwards)

    def __call__(self, face, uv, points, normals):
        x = np.clip(uv[:, 0] / self.size[0] * self.nu - 0.5, 0.0, self.nu - 1.0)
        y = np.clip(uv[:, 1] / self.size[1] * self.nv - 0.5, 0.0, self.nv - 1.0)
        x0 = np.minimum(np.floor(x).astype(np.int64), self.nu - 2)
        y0 = np.minimum(np.floor(y).astype(np.int64), self.nv - 2)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        t = self.tex
        top = t[y0, x0] * (1 - fx) + t[y0, x0 + 1] * fx
        bot = t[y0 + 1, x0] * (1 - fx) + t[y0 + 1, x0 + 1] * fx
        return top * (1 - fy) + bot * fy


def _centre_crop(img: np.ndarray, aspect: float) -> np.ndarray:
    h, w = img.shape[:2]
    if w / h > aspect:
        nw = max(1, int(round(h * aspect)))
        x0 = (w - nw) // 2
        return img[:, x0 : x0 + nw]
    nh = max(1, int(round(w / aspect)))
    y0 = (h - nh) // 2
    return img[y0 : y0 + nh]


def load_photo(name: str) -> np.ndarray:
    """An RGB uint8 photo shipped inside the scikit-image wheel (no download)."""
    import skimage.data

    img = getattr(skimage.data, name)()
    return np.asarray(img, dtype=np.uint8)


def colour_at(material: Material, face: np.ndarray, uv: np.ndarray, points: np.ndarray,
              normals: np.ndarray) -> np.ndarray:
    """Final colour [N, 3] in [0, 1]: the material, times the baked shading when the material is lit."""
    rgb = material(face, uv, points, normals)
    if material.lit:
        rgb = rgb * shade(normals)
    return np.clip(rgb, 0.0, 1.0)
