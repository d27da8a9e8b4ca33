"""Analytic primitives of the demo scene: exact ray intersection and tessellation of the same surfaces.

Every primitive lives in a local frame (``centre`` plus a rotation ``yaw`` about the world +z axis) and exposes
its surface as faces with a 2D parameter ``uv`` (metres along the face for flat faces and cylinder sides, angles
for ellipsoids). Ray casting returns ``(t, face, uv)`` of the first hit; tessellation returns grid points in the
same ``(face, uv)`` parameters, so a renderer and a mesh that both evaluate a texture at ``(face, uv)`` agree.

Vertices are placed at cell centres of each face's grid (never on edges), so faces of one primitive, or of two
touching primitives, never produce two vertices at the same position.
"""

from __future__ import annotations

import math
from typing import Callable, List, Tuple

import numpy as np

EPS_T = 1e-9
"""Smallest ray parameter counted as a hit (rays start at the camera centre, outside every solid)."""

Patch = Tuple[int, np.ndarray, np.ndarray]
"""One tessellated face: (face index, uv [n, 2] float64, triangles [m, 3] int64 indexing the uv rows)."""


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _grid_patch(len_u: float, len_v: float, spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Cell-centre grid on [0, len_u] x [0, len_v] with cells no larger than ``spacing``; returns uv, triangles."""
    nu = max(1, int(math.ceil(len_u / spacing - 1e-9)))
    nv = max(1, int(math.ceil(len_v / spacing - 1e-9)))
    u = (np.arange(nu) + 0.5) * (len_u / nu)
    v = (np.arange(nv) + 0.5) * (len_v / nv)
    uu, vv = np.meshgrid(u, v)  # [nv, nu], row j = v index
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    if nu < 2 or nv < 2:
        return uv, np.zeros((0, 3), dtype=np.int64)
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1))
    a = (j * nu + i).ravel()
    b, c, d = a + 1, a + nu + 1, a + nu
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], axis=0)
    return uv, tris.astype(np.int64)


def grid_counts(len_u: float, len_v: float, spacing: float) -> Tuple[int, int]:
    """Number of grid cells (nu, nv) that :func:`_grid_patch` uses for a face of this size."""
    return (
        max(1, int(math.ceil(len_u / spacing - 1e-9))),
        max(1, int(math.ceil(len_v / spacing - 1e-9))),
    )


def _ring_strip(a: np.ndarray, a_ang: np.ndarray, b: np.ndarray, b_ang: np.ndarray) -> np.ndarray:
    """Triangles joining two closed rings of vertex ids (angles increasing from ~0 to ~2*pi)."""
    na, nb = len(a), len(b)
    a_next = np.append(a_ang[1:], a_ang[0] + 2 * math.pi)
    b_next = np.append(b_ang[1:], b_ang[0] + 2 * math.pi)
    tris = []
    i = j = 0
    while i < na or j < nb:
        if j >= nb or (i < na and a_next[i] <= b_next[j]):
            tris.append((a[i % na], b[j % nb], a[(i + 1) % na]))
            i += 1
        else:
            tris.append((a[i % na], b[j % nb], b[(j + 1) % nb]))
            j += 1
    return np.asarray(tris, dtype=np.int64)


def _fan(ring: np.ndarray) -> np.ndarray:
    if len(ring) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    return np.stack([np.full(len(ring) - 2, ring[0]), ring[1:-1], ring[2:]], axis=1).astype(np.int64)


def _rings(radii: List[float], spacing: float) -> Tuple[List[np.ndarray], List[np.ndarray]]:
    """Angles of points on concentric rings, about ``spacing`` apart along each ring (at least 3 per ring)."""
    angles = []
    for r in radii:
        m = max(3, int(math.ceil(2 * math.pi * r / spacing - 1e-9)))
        angles.append((np.arange(m) + 0.5) * (2 * math.pi / m))
    return angles, [np.full(len(a), r) for a, r in zip(angles, radii)]


class Primitive:
    """Base class: a solid in a local frame (centre, yaw about +z). Subclasses define the surface."""

    num_faces: int = 1

    def __init__(self, centre, yaw: float = 0.0):
        self.centre = np.asarray(centre, dtype=np.float64).reshape(3)
        self.yaw = float(yaw)
        self.rot = _rot_z(self.yaw)  # local -> world

    # --- frames -------------------------------------------------------------------------------------------
    def to_local(self, origins: np.ndarray, dirs: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """World rays [N, 3] to local rays (directions are not normalised; t is shared)."""
        return (origins - self.centre) @ self.rot, dirs @ self.rot

    def to_world(self, points: np.ndarray, normals: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        return points @ self.rot.T + self.centre, normals @ self.rot.T

    # --- surface ------------------------------------------------------------------------------------------
    def intersect(self, origins: np.ndarray, dirs: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit of world rays: t [N] (inf on a miss), face [N] int64, uv [N, 2]."""
        o, d = self.to_local(origins, dirs)
        return self._intersect_local(o, d)

    def surface(self, face: np.ndarray, uv: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """World points [N, 3] and unit normals [N, 3] (pointing to the visible side) at (face, uv)."""
        p, n = self._surface_local(np.asarray(face), np.asarray(uv, dtype=np.float64))
        return self.to_world(p, n)

    def corners(self) -> np.ndarray:
        """World corners [8, 3] of a box containing the primitive (used to cull rays)."""
        lo, hi = self._local_bounds()
        c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return c @ self.rot.T + self.centre

    def tessellate(self, spacing: Callable[[int], float], skip: Tuple[int, ...] = ()) -> List[Patch]:
        """Tessellate every face not in ``skip``; ``spacing(face)`` is the target vertex spacing of that face."""
        patches = []
        for f in range(self.num_faces):
            if f in skip:
                continue
            uv, tris = self._tessellate_face(f, spacing(f))
            tris = self._orient(f, uv, tris)
            patches.append((f, uv, tris))
        return patches

    def _orient(self, face: int, uv: np.ndarray, tris: np.ndarray) -> np.ndarray:
        """Flip triangles whose winding disagrees with the surface normal (outward faces, CCW)."""
        if len(tris) == 0:
            return tris
        p, n = self._surface_local(np.full(len(uv), face), uv)
        a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
        flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), n[tris].mean(axis=1)) < 0
        tris = tris.copy()
        tris[flip] = tris[flip][:, [0, 2, 1]]
        return tris

    # subclasses
    def _intersect_local(self, o, d):
        raise NotImplementedError

    def _surface_local(self, face, uv):
        raise NotImplementedError

    def _local_bounds(self):
        raise NotImplementedError

    def _tessellate_face(self, face: int, spacing: float):
        raise NotImplementedError


