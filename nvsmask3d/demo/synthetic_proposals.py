"""Class-agnostic 3D mask proposals made from the ground truth, with seeded, recorded, realistic defects.

Defects (one set per seed, recorded per mask column):
- ``merged``: two nearby instances (closer than 5 cm: a box on a box, a vase on furniture, ...) in one mask;
- ``split``: one large instance cut in two halves along its widest horizontal axis;
- ``missing``: three instances lose a contiguous 5-20 % chunk (the vertices nearest a random one of theirs);
- ``spurious``: a rectangular patch of a wall, and a ragged blob of floor away from the objects (centred on a
  vertex at least :data:`WALL_CLEARANCE` / :data:`FLOOR_CLEARANCE` from every object vertex; where a coarse room
  tessellation has no such vertex, on the one farthest from the objects, so every seed and spacing makes a scene).
Other instances get one clean mask. Scores: clean (0.6, 0.98), missing (0.45, 0.85), merged (0.4, 0.75),
split halves (0.3, 0.7), spurious (0.05, 0.35). Columns are shuffled.
"""

from __future__ import annotations

from typing import Dict, List, Tuple

import numpy as np

MERGE_DISTANCE = 0.05
"""Two instances closer than this (metres) may be merged."""
SPLIT_MIN_EXTENT = 0.8
"""Only instances at least this wide (metres, horizontally) are split."""
WALL_CLEARANCE = 0.6
"""The wall patch is centred at least this far (metres) from every object vertex, where the wall allows."""
FLOOR_CLEARANCE = 0.9
"""The floor blob is centred at least this far (metres) from every object vertex, where the floor allows."""


def _nearby_pairs(points: List[np.ndarray], max_dist: float) -> List[Tuple[int, int]]:
    from scipy.spatial import cKDTree

    trees = [cKDTree(p) for p in points]
    lo = [p.min(0) for p in points]
    hi = [p.max(0) for p in points]
    pairs = []
    for i in range(len(points)):
        for j in range(i + 1, len(points)):
            if np.any(lo[i] > hi[j] + max_dist) or np.any(lo[j] > hi[i] + max_dist):
                continue
            d, _ = trees[j].query(points[i], k=1, distance_upper_bound=max_dist)
            if np.isfinite(d).any():
                pairs.append((i, j))
    return pairs


def _clear_vertex(candidates: np.ndarray, clearance: np.ndarray, min_clearance: float,
                  rng: np.random.Generator) -> int:
    """A random one of the vertex indices ``candidates`` [K] whose distance to the objects ``clearance`` [K]
    exceeds ``min_clearance``; when none does (a coarse tessellation of a furnished room), the farthest one."""
    clear = candidates[clearance > min_clearance]
    if len(clear) == 0:
        return int(candidates[int(np.argmax(clearance))])
    return int(clear[int(rng.integers(len(clear)))])


