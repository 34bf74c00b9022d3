"""Tile generators: pure functions of (config, difficulty, numpy Generator).

Every obstacle is a box, stored as one row ``(cx, cy, cz, sx, sy, sz, yaw)`` of a float64 array ``[K, 7]``: centre
[m], full side lengths [m] along the box's own x / y / z axes, and its rotation about world z [rad] (0 for the
axis-aligned random boxes, the wall's bearing for barrier segments). Boxes stand on the ground: cz = sz / 2, so a box
spans z in [0, sz]. A tile mesh is the ground slab (top face exactly z = 0) plus one closed box per obstacle,
concatenated without boolean union: seen from above, the top surface is the maximum of the box tops and 0.

Coordinates are tile-local: the tile centre is the origin, the tile covers [-tile_size/2, tile_size/2]^2.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import trimesh

from .config import TerrainCfg

MIN_BOX_HEIGHT = 1.0e-3
"""Boxes (and walls) lower than this [m] are dropped: they would only add degenerate slivers to the collision mesh."""

BOX_COLUMNS = 7
"""Columns of a box row: (cx, cy, cz, sx, sy, sz, yaw)."""

# Unit cube corners, index = x + 2 y + 4 z (each coordinate in {-1/2, +1/2}).
_CUBE_CORNERS = np.array([[(i & 1), (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64) - 0.5
# Two triangles per face, wound counter-clockwise seen from outside (outward normals).
_CUBE_FACES = np.array(
    [
        [0, 2, 3], [0, 3, 1],  # -z
        [4, 5, 7], [4, 7, 6],  # +z
        [0, 1, 5], [0, 5, 4],  # -y
        [2, 6, 7], [2, 7, 3],  # +y
        [0, 4, 6], [0, 6, 2],  # -x
        [1, 3, 7], [1, 7, 5],  # +x
    ],
    dtype=np.int64,
)  # fmt: skip


def box_geometry(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of closed boxes.

    Args:
        boxes: [K, 7] rows (cx, cy, cz, sx, sy, sz, yaw) [m, m, m, m, m, m, rad].

    Returns:
        vertices [8 K, 3] float64 [m] and faces [12 K, 3] int64 (outward winding); box k owns vertices 8k..8k+7.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_COLUMNS)
    local = _CUBE_CORNERS[None, :, :] * boxes[:, None, 3:6]  # [K, 8, 3]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    # p_w = centre + R_z(yaw) p_local
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    vertices = np.stack([x, y, local[..., 2]], axis=-1) + boxes[:, None, 0:3]
    faces = _CUBE_FACES[None, :, :] + 8 * np.arange(len(boxes), dtype=np.int64)[:, None, None]
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def slab_geometry(xs: np.ndarray, ys: np.ndarray, z_top: float, z_bottom: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed rectangular slab whose top and bottom are triangulated on the grid lines ``xs`` x ``ys``.

    Splitting the slab on the tile lines keeps its triangles tile-sized and makes it one closed surface (no seams
    between tiles). Args: strictly increasing ``xs`` [nx >= 2] and ``ys`` [ny >= 2] [m]; ``z_top > z_bottom`` [m].
    Returns vertices [2 nx ny, 3] float64 and faces int64 (outward winding).
    """
    xs, ys = np.asarray(xs, np.float64), np.asarray(ys, np.float64)
    nx, ny = len(xs), len(ys)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    top = np.stack([gx, gy, np.full_like(gx, z_top)], axis=-1).reshape(-1, 3)
    vertices = np.concatenate([top, top * [1.0, 1.0, 0.0] + [0.0, 0.0, z_bottom]])
    t = np.arange(nx * ny).reshape(nx, ny)  # top vertex index of grid node (i, j)
    b = t + nx * ny  # bottom vertex index
    a0, a1, a2, a3 = t[:-1, :-1], t[1:, :-1], t[1:, 1:], t[:-1, 1:]  # cell corners, counter-clockwise from above
    top_faces = np.concatenate([np.stack([a0, a1, a2], -1), np.stack([a0, a2, a3], -1)]).reshape(-1, 3)
    b0, b1, b2, b3 = b[:-1, :-1], b[1:, :-1], b[1:, 1:], b[:-1, 1:]
    bottom_faces = np.concatenate([np.stack([b0, b2, b1], -1), np.stack([b0, b3, b2], -1)]).reshape(-1, 3)
    # Boundary walked counter-clockwise seen from above; for the edge p -> q the outward normal is (q - p) x z.
    ring = np.concatenate([t[:, 0], t[-1, 1:], t[-2::-1, -1], t[0, -2:0:-1]])
    p, q = ring, np.roll(ring, -1)
    pb, qb = p + nx * ny, q + nx * ny
    side_faces = np.concatenate([np.stack([pb, qb, q], -1), np.stack([pb, q, p], -1)])
    return vertices, np.concatenate([top_faces, bottom_faces, side_faces])