# Box faces: f = 2 * axis + (1 if on the + side). For side faces u runs along z x n (to the right for a viewer
# facing the face), v along +z; for the top u = +x, v = +y, for the bottom u = +x, v = -y.
def _face_frames(normals: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    us, vs = [], []
    z = np.array([0.0, 0.0, 1.0])
    for n in normals:
        if abs(n[2]) > 0.5:
            us.append(np.array([1.0, 0.0, 0.0]))
            vs.append(np.array([0.0, math.copysign(1.0, n[2]), 0.0]))
        else:
            us.append(np.cross(z, n))
            vs.append(z)
    return np.round(np.array(us)), np.array(vs)


_SIDE = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])  # which side of the box each face lies on
_AXIS = np.array([0, 0, 1, 1, 2, 2])
_OUT_NORMALS = np.eye(3)[_AXIS] * _SIDE[:, None]


class Box(Primitive):
    """Oriented box seen from outside. ``size`` is the full extent (x, y, z) in the local frame."""

    num_faces = 6
    inward = False

    def __init__(self, centre, size, yaw: float = 0.0):
        super().__init__(centre, yaw)
        self.half = np.asarray(size, dtype=np.float64).reshape(3) / 2
        self.normals = -_OUT_NORMALS if self.inward else _OUT_NORMALS
        self.u_axes, self.v_axes = _face_frames(self.normals)
        # half extent along the u and v axes of every face, and the face sizes
        self.hu = np.abs(self.u_axes) @ self.half
        self.hv = np.abs(self.v_axes) @ self.half
        self.face_size = np.stack([2 * self.hu, 2 * self.hv], axis=1)  # [6, 2]

    def _slabs(self, o, d):
        d_safe = np.where(np.abs(d) < 1e-15, 1e-15, d)
        t1 = (-self.half - o) / d_safe
        t2 = (self.half - o) / d_safe
        return np.minimum(t1, t2), np.maximum(t1, t2)

    def _intersect_local(self, o, d):
        tmin, tmax = self._slabs(o, d)
        t_near, axis = tmin.max(axis=1), tmin.argmax(axis=1)
        t_far = tmax.min(axis=1)
        hit = (t_near <= t_far) & (t_near > EPS_T)
        d_ax = np.take_along_axis(d, axis[:, None], 1)[:, 0]
        face = 2 * axis + (d_ax < 0)
        return self._finish(o, d, t_near, face, hit)

    def _finish(self, o, d, t, face, hit):
        p = o + t[:, None] * d
        u = np.einsum("ij,ij->i", p, self.u_axes[face]) + self.hu[face]
        v = np.einsum("ij,ij->i", p, self.v_axes[face]) + self.hv[face]
        uv = np.clip(np.stack([u, v], 1), 0.0, self.face_size[face])
        return np.where(hit, t, np.inf), face.astype(np.int64), uv

    def _surface_local(self, face, uv):
        face = face.astype(np.int64)
        p = (
            (_SIDE[face] * self.half[_AXIS[face]])[:, None] * np.eye(3)[_AXIS[face]]
            + (uv[:, 0] - self.hu[face])[:, None] * self.u_axes[face]
            + (uv[:, 1] - self.hv[face])[:, None] * self.v_axes[face]
        )
        return p, self.normals[face].astype(np.float64)

    def _local_bounds(self):
        return -self.half, self.half

    def _tessellate_face(self, face, spacing):
        return _grid_patch(self.face_size[face, 0], self.face_size[face, 1], spacing)


