"""Class-agnostic 3D instance proposals from geometry alone, for scenes that come without any (own captures).

A fallback, not a learned segmenter: the dominant planes (floor, walls, ceiling, large table tops) are found by
RANSAC and removed, and what is left is split into Euclidean clusters (points closer than a radius are joined;
the connected components of that graph with at least ``min_cluster_points`` points are the proposals). Objects that
touch each other become one proposal, an object standing on a removed plane loses the points within the plane's
inlier distance, and a plane smaller than ``min_plane_fraction`` of the scene stays as a proposal of its own.

Distances default to multiples of the cloud's median nearest-neighbour spacing, so the same settings work in
metres (depth-fused or LiDAR captures) and in COLMAP's arbitrary units. Plain numpy / scipy: no torch, no
nerfstudio. Deterministic: the RANSAC samples come from a seeded generator and the proposals are ordered by size
(largest first), ties by their first point.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from nvsmask3d.console import UserInputError
from nvsmask3d.data.io import atomic_write_bytes

_SPACING_SAMPLE = 20000  # points whose nearest neighbour sets the spacing (enough for a stable median)
_SCORE_SAMPLE = 50000  # points a RANSAC candidate is scored on (the winner is refitted on every point)
_CANDIDATE_CHUNK = 64  # candidate planes scored at once ([sample, chunk] distances in memory)


@dataclass(frozen=True)
class GeometricProposalConfig:
    """Settings of :func:`geometric_proposals`; distances left at None are multiples of the point spacing."""

    max_planes: int = 8
    """At most this many dominant planes are removed."""
    min_plane_fraction: float = 0.08
    """A plane is removed only when it holds at least this fraction of the scene's points (smaller ones, such as
    the faces of a cabinet, stay: removing them cuts objects apart)."""
    plane_distance: Optional[float] = None
    """RANSAC inlier distance to a plane, in scene units. None: the median nearest-neighbour spacing."""
    ransac_iterations: int = 300
    """Candidate planes (random point triples) tried per plane."""
    cluster_radius: Optional[float] = None
    """Points closer than this join one cluster, in scene units. None: 1.5 x the median nearest-neighbour spacing."""
    min_cluster_points: int = 100
    """Clusters with fewer points are dropped (noise, fragments)."""
    max_cluster_fraction: float = 0.5
    """Clusters with more than this fraction of the points are dropped (what remains of the room, not an object)."""
    seed: int = 0
    """Seed of the RANSAC samples."""

    def validate(self) -> None:
        """One-line errors for settings out of range."""
        if self.max_planes < 0 or self.ransac_iterations < 1 or self.min_cluster_points < 1:
            raise UserInputError(
                "proposal generator: max_planes must be >= 0, ransac_iterations and min_cluster_points >= 1, got "
                f"{self.max_planes}, {self.ransac_iterations}, {self.min_cluster_points}"
            )
        for name in ("plane_distance", "cluster_radius"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise UserInputError(f"proposal generator: {name} must be > 0, got {value}")
        if not (0 < self.min_plane_fraction <= 1 and 0 < self.max_cluster_fraction <= 1):
            raise UserInputError(
                "proposal generator: min_plane_fraction and max_cluster_fraction must be in (0, 1], got "
                f"{self.min_plane_fraction}, {self.max_cluster_fraction}"
            )


@dataclass
class GeometricProposals:
    """The proposals and what was removed on the way."""

    masks: np.ndarray
    """[M, N] bool: proposal m holds point n (largest first)."""
    planes: List[Tuple[np.ndarray, float, int]] = field(default_factory=list)
    """The removed planes: (unit normal [3], offset d with n·x + d = 0, inlier count)."""
    spacing: float = 0.0
    """The median nearest-neighbour spacing the default distances were derived from."""


def median_spacing(xyz: np.ndarray, rng: np.random.Generator) -> float:
    """The median distance of (a sample of) the points to their nearest other point; [N, 3] -> scalar."""
    sample = xyz if len(xyz) <= _SPACING_SAMPLE else xyz[rng.choice(len(xyz), _SPACING_SAMPLE, replace=False)]
    dist, _ = cKDTree(xyz).query(sample, k=2)
    positive = dist[:, 1][dist[:, 1] > 0]
    return float(np.median(positive)) if positive.size else 0.0


def _candidate_planes(pts: np.ndarray, rng: np.random.Generator, count: int) -> Tuple[np.ndarray, np.ndarray]:
    """Planes through ``count`` random point triples: unit normals [C, 3] and offsets [C] (degenerate ones dropped)."""
    triples = pts[rng.integers(0, len(pts), size=(count, 3))]  # [C, 3, 3]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])  # [C, 3]
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    normals = normals[ok] / norm[ok, None]
    return normals, -np.einsum("cd,cd->c", normals, triples[ok, 0])


def _best_plane(pts: np.ndarray, distance: float, rng: np.random.Generator, iterations: int
                ) -> Optional[Tuple[np.ndarray, float]]:
    """The RANSAC plane with the most inliers among ``pts`` [P, 3], refitted by least squares on its inliers."""
    normals, offsets = _candidate_planes(pts, rng, iterations)
    if len(normals) == 0:
        return None
    sample = pts if len(pts) <= _SCORE_SAMPLE else pts[rng.choice(len(pts), _SCORE_SAMPLE, replace=False)]
    counts = np.concatenate([
        (np.abs(sample @ normals[c:c + _CANDIDATE_CHUNK].T + offsets[c:c + _CANDIDATE_CHUNK]) <= distance).sum(0)
        for c in range(0, len(normals), _CANDIDATE_CHUNK)
    ])
    best = int(np.argmax(counts))  # first maximum: deterministic
    normal, offset = normals[best], offsets[best]
    inliers = pts[np.abs(pts @ normal + offset) <= distance]
    if len(inliers) < 3:
        return None
    centre = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]  # direction of least spread
    return normal, float(-normal @ centre)


def remove_planes(xyz: np.ndarray, config: GeometricProposalConfig, distance: float, rng: np.random.Generator
                  ) -> Tuple[np.ndarray, List[Tuple[np.ndarray, float, int]]]:
    """[N] bool points left after removing the dominant planes of ``xyz`` [N, 3], and the planes removed."""
    keep = np.ones(len(xyz), dtype=bool)
    planes: List[Tuple[np.ndarray, float, int]] = []
    min_inliers = config.min_plane_fraction * len(xyz)
    for _ in range(config.max_planes):
        left = np.flatnonzero(keep)
        if len(left) < max(3, min_inliers):
            break
        plane = _best_plane(xyz[left], distance, rng, config.ransac_iterations)
        if plane is None:
            break
        normal, offset = plane
        on_plane = left[np.abs(xyz[left] @ normal + offset) <= distance]
        if len(on_plane) < min_inliers:
            break
        keep[on_plane] = False
        planes.append((normal, offset, int(len(on_plane))))
    return keep, planes


def euclidean_clusters(xyz: np.ndarray, radius: float) -> np.ndarray:
    """[P] int64 cluster of every point of ``xyz`` [P, 3]: connected components of the graph joining points
    closer than ``radius``."""
    if len(xyz) == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(xyz).query_pairs(radius, output_type="ndarray")  # [E, 2]
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(len(xyz), len(xyz)))
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64)


def geometric_proposals(xyz: np.ndarray, config: GeometricProposalConfig = GeometricProposalConfig()
                        ) -> GeometricProposals:
    """Class-agnostic proposals of a point cloud (see the module docstring).

    Args:
        xyz: [N, 3] scene points, in the order the masks index.
        config: the generator's settings.

    Returns:
        The masks [M, N] (largest first; M may be 0), the removed planes and the spacing used.
    """
    config.validate()
    xyz = np.asarray(xyz, dtype=np.float64)
    assert xyz.ndim == 2 and xyz.shape[1] == 3, xyz.shape
    rng = np.random.default_rng(config.seed)
    n = len(xyz)
    spacing = median_spacing(xyz, rng) if n >= 2 else 0.0
    if spacing <= 0 and (config.plane_distance is None or config.cluster_radius is None):
        return GeometricProposals(np.zeros((0, n), dtype=bool), [], spacing)
    distance = config.plane_distance if config.plane_distance is not None else spacing
    radius = config.cluster_radius if config.cluster_radius is not None else 1.5 * spacing
    keep, planes = remove_planes(xyz, config, distance, rng)
    left = np.flatnonzero(keep)
    labels = euclidean_clusters(xyz[left], radius)
    sizes = np.bincount(labels, minlength=0) if len(labels) else np.zeros(0, dtype=np.int64)
    good = np.flatnonzero((sizes >= config.min_cluster_points) & (sizes <= config.max_cluster_fraction * n))
    first = np.full(len(sizes), n, dtype=np.int64)
    np.minimum.at(first, labels, left)  # the first point of each cluster: the tie-break of equal sizes
    order = good[np.lexsort((first[good], -sizes[good]))]
    masks = np.zeros((len(order), n), dtype=bool)
    rank = np.full(len(sizes), -1, dtype=np.int64)
    rank[order] = np.arange(len(order))
    member = rank[labels] >= 0
    masks[rank[labels][member], left[member]] = True
    return GeometricProposals(masks, planes, spacing)


def write_proposals_npz(path: Path, masks: np.ndarray, scores: Optional[np.ndarray] = None) -> None:
    """Write proposals in the ``.npz`` form :func:`nvsmask3d.data.proposals.load_proposals` reads: ``masks``
    [N, M] bool (points x proposals) and ``scores`` [M] float32 (1.0 when None), atomically.

    Args:
        path: the ``.npz`` file (its folder must exist).
        masks: [M, N] bool, proposals x points, as :func:`geometric_proposals` returns them.
    """
    masks = np.asarray(masks, dtype=bool)
    assert masks.ndim == 2, masks.shape
    scores = np.ones(len(masks), np.float32) if scores is None else np.asarray(scores, np.float32)
    buf = io.BytesIO()
    np.savez_compressed(buf, masks=np.ascontiguousarray(masks.T), scores=scores)
    atomic_write_bytes(Path(path), buf.getvalue())