def flat_boxes(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> np.ndarray:
    """No obstacles: [0, 7]. ``difficulty`` and ``rng`` are unused (same signature as the other generators)."""
    return np.zeros((0, BOX_COLUMNS))


def barrier_boxes(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> np.ndarray:
    """A closed ring of ``cfg.barrier_segments`` wall boxes around the tile centre, height d * barrier_height_max.

    The ring is a regular polygon with inner apothem ``barrier_radius`` and thickness ``barrier_thickness``; segment k
    faces bearing theta_k = 2 pi k / n. Each segment is a box of radial thickness t and length 2 (r + t) tan(pi / n),
    so neighbours meet exactly at the outer corners and overlap inside the wall (their union is the polygon annulus).
    ``rng`` is unused (the ring is deterministic). Returns [n, 7], or [0, 7] below :data:`MIN_BOX_HEIGHT`.
    """
    height = _check_difficulty(difficulty) * cfg.barrier_height_max
    if height < MIN_BOX_HEIGHT:
        return np.zeros((0, BOX_COLUMNS))
    n, r, t = cfg.barrier_segments, cfg.barrier_radius, cfg.barrier_thickness
    theta = 2.0 * math.pi * np.arange(n) / n
    boxes = np.empty((n, BOX_COLUMNS))
    boxes[:, 0] = (r + 0.5 * t) * np.cos(theta)
    boxes[:, 1] = (r + 0.5 * t) * np.sin(theta)
    boxes[:, 2] = 0.5 * height
    boxes[:, 3] = t
    boxes[:, 4] = 2.0 * (r + t) * math.tan(math.pi / n)
    boxes[:, 5] = height
    boxes[:, 6] = theta
    return boxes


def random_boxes(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> np.ndarray:
    """``cfg.boxes_per_tile`` random axis-aligned boxes inside the tile.

    Sides sx, sy ~ U[box_size_range] each; height ~ U[lo, lo + d (hi - lo)] with (lo, hi) = box_height_range (the
    upper bound lerps with difficulty d); centre uniform such that the box lies inside the tile, redrawn while its
    footprint overlaps the spawn-clearance square (when ``spawn_clearance > 0``). The draws do not depend on d, so one
    seed gives the same layout at every difficulty, only the heights scale. Returns [K <= boxes_per_tile, 7].
    """
    n = cfg.boxes_per_tile
    d = _check_difficulty(difficulty)
    size_lo, size_hi = cfg.box_size_range
    h_lo, h_hi = cfg.box_height_range
    sizes = rng.uniform(size_lo, size_hi, size=(n, 2))
    heights = h_lo + d * (h_hi - h_lo) * rng.uniform(0.0, 1.0, size=n)
    half = 0.5 * cfg.tile_size
    keep = np.ones(n, dtype=bool)
    centres = np.empty((n, 2))
    for k in range(n):
        room = half - 0.5 * sizes[k]  # centre range per axis keeping the box inside the tile
        for _ in range(64):
            centres[k] = rng.uniform(-room, room)
            if cfg.spawn_clearance <= 0.0 or np.any(np.abs(centres[k]) >= cfg.spawn_clearance + 0.5 * sizes[k]):
                break
        else:
            keep[k] = False
    keep &= heights >= MIN_BOX_HEIGHT
    boxes = np.zeros((n, BOX_COLUMNS))
    boxes[:, 0:2] = centres
    boxes[:, 2] = 0.5 * heights
    boxes[:, 3:5] = sizes
    boxes[:, 5] = heights
    return boxes[keep]


def ring_boxes(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> np.ndarray:
    """A square ring of platforms around the tile centre, d * ring_height_max high: its inner edge ``ring_inner`` and
    its outer edge ``ring_inner + ring_width`` from the centre on all four sides (1.5 and 2.5 m: the authors' ring).
    Four boxes that tile the ring without overlap: two strips along x of the outer side's full length, two along y
    between them. ``rng`` is unused. Returns [4, 7], or [0, 7] below :data:`MIN_BOX_HEIGHT`."""
    height = _check_difficulty(difficulty) * cfg.ring_height_max
    if height < MIN_BOX_HEIGHT:
        return np.zeros((0, BOX_COLUMNS))
    inner, width = cfg.ring_inner, cfg.ring_width
    mid, outer = inner + 0.5 * width, inner + width
    return np.array(
        [
            [0.0, mid, 0.5 * height, 2.0 * outer, width, height, 0.0],
            [0.0, -mid, 0.5 * height, 2.0 * outer, width, height, 0.0],
            [mid, 0.0, 0.5 * height, width, 2.0 * inner, height, 0.0],
            [-mid, 0.0, 0.5 * height, width, 2.0 * inner, height, 0.0],
        ]
    )


def box_field_boxes(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> np.ndarray:
    """``cfg.box_field_count`` square axis-aligned boxes, all d * box_field_height_max high (the authors' box tile).

    Side s ~ U[box_size_range]; the box's lower corner (tile-local, from the tile's corner) ~ U[0, tile_size - max
    side] on each axis, so every box lies inside the tile. As for :func:`random_boxes` the draws do not depend on d.
    Returns [K, 7], K = box_field_count, or [0, 7] below :data:`MIN_BOX_HEIGHT`."""
    n = cfg.box_field_count
    height = _check_difficulty(difficulty) * cfg.box_field_height_max
    size_lo, size_hi = cfg.box_size_range
    sides = rng.uniform(size_lo, size_hi, size=n)
    corners = rng.uniform(0.0, cfg.tile_size - size_hi, size=(n, 2))
    if height < MIN_BOX_HEIGHT:
        return np.zeros((0, BOX_COLUMNS))
    boxes = np.zeros((n, BOX_COLUMNS))
    boxes[:, 0:2] = corners + 0.5 * sides[:, None] - 0.5 * cfg.tile_size
    boxes[:, 2] = 0.5 * height
    boxes[:, 3] = boxes[:, 4] = sides
    boxes[:, 5] = height
    return boxes


def eval_box_boxes(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> np.ndarray:
    """The paper's evaluation obstacle: one eval_box_size square box, eval_box_height high, centred on the tile.
    ``difficulty`` and ``rng`` are unused. Returns [1, 7]."""
    s, h = cfg.eval_box_size, cfg.eval_box_height
    return np.array([[0.0, 0.0, 0.5 * h, s, s, h, 0.0]])


TileBoxes = Callable[[TerrainCfg, float, np.random.Generator], np.ndarray]

TILE_BOXES: dict[str, TileBoxes] = {
    "flat": flat_boxes,
    "barrier": barrier_boxes,
    "boxes": random_boxes,
    "ring": ring_boxes,
    "box_field": box_field_boxes,
    "eval_box": eval_box_boxes,
}
"""Obstacle generator of each tile kind."""


def tile_mesh(cfg: TerrainCfg, boxes: np.ndarray) -> trimesh.Trimesh:
    """One tile in tile-local coordinates: the tile_size square ground slab (top z = 0, bottom -ground_thickness)
    plus the closed ``boxes`` [K, 7]. Vertices are not merged (``process=False``): each part stays a closed box."""
    half = 0.5 * cfg.tile_size
    edges = np.array([-half, half])
    v_slab, f_slab = slab_geometry(edges, edges, 0.0, -cfg.ground_thickness)
    v_box, f_box = box_geometry(boxes)
    return trimesh.Trimesh(
        vertices=np.concatenate([v_slab, v_box]), faces=np.concatenate([f_slab, f_box + len(v_slab)]), process=False
    )


def flat_tile(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """A flat tile: the ground slab alone."""
    return tile_mesh(cfg, flat_boxes(cfg, difficulty, rng))


def barrier_tile(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """A tile with a ring of walls d * barrier_height_max high around its centre (see :func:`barrier_boxes`)."""
    return tile_mesh(cfg, barrier_boxes(cfg, difficulty, rng))


def boxes_tile(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """A tile of random axis-aligned boxes (see :func:`random_boxes`)."""
    return tile_mesh(cfg, random_boxes(cfg, difficulty, rng))


def eval_box_tile(cfg: TerrainCfg, difficulty: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """The evaluation tile: flat ground with one eval_box_size x eval_box_size x eval_box_height box at its centre."""
    return tile_mesh(cfg, eval_box_boxes(cfg, difficulty, rng))


def _check_difficulty(difficulty: float) -> float:
    if not math.isfinite(difficulty) or not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty = {difficulty!r} is invalid: allowed a number in [0, 1]")
    return float(difficulty)