class Room(Box):
    """An axis-aligned box seen from inside (floor, walls, ceiling); normals point into the room.

    Faces: 0 wall at -x, 1 wall at +x, 2 wall at -y, 3 wall at +y, 4 floor, 5 ceiling.
    """

    inward = True

    def _intersect_local(self, o, d):
        tmin, tmax = self._slabs(o, d)
        t_far, axis = tmax.min(axis=1), tmax.argmin(axis=1)
        hit = t_far > EPS_T
        d_ax = np.take_along_axis(d, axis[:, None], 1)[:, 0]
        face = 2 * axis + (d_ax > 0)
        return self._finish(o, d, t_far, face, hit)


class Cylinder(Primitive):
    """Closed vertical cylinder; ``centre`` is the centre of its bottom disc. Faces: 0 side, 1 bottom, 2 top.

    Side uv = (arc length from local +x, height); cap uv = local (x, y) relative to the axis.
    """

    num_faces = 3

    def __init__(self, centre, radius: float, height: float, yaw: float = 0.0):
        super().__init__(centre, yaw)
        self.radius = float(radius)
        self.height = float(height)

    def _intersect_local(self, o, d):
        r, h = self.radius, self.height
        n = len(o)
        best_t = np.full(n, np.inf)
        best_f = np.zeros(n, dtype=np.int64)
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
        c = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
        disc = b * b - 4 * a * c
        ok = (disc >= 0) & (a > 1e-18)
        with np.errstate(invalid="ignore", divide="ignore"):
            ts = (-b - np.sqrt(np.where(ok, disc, 0.0))) / np.where(ok, 2 * a, 1.0)
        z = o[:, 2] + ts * d[:, 2]
        ok &= (ts > EPS_T) & (z >= 0) & (z <= h)
        best_t = np.where(ok, ts, best_t)
        dz = np.where(np.abs(d[:, 2]) < 1e-15, 1e-15, d[:, 2])
        for f, zc in ((1, 0.0), (2, h)):
            tc = (zc - o[:, 2]) / dz
            x = o[:, 0] + tc * d[:, 0]
            y = o[:, 1] + tc * d[:, 1]
            okc = (tc > EPS_T) & (x * x + y * y <= r * r) & (tc < best_t)
            best_t = np.where(okc, tc, best_t)
            best_f = np.where(okc, f, best_f)
        t = np.where(np.isfinite(best_t), best_t, 0.0)
        p = o + t[:, None] * d
        ang = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * math.pi)
        side_uv = np.stack([ang * r, np.clip(p[:, 2], 0.0, h)], 1)
        uv = np.where((best_f == 0)[:, None], side_uv, p[:, :2])
        return best_t, best_f, uv

    def _surface_local(self, face, uv):
        r, h = self.radius, self.height
        face = face.astype(np.int64)
        ang = uv[:, 0] / r
        side_p = np.stack([r * np.cos(ang), r * np.sin(ang), uv[:, 1]], 1)
        side_n = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1)
        cap_z = np.where(face == 2, h, 0.0)
        cap_p = np.stack([uv[:, 0], uv[:, 1], cap_z], 1)
        cap_n = np.stack([np.zeros_like(ang), np.zeros_like(ang), np.where(face == 2, 1.0, -1.0)], 1)
        is_side = (face == 0)[:, None]
        return np.where(is_side, side_p, cap_p), np.where(is_side, side_n, cap_n)

    def _local_bounds(self):
        r = self.radius
        return np.array([-r, -r, 0.0]), np.array([r, r, self.height])

    def _tessellate_face(self, face, spacing):
        r, h = self.radius, self.height
        if face == 0:
            n_ang, n_z = grid_counts(2 * math.pi * r, h, spacing)
            n_ang = max(n_ang, 6)
            ang = (np.arange(n_ang) + 0.5) * (2 * math.pi / n_ang)
            z = (np.arange(n_z) + 0.5) * (h / n_z)
            aa, zz = np.meshgrid(ang, z)
            uv = np.stack([aa.ravel() * r, zz.ravel()], 1)
            if n_z < 2:
                return uv, np.zeros((0, 3), dtype=np.int64)
            i, j = np.meshgrid(np.arange(n_ang), np.arange(n_z - 1))
            a = (j * n_ang + i).ravel()
            b = (j * n_ang + (i + 1) % n_ang).ravel()
            tris = np.concatenate([np.stack([a, b, b + n_ang], 1), np.stack([a, b + n_ang, a + n_ang], 1)])
            return uv, tris.astype(np.int64)
        n_r = max(1, int(math.ceil(r / spacing - 1e-9)))
        radii = [(k + 0.5) * r / n_r for k in range(n_r)]
        angles, rads = _rings(radii, spacing)
        uv = np.concatenate([np.stack([rr * np.cos(a), rr * np.sin(a)], 1) for a, rr in zip(angles, rads)])
        return uv, _disc_triangles(angles)


