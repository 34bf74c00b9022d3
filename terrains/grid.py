"""The whole terrain: tiles laid out in a grid (rows by difficulty, columns by type) plus a flat border, merged into
one static triangle mesh used for collision (Newton), the height scan (Warp ray casts) and the viewer.

World layout: the grid is centred on the world origin. Row r (difficulty r / (rows - 1)) runs along x, column c along
y; tile (r, c) has its centre at x = (r - (rows - 1) / 2) tile_size, y = (c - (cols - 1) / 2) tile_size, z = 0. One
ground slab (top z = 0) spans the grid and the border; obstacles are closed boxes standing on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from .config import TerrainCfg
from .tiles import BOX_COLUMNS, TILE_BOXES, box_geometry, slab_geometry

OFF_TERRAIN_HEIGHT = 0.0
"""Height reported outside the terrain's extent [m]: the ground level, so that a robot that walks off the mesh and
falls reads as below the terrain (terminates) and no query returns NaN or inf. The Warp height scan uses the same."""


@dataclass(kw_only=True)
class Terrain:
    """A built terrain (world frame, SI units)."""

    cfg: TerrainCfg
    """The configuration it was built from."""

    mesh: trimesh.Trimesh
    """The whole static terrain as one mesh (vertices not merged: the ground slab and every box are closed parts)."""

    vertices: np.ndarray
    """float32 [V, 3] mesh vertices [m], ready for ``newton.Mesh`` / ``wp.Mesh``."""

    faces: np.ndarray
    """int32 [F, 3] vertex indices of the triangles, outward (counter-clockwise) winding; flatten for Newton / Warp."""

    boxes: np.ndarray
    """float32 [K, 7] every obstacle as a box (cx, cy, cz, sx, sy, sz, yaw) [m, rad]: centre, full side lengths along
    the box axes, rotation about z. Random and evaluation boxes have yaw 0; barrier walls are yawed segments. The
    ground slab is not included (its top is z = 0 over ``bounds``)."""

    box_tile: np.ndarray
    """int32 [K, 2] (row, col) of the tile each box belongs to."""

    tile_origins: np.ndarray
    """float32 [rows, cols, 3] world position of each tile centre [m] (z = 0, the ground height)."""

    tile_kind: list[str]
    """Tile kind of each column (length cols), from :data:`terrains.config.TILE_KINDS`."""

    tile_difficulty: np.ndarray
    """float32 [rows, cols] difficulty in [0, 1] of each tile (:func:`tile_difficulty`: the row's, r / (rows - 1),
    1 for a single row; interleaved over the box fields of ``"dominic"``)."""

    start_columns: int
    """The columns 0 .. start_columns - 1 robots start on (:func:`start_columns`)."""

    rows: int
    """Number of tile rows (difficulty levels)."""

    cols: int
    """Number of tile columns."""

    tile_size: float
    """Tile side length [m]."""

    bounds: tuple[tuple[float, float], tuple[float, float]]
    """((xmin, ymin), (xmax, ymax)) of the terrain including the border [m]."""

    max_height: float
    """Highest point of the terrain [m] (>= 0): a downward ray started above it sees the top surface."""

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Terrain height [m] at world points ``xy`` [..., 2], computed from :attr:`boxes` (NumPy reference of the
        ray cast): the highest box top covering the point, else 0; :data:`OFF_TERRAIN_HEIGHT` outside ``bounds``."""
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        out = np.zeros(len(flat))
        b = self.boxes.astype(np.float64)
        c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
        for start in range(0, len(flat), 4096):
            p = flat[start : start + 4096]
            dx, dy = p[:, 0:1] - b[None, :, 0], p[:, 1:2] - b[None, :, 1]
            # point in the box frame: R_z(yaw)^T (p - centre)
            lx, ly = c * dx + s * dy, -s * dx + c * dy
            inside = (np.abs(lx) <= 0.5 * b[:, 3]) & (np.abs(ly) <= 0.5 * b[:, 4])
            tops = np.where(inside, b[:, 2] + 0.5 * b[:, 5], 0.0)
            out[start : start + 4096] = tops.max(axis=1, initial=0.0)
        (xmin, ymin), (xmax, ymax) = self.bounds
        off = (flat[:, 0] < xmin) | (flat[:, 0] > xmax) | (flat[:, 1] < ymin) | (flat[:, 1] > ymax)
        out[off] = OFF_TERRAIN_HEIGHT
        return out.reshape(xy.shape[:-1])


def column_kinds(cfg: TerrainCfg) -> list[str]:
    """Tile kind of each column: ``"mixed"`` alternates barrier (even columns) and boxes (odd); ``"dominic"`` has
    ring columns first, then box-field columns (:func:`start_columns` of each); others repeat."""
    if cfg.kind == "mixed":
        return ["barrier" if c % 2 == 0 else "boxes" for c in range(cfg.cols)]
    if cfg.kind == "dominic":
        rings = start_columns(cfg)
        return ["ring"] * rings + ["box_field"] * (cfg.cols - rings)
    return [cfg.kind] * cfg.cols