def make_proposals(
    gt: np.ndarray,
    vertices: np.ndarray,
    structure_face: np.ndarray,
    rng: np.random.Generator,
) -> Tuple[np.ndarray, np.ndarray, List[Dict], Dict]:
    """Proposals from the ground truth.

    Args:
        gt: [N] int64 ground-truth codes (label_id * 1000 + instance, 0 for structure).
        vertices: [N, 3] vertex positions.
        structure_face: [N] int64 room face of structural vertices (0-3 walls, 4 floor, 5 ceiling), -1 elsewhere.
        rng: the seeded generator.

    Returns:
        masks [N, M] bool, scores [M] float32, one record per column (kind, instances, score, ...), and a defect
        summary keyed by kind.
    """
    n = len(gt)
    assert vertices.shape == (n, 3) and structure_face.shape == (n,)
    codes = [int(c) for c in dict.fromkeys(gt[gt >= 1000].tolist())]  # file order of first appearance
    members = [np.flatnonzero(gt == c) for c in codes]
    pts = [vertices[m] for m in members]

    pairs = _nearby_pairs(pts, MERGE_DISTANCE)
    if not pairs:
        raise RuntimeError("no pair of instances close enough to merge")
    mi, mj = pairs[int(rng.integers(len(pairs)))]

    extent = np.array([np.ptp(p[:, :2], axis=0).max() for p in pts])
    split_cands = [k for k in range(len(codes)) if k not in (mi, mj) and extent[k] >= SPLIT_MIN_EXTENT]
    if not split_cands:
        raise RuntimeError("no instance large enough to split")
    sk = split_cands[int(rng.integers(len(split_cands)))]

    rest = [k for k in range(len(codes)) if k not in (mi, mj, sk)]
    missing = sorted(rng.choice(rest, size=min(3, len(rest)), replace=False).tolist())

    columns: List[np.ndarray] = []
    records: List[Dict] = []

    def add(idx: np.ndarray, kind: str, instances: List[int], lo: float, hi: float, **extra) -> None:
        col = np.zeros(n, dtype=bool)
        col[idx] = True
        columns.append(col)
        records.append(dict(kind=kind, instances=instances, score=float(np.float32(rng.uniform(lo, hi))),
                            num_vertices=int(col.sum()), **extra))

    for k, code in enumerate(codes):
        if k in (mi, mj):
            if k == mi:
                add(np.concatenate([members[mi], members[mj]]), "merged", [codes[mi], codes[mj]], 0.4, 0.75)
        elif k == sk:
            p = pts[k]
            axis = int(np.argmax(np.ptp(p[:, :2], axis=0)))
            left = np.zeros(len(p), dtype=bool)  # the lower half along its widest horizontal axis
            left[np.argsort(p[:, axis], kind="stable")[: len(p) // 2]] = True
            add(members[k][left], "split", [code], 0.3, 0.7, part=0)
            add(members[k][~left], "split", [code], 0.3, 0.7, part=1)
        elif k in missing:
            frac = float(rng.uniform(0.05, 0.20))
            drop = int(round(frac * len(members[k])))
            seed_pt = pts[k][int(rng.integers(len(pts[k])))]
            order = np.argsort(((pts[k] - seed_pt) ** 2).sum(1), kind="stable")
            keep = np.sort(order[drop:])
            add(members[k][keep], "missing", [code], 0.45, 0.85, missing_fraction=round(drop / len(members[k]), 4))
        else:
            add(members[k], "clean", [code], 0.6, 0.98)

    obj_pts = vertices[gt >= 1000]
    from scipy.spatial import cKDTree

    obj_tree = cKDTree(obj_pts)

    # spurious 1: a patch of a wall, away from anything hung on it
    wall = int(rng.integers(4))
    on_wall = np.flatnonzero(structure_face == wall)
    free, _ = obj_tree.query(vertices[on_wall], k=1)
    band = (vertices[on_wall, 2] > 0.6) & (vertices[on_wall, 2] < 2.0)  # between knee and head height
    if not band.any():
        band[:] = True
    centre = vertices[_clear_vertex(on_wall[band], free[band], WALL_CLEARANCE, rng)]
    along = 1 if wall in (0, 1) else 0  # the horizontal axis along this wall
    sel = on_wall[(np.abs(vertices[on_wall, along] - centre[along]) <= 0.45)
                  & (np.abs(vertices[on_wall, 2] - centre[2]) <= 0.35)]
    add(sel, "spurious", [], 0.05, 0.35, what=f"wall patch (room face {wall})")

    # spurious 2: a ragged blob of floor away from the objects
    floor = np.flatnonzero(structure_face == 4)
    free, _ = obj_tree.query(vertices[floor], k=1)
    centre = vertices[_clear_vertex(floor, free, FLOOR_CLEARANCE, rng)]
    r = np.linalg.norm(vertices[floor, :2] - centre[:2], axis=1)
    wobble = 0.45 + 0.12 * np.sin(3 * np.arctan2(*(vertices[floor, :2] - centre[:2]).T[::-1]) + rng.uniform(0, 6.28))
    sel = floor[r <= wobble]
    sel = sel[rng.random(len(sel)) < 0.85]
    add(sel, "spurious", [], 0.05, 0.35, what="floor blob")

    order = rng.permutation(len(columns))
    masks = np.stack([columns[i] for i in order], axis=1)
    records = [dict(column=c, **records[i]) for c, i in enumerate(order)]
    scores = np.array([r["score"] for r in records], dtype=np.float32)

    summary: Dict = {"merged": [], "split": [], "missing": [], "spurious": []}
    for r in records:
        if r["kind"] == "merged":
            summary["merged"].append({"instances": r["instances"], "column": r["column"]})
        elif r["kind"] == "split":
            prev = [s for s in summary["split"] if s["instance"] == r["instances"][0]]
            if prev:
                prev[0]["columns"].append(r["column"])
            else:
                summary["split"].append({"instance": r["instances"][0], "columns": [r["column"]]})
        elif r["kind"] == "missing":
            summary["missing"].append({"instance": r["instances"][0], "column": r["column"],
                                       "missing_fraction": r["missing_fraction"]})
        elif r["kind"] == "spurious":
            summary["spurious"].append({"column": r["column"], "what": r["what"]})
    return masks, scores, records, summary
