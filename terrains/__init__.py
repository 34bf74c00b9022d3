"""Procedural trimesh terrains (pure NumPy + trimesh): tile generators, the tile grid and the curriculum rule."""

from .config import TERRAIN_KINDS, TILE_KINDS, TerrainCfg, make_terrain_cfg
from .curriculum import CURRICULUM_DOWN_DISTANCE, curriculum_update
from .grid import OFF_TERRAIN_HEIGHT, Terrain, build_terrain, column_kinds, row_difficulty, tile_rng
from .tiles import (
    MIN_BOX_HEIGHT,
    TILE_BOXES,
    barrier_boxes,
    barrier_tile,
    box_geometry,
    boxes_tile,
    eval_box_boxes,
    eval_box_tile,
    flat_boxes,
    flat_tile,
    random_boxes,
    slab_geometry,
    tile_mesh,
)

__all__ = [
    "CURRICULUM_DOWN_DISTANCE",
    "MIN_BOX_HEIGHT",
    "OFF_TERRAIN_HEIGHT",
    "TERRAIN_KINDS",
    "TILE_BOXES",
    "TILE_KINDS",
    "Terrain",
    "TerrainCfg",
    "barrier_boxes",
    "barrier_tile",
    "box_geometry",
    "boxes_tile",
    "build_terrain",
    "column_kinds",
    "curriculum_update",
    "eval_box_boxes",
    "eval_box_tile",
    "flat_boxes",
    "flat_tile",
    "make_terrain_cfg",
    "random_boxes",
    "row_difficulty",
    "slab_geometry",
    "tile_mesh",
    "tile_rng",
]