def start_columns(cfg: TerrainCfg) -> int:
    """The columns 0 .. k - 1 that a robot starts on before the curriculum has finished with it: the ring columns of
    ``"dominic"`` (the authors start every robot on a barrier tile), every column otherwise."""
    return cfg.cols // 2 if cfg.kind == "dominic" else cfg.cols


def tile_difficulty(cfg: TerrainCfg) -> np.ndarray:
    """Difficulty of each tile, float64 [rows, cols] in [0, 1]: the row's, :func:`row_difficulty`, except on the box
    fields of ``"dominic"``, where rows and columns interleave: row r, box column k of K has d = (r K + k) /
    (rows K - 1), so that each of the rows x K box tiles has its own height."""
    d = np.repeat(row_difficulty(cfg.rows)[:, None], cfg.cols, axis=1)
    if cfg.kind == "dominic":
        first = start_columns(cfg)
        k = cfg.cols - first
        steps = np.arange(cfg.rows)[:, None] * k + np.arange(k)[None, :]
        d[:, first:] = steps / max(cfg.rows * k - 1, 1)
    return d


def row_difficulty(rows: int) -> np.ndarray:
    """Difficulty of each row, float64 [rows]: d_r = r / (rows - 1), and d = 1 for a single row."""
    if rows == 1:
        return np.ones(1)
    return np.arange(rows) / (rows - 1)


def tile_rng(cfg: TerrainCfg, row: int, col: int) -> np.random.Generator:
    """The generator of tile (row, col): independent of every other tile and of the build order."""
    return np.random.default_rng([cfg.seed, row, col])


def build_terrain(cfg: TerrainCfg) -> Terrain:
    """Build the terrain of ``cfg``: deterministic in ``cfg`` (tile (r, c) draws from :func:`tile_rng`)."""
    kinds = column_kinds(cfg)
    difficulty = tile_difficulty(cfg)
    size = cfg.tile_size
    centre_x = (np.arange(cfg.rows) - 0.5 * (cfg.rows - 1)) * size
    centre_y = (np.arange(cfg.cols) - 0.5 * (cfg.cols - 1)) * size
    origins = np.zeros((cfg.rows, cfg.cols, 3))
    origins[..., 0] = centre_x[:, None]
    origins[..., 1] = centre_y[None, :]

    all_boxes, all_tiles = [np.zeros((0, BOX_COLUMNS))], [np.zeros((0, 2), dtype=np.int64)]
    for r in range(cfg.rows):
        for c in range(cfg.cols):
            boxes = TILE_BOXES[kinds[c]](cfg, float(difficulty[r, c]), tile_rng(cfg, r, c)).copy()
            boxes[:, 0:2] += origins[r, c, 0:2]
            all_boxes.append(boxes)
            all_tiles.append(np.tile([r, c], (len(boxes), 1)))
    boxes = np.concatenate(all_boxes)
    box_tile = np.concatenate(all_tiles)

    # Ground slab triangulated on the tile lines, extended by the border (one closed surface, no seams).
    edges_x = (np.arange(cfg.rows + 1) - 0.5 * cfg.rows) * size
    edges_y = (np.arange(cfg.cols + 1) - 0.5 * cfg.cols) * size
    if cfg.border > 0.0:
        edges_x = np.concatenate([[edges_x[0] - cfg.border], edges_x, [edges_x[-1] + cfg.border]])
        edges_y = np.concatenate([[edges_y[0] - cfg.border], edges_y, [edges_y[-1] + cfg.border]])
    v_slab, f_slab = slab_geometry(edges_x, edges_y, 0.0, -cfg.ground_thickness)
    v_box, f_box = box_geometry(boxes)
    vertices = np.concatenate([v_slab, v_box])
    faces = np.concatenate([f_slab, f_box + len(v_slab)])
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)

    return Terrain(
        cfg=cfg,
        mesh=mesh,
        vertices=vertices.astype(np.float32),
        faces=faces.astype(np.int32),
        boxes=boxes.astype(np.float32),
        box_tile=box_tile.astype(np.int32),
        tile_origins=origins.astype(np.float32),
        tile_kind=kinds,
        tile_difficulty=difficulty.astype(np.float32),
        start_columns=start_columns(cfg),
        rows=cfg.rows,
        cols=cfg.cols,
        tile_size=float(size),
        bounds=((float(edges_x[0]), float(edges_y[0])), (float(edges_x[-1]), float(edges_y[-1]))),
        max_height=float(max(0.0, vertices[:, 2].max())),
    )
