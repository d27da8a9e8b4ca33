"""The demo room: objects built from primitives, their materials, and the camera keyframes.

The layout is fixed by design (so every object is seen from several views and the proposals' defects have
fitting targets); the seed jitters object positions and orientations by a few centimetres and degrees, the
colours and the texture waves, and the camera keyframes.

World frame: metres, +z up, floor at z = 0. The room spans x in [-2.5, 2.5], y in [-2.0, 2.0], z in [0, 2.6].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from nvsmask3d.demo.primitives import Box, Cylinder, Ellipsoid, Primitive, Room, grid_counts
from nvsmask3d.demo.textures import Ceiling, Floor, Handles, Material, PerFace, Photo, Smooth, Wall, load_photo

ROOM_MIN = np.array([-2.5, -2.0, 0.0])
ROOM_MAX = np.array([2.5, 2.0, 2.6])
GAP = 0.004
"""Clearance between touching solids (objects on the floor, on each other, against walls)."""

# face indices of a Box (2 * axis + positive side)
XN, XP, YN, YP, ZN, ZP = range(6)
CYL_SIDE, CYL_BOTTOM, CYL_TOP = range(3)


@dataclass
class Part:
    """One primitive of an object with its material."""

    prim: Primitive
    material: Material
    skip: Tuple[int, ...] = ()
    """Faces left out of the mesh (hidden: resting on the floor, against a wall, covered by another part)."""
    fine: Tuple[int, ...] = ()
    """Faces tessellated at the texture spacing (photos)."""


@dataclass
class SceneObject:
    """An object instance (``name`` a Replica class) or the room structure (``name`` None)."""

    name: Optional[str]
    parts: List[Part] = field(default_factory=list)


@dataclass
class Layout:
    objects: List[SceneObject]
    keyframes: np.ndarray
    """[K, 2, 3] camera keyframes (eye, look-at target), visited in order on a closed loop."""


def _jitter_colour(rng: np.random.Generator, rgb: Sequence[float], amount: float = 0.04) -> np.ndarray:
    return np.clip(np.asarray(rgb, dtype=np.float64) + rng.uniform(-amount, amount, size=3), 0.0, 1.0)


def _place(origin: np.ndarray, yaw: float, local: Sequence[float]) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = local
    return origin + np.array([c * x - s * y, s * x + c * y, z])


def _smooth(rng, base, amp=0.12) -> Smooth:
    return Smooth(_jitter_colour(rng, base), rng, amp=amp)


def _chair(rng, pos, yaw, wood, fabric) -> SceneObject:
    seat, seat_t, seat_z = 0.44, 0.05, 0.45
    back_h, back_t = 0.45, 0.04
    leg_r = 0.018
    origin = np.array([pos[0], pos[1], 0.0])
    top = seat_z + seat_t / 2
    bottom = seat_z - seat_t / 2
    parts = [
        Part(Box(_place(origin, yaw, (0, 0, seat_z)), (seat, seat, seat_t), yaw), _smooth(rng, fabric)),
        Part(
            Box(_place(origin, yaw, (0, -seat / 2 + back_t / 2, top + GAP + back_h / 2)), (seat, back_t, back_h), yaw),
            _smooth(rng, wood),
            skip=(ZN,),
        ),
    ]
    inset = seat / 2 - leg_r - 0.01
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                Part(
                    Cylinder(_place(origin, yaw, (sx * inset, sy * inset, GAP)), leg_r, bottom - 2 * GAP, yaw),
                    _smooth(rng, wood, 0.05),
                    skip=(CYL_BOTTOM, CYL_TOP),
                )
            )
    return SceneObject("chair", parts)


def _table(rng, pos, yaw, size, height, wood) -> SceneObject:
    top_t, leg_r = 0.05, 0.03
    origin = np.array([pos[0], pos[1], 0.0])
    top = Box(_place(origin, yaw, (0, 0, height - top_t / 2)), (size[0], size[1], top_t), yaw)
    parts = [Part(top, _smooth(rng, wood))]
    ix, iy = size[0] / 2 - 0.08, size[1] / 2 - 0.08
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                Part(
                    Cylinder(_place(origin, yaw, (sx * ix, sy * iy, GAP)), leg_r, height - top_t - 2 * GAP, yaw),
                    _smooth(rng, wood, 0.05),
                    skip=(CYL_BOTTOM, CYL_TOP),
                )
            )
    return SceneObject("table", parts)


def _box_on(rng, name, centre_xy, size, z0, yaw, colour, skip=(ZN,)) -> SceneObject:
    c = (centre_xy[0], centre_xy[1], z0 + GAP + size[2] / 2)
    return SceneObject(name, [Part(Box(c, size, yaw), _smooth(rng, colour, 0.10), skip=skip)])


def _bin(rng, pos, radius, height, colour) -> SceneObject:
    body = Smooth(_jitter_colour(rng, colour), rng, amp=0.08)
    inside = Smooth(_jitter_colour(rng, np.asarray(colour) * 0.35), rng, amp=0.05)
    mat = PerFace(body, {CYL_TOP: inside})
    return SceneObject("bin", [Part(Cylinder((pos[0], pos[1], GAP), radius, height, 0.0), mat, skip=(CYL_BOTTOM,))])


def _vase(rng, pos, z0, radius, height, colour) -> SceneObject:
    rz = height * 0.38
    cz = z0 + GAP + rz
    neck_r = radius * 0.4
    neck_z = cz + rz * math.sqrt(1 - (neck_r / radius) ** 2) - 0.006
    mat = _smooth(rng, colour, 0.08)
    return SceneObject(
        "vase",
        [
            Part(Ellipsoid((pos[0], pos[1], cz), (radius, radius, rz)), mat),
            Part(Cylinder((pos[0], pos[1], neck_z), neck_r, z0 + height - neck_z, 0.0), mat, skip=(CYL_BOTTOM,)),
        ],
    )


def _lamp(rng, pos, metal, shade_colour) -> SceneObject:
    base_h, pole_top, shade_h = 0.04, 1.32, 0.3
    metal_m = _smooth(rng, metal, 0.05)
    return SceneObject(
        "lamp",
        [
            Part(Cylinder((pos[0], pos[1], GAP), 0.15, base_h, 0.0), metal_m, skip=(CYL_BOTTOM,)),
            Part(Cylinder((pos[0], pos[1], base_h + 2 * GAP), 0.018, pole_top - base_h - 3 * GAP, 0.0), metal_m,
                 skip=(CYL_BOTTOM, CYL_TOP)),
            Part(Cylinder((pos[0], pos[1], pole_top), 0.2, shade_h, 0.0), _smooth(rng, shade_colour, 0.06)),
        ],
    )


def _wall_photo(rng, name, photo, wall_face: int, along: float, z: float, size: Tuple[float, float],
                depth: float, border: float, border_colour, texture_spacing: float) -> SceneObject:
    """A thin box flat against a wall (``wall_face`` as in :class:`Room`) with a photo on its front face."""
    lo, hi = ROOM_MIN, ROOM_MAX
    w, h = size
    if wall_face == XN:
        centre, box_size, front = (lo[0] + GAP + depth / 2, along, z), (depth, w, h), XP
    elif wall_face == XP:
        centre, box_size, front = (hi[0] - GAP - depth / 2, along, z), (depth, w, h), XN
    elif wall_face == YN:
        centre, box_size, front = (along, lo[1] + GAP + depth / 2, z), (w, depth, h), YP
    else:
        centre, box_size, front = (along, hi[1] - GAP - depth / 2, z), (w, depth, h), YN
    box = Box(centre, box_size)
    face_size = box.face_size[front]
    grid = grid_counts(face_size[0], face_size[1], texture_spacing)
    border_texels = max(1, int(round(border / texture_spacing)))
    frame = _smooth(rng, border_colour, 0.04)
    mat = PerFace(frame, {front: Photo(load_photo(photo), face_size, grid, border_texels, border_colour)})
    back = {XN: XN, XP: XP, YN: YN, YP: YP}[wall_face]
    return SceneObject(name, [Part(box, mat, skip=(back,), fine=(front,))])


def build_layout(rng: np.random.Generator, texture_spacing: float) -> Layout:
    """The room and its 21 objects (12 classes), with seeded jitter; see the module docstring."""

    def j(scale=0.03):
        return rng.uniform(-scale, scale, size=2)

    def jy(deg=4.0):
        return math.radians(rng.uniform(-deg, deg))

    hgt = ROOM_MAX[2]
    room = Room((ROOM_MIN + ROOM_MAX) / 2, ROOM_MAX - ROOM_MIN)
    walls = {
        XN: Wall(_jitter_colour(rng, (0.72, 0.66, 0.55)), _jitter_colour(rng, (0.88, 0.84, 0.76)), hgt, rng),
        XP: Wall(_jitter_colour(rng, (0.55, 0.64, 0.70)), _jitter_colour(rng, (0.80, 0.85, 0.88)), hgt, rng),
        YN: Wall(_jitter_colour(rng, (0.70, 0.58, 0.56)), _jitter_colour(rng, (0.90, 0.82, 0.78)), hgt, rng),
        YP: Wall(_jitter_colour(rng, (0.60, 0.68, 0.58)), _jitter_colour(rng, (0.84, 0.88, 0.80)), hgt, rng),
        ZN: Floor(_jitter_colour(rng, (0.66, 0.50, 0.34)), rng),
        ZP: Ceiling(_jitter_colour(rng, (0.90, 0.90, 0.88), 0.02), (0.0, 0.0)),
    }
    structure = SceneObject(None, [Part(room, PerFace(walls[ZN], {f: m for f, m in walls.items() if f != ZN}))])

    wood = (0.42, 0.25, 0.15)
    objs: List[SceneObject] = [structure]

    # centre: a table and three chairs
    t_pos = np.array([0.3, 0.1]) + j()
    t_yaw = jy(3)
    objs.append(_table(rng, t_pos, t_yaw, (1.4, 0.8), 0.75, wood))
    fabric = (0.20, 0.35, 0.62)
    for dx, dy, yaw in ((-0.32, -0.72, 0.0), (0.34, -0.72, 0.0), (0.0, 0.75, math.pi)):
        p = _place(np.array([t_pos[0], t_pos[1], 0.0]), t_yaw, (dx, dy, 0.0))[:2] + j(0.02)
        objs.append(_chair(rng, p, t_yaw + yaw + jy(6), wood, fabric))

    # north wall (y = +2): tv-stand, tv, vase
    stand_size = (1.5, 0.42, 0.5)
    stand_x = 0.2 + rng.uniform(-0.03, 0.03)
    stand_c = (stand_x, ROOM_MAX[1] - GAP - stand_size[1] / 2)
    stand = _box_on(rng, "tv-stand", stand_c, stand_size, 0.0, 0.0, (0.28, 0.24, 0.22), skip=(ZN, YP))
    stand.parts[0].material = Handles(
        stand.parts[0].material, YN, spots=[(0.45, 0.36), (1.05, 0.36)], seams_u=(0.75,), radius=0.03
    )
    objs.append(stand)
    objs.append(
        _wall_photo(rng, "tv-screen", "rocket", YP, stand_x, 1.2, (1.12, 0.66), 0.05, 0.035, (0.04, 0.04, 0.05),
                    texture_spacing)
    )
    objs.append(_vase(rng, (stand_x + 0.6, stand_c[1] - 0.02), stand_size[2] + GAP, 0.085, 0.3, (0.75, 0.25, 0.18)))

    # east wall (x = +2.5): cabinet with a vase, a stack of two boxes, a picture, a bin in the corner
    cab_size = (0.45, 0.9, 1.1)
    cab_c = (ROOM_MAX[0] - GAP - cab_size[0] / 2, -1.0 + rng.uniform(-0.03, 0.03))
    cab = _box_on(rng, "cabinet", cab_c, cab_size, 0.0, 0.0, (0.80, 0.78, 0.72), skip=(ZN, XP))
    cab.parts[0].material = Handles(
        cab.parts[0].material, XN, spots=[(0.40, 0.62), (0.50, 0.62)], seams_u=(0.45,), radius=0.025
    )
    objs.append(cab)
    objs.append(_vase(rng, (cab_c[0] - 0.02, cab_c[1] - 0.18), cab_size[2] + GAP, 0.075, 0.26, (0.25, 0.45, 0.70)))
    b1 = np.array([ROOM_MAX[0] - 0.36, 0.3]) + j(0.02)
    objs.append(_box_on(rng, "box", b1, (0.5, 0.4, 0.35), 0.0, jy(5), (0.70, 0.55, 0.35)))
    objs.append(_box_on(rng, "box", b1 + j(0.03), (0.38, 0.32, 0.28), 0.35 + GAP, jy(10), (0.78, 0.64, 0.42)))
    objs.append(
        _wall_photo(rng, "picture", "astronaut", XP, 0.35 + rng.uniform(-0.05, 0.05), 1.6, (0.68, 0.68), 0.03,
                    0.04, (0.35, 0.25, 0.15), texture_spacing)
    )
    objs.append(_bin(rng, (1.9, 1.65) + j(0.02), 0.15, 0.36, (0.25, 0.55, 0.30)))

    # south wall (y = -2): sofa, two pillows, a picture above, a lamp in the corner
    sofa_x = -0.6 + rng.uniform(-0.04, 0.04)
    sofa_colour = (0.45, 0.20, 0.22)
    back_t, arm_w, seat_d, sofa_w = 0.18, 0.16, 0.66, 1.9
    y0 = ROOM_MIN[1] + GAP
    sofa = SceneObject(
        "sofa",
        [
            Part(Box((sofa_x, y0 + back_t + GAP + seat_d / 2, GAP + 0.21), (sofa_w, seat_d, 0.42)),
                 _smooth(rng, sofa_colour, 0.08), skip=(ZN, YN, XN, XP)),
            Part(Box((sofa_x, y0 + back_t / 2, GAP + 0.42), (sofa_w, back_t, 0.84)), _smooth(rng, sofa_colour, 0.08),
                 skip=(ZN, YN)),  # its ends stand above the arms
        ],
    )
    for s in (-1, 1):
        ax = sofa_x + s * (sofa_w / 2 + GAP + arm_w / 2)
        sofa.parts.append(
            Part(Box((ax, y0 + (back_t + GAP + seat_d) / 2, GAP + 0.31), (arm_w, back_t + GAP + seat_d, 0.62)),
                 _smooth(rng, np.asarray(sofa_colour) * 0.9, 0.08), skip=(ZN, YN))
        )
    objs.append(sofa)
    seat_top = GAP + 0.42
    back_front = y0 + back_t
    for dx, colour in ((-0.5, (0.92, 0.80, 0.35)), (0.45, (0.85, 0.85, 0.80))):
        ry = 0.085
        centre = (sofa_x + dx + rng.uniform(-0.04, 0.04), back_front + GAP + ry + 0.02, seat_top + GAP + 0.19)
        pillow = Ellipsoid(centre, (0.23, ry, 0.19), jy(4))
        objs.append(SceneObject("pillow", [Part(pillow, _smooth(rng, colour, 0.06))]))
    objs.append(
        _wall_photo(rng, "picture", "chelsea", YN, sofa_x + rng.uniform(-0.05, 0.05), 1.5, (0.84, 0.56), 0.03, 0.035,
                    (0.12, 0.10, 0.09), texture_spacing)
    )
    objs.append(_lamp(rng, (-2.1, -1.6) + j(0.02), (0.20, 0.20, 0.22), (0.95, 0.88, 0.70)))

    # west wall (x = -2.5): a picture, a bin, a box in the corner
    objs.append(
        _wall_photo(rng, "picture", "coffee", XN, -0.1 + rng.uniform(-0.05, 0.05), 1.45, (0.72, 0.48), 0.03, 0.03,
                    (0.85, 0.85, 0.82), texture_spacing)
    )
    objs.append(_bin(rng, (-2.2, 0.55) + j(0.02), 0.16, 0.4, (0.70, 0.70, 0.72)))
    objs.append(_box_on(rng, "box", (-2.05, 1.4) + j(0.03), (0.45, 0.45, 0.4), 0.0, math.radians(20) + jy(5),
                        (0.55, 0.42, 0.30)))

    # Eyes circle the room counter-clockwise near the walls, looking across it (the heading turns once round),
    # with four dolly moves towards what they look at.
    keyframes = np.array(
        [
            [(0.2, 1.2, 1.55), (-0.3, -1.9, 0.6)],  # north, looking south: sofa, table
            [(0.0, 0.2, 1.45), (-0.6, -2.0, 1.2)],  # closer: the picture above the sofa, pillows
            [(-1.3, 1.0, 1.5), (0.9, -1.5, 0.6)],  # north-west, looking south-east
            [(-1.8, 0.2, 1.45), (2.4, -0.5, 0.8)],  # west, looking east: cabinet, boxes, picture
            [(0.0, -0.4, 1.45), (2.3, -1.0, 0.85)],  # closer: cabinet and its vase
            [(-1.5, -0.8, 1.5), (2.2, 1.4, 0.6)],  # south-west, looking north-east: boxes, bin
            [(-0.2, -1.05, 1.5), (0.2, 2.0, 1.0)],  # south, looking north: tv
            [(0.1, 0.2, 1.4), (0.2, 2.0, 1.1)],  # closer: tv, vase
            [(1.3, -1.0, 1.5), (-1.6, 1.6, 0.6)],  # south-east, looking north-west: box, bin
            [(1.8, -0.2, 1.45), (-2.5, 0.0, 1.1)],  # east, looking west: picture, bin
            [(0.0, 0.0, 1.4), (-2.5, -0.1, 1.35)],  # closer: the picture on the west wall
            [(1.5, 0.9, 1.55), (-1.8, -1.6, 0.7)],  # north-east, looking south-west: lamp, sofa
            [(1.2, 1.2, 1.7), (-0.3, -0.6, 0.4)],  # table and chairs from above
        ],
        dtype=np.float64,
    )
    keyframes = keyframes + rng.uniform(-0.03, 0.03, size=keyframes.shape)
    return Layout(objs, keyframes)