def _disc_triangles(angles: List[np.ndarray]) -> np.ndarray:
    ids, start = [], 0
    for a in angles:
        ids.append(np.arange(start, start + len(a)))
        start += len(a)
    tris = [_fan(ids[0])]
    for k in range(len(ids) - 1):
        tris.append(_ring_strip(ids[k], angles[k], ids[k + 1], angles[k + 1]))
    return np.concatenate(tris).astype(np.int64)


class Ellipsoid(Primitive):
    """Ellipsoid with semi-axes ``radii`` along the local axes; uv = (longitude, latitude) in radians."""

    num_faces = 1

    def __init__(self, centre, radii, yaw: float = 0.0):
        super().__init__(centre, yaw)
        self.radii = np.asarray(radii, dtype=np.float64).reshape(3)

    def _intersect_local(self, o, d):
        os_, ds = o / self.radii, d / self.radii
        a = np.einsum("ij,ij->i", ds, ds)
        b = 2 * np.einsum("ij,ij->i", os_, ds)
        c = np.einsum("ij,ij->i", os_, os_) - 1.0
        disc = b * b - 4 * a * c
        ok = disc >= 0
        t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / (2 * a)
        ok &= t > EPS_T
        q = os_ + np.where(ok, t, 0.0)[:, None] * ds
        lon = np.mod(np.arctan2(q[:, 1], q[:, 0]), 2 * math.pi)
        lat = np.arcsin(np.clip(q[:, 2], -1.0, 1.0))
        return np.where(ok, t, np.inf), np.zeros(len(o), dtype=np.int64), np.stack([lon, lat], 1)

    def _surface_local(self, face, uv):
        lon, lat = uv[:, 0], uv[:, 1]
        q = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], 1)
        n = q / self.radii
        return q * self.radii, n / np.linalg.norm(n, axis=1, keepdims=True)

    def _local_bounds(self):
        return -self.radii, self.radii

    def _tessellate_face(self, face, spacing):
        a, b, c = self.radii
        horiz = math.sqrt((a * a + b * b) / 2)
        meridian = math.pi * math.sqrt((horiz * horiz + c * c) / 2)
        n_lat = max(2, int(math.ceil(meridian / spacing - 1e-9)))
        lats = -math.pi / 2 + (np.arange(n_lat) + 0.5) * (math.pi / n_lat)
        angles, _ = _rings([horiz * math.cos(x) for x in lats], spacing)
        uv = np.concatenate([np.stack([a_, np.full(len(a_), lat)], 1) for a_, lat in zip(angles, lats)])
        ids, start = [], 0
        for a_ in angles:
            ids.append(np.arange(start, start + len(a_)))
            start += len(a_)
        tris = [_fan(ids[0]), _fan(ids[-1])]
        for k in range(n_lat - 1):
            tris.append(_ring_strip(ids[k], angles[k], ids[k + 1], angles[k + 1]))
        return uv, np.concatenate(tris).astype(np.int64)
