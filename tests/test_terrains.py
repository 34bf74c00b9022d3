"""Terrain generators, the tile grid and the curriculum rule (pure NumPy + trimesh)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from dominic_newton.terrains import (
    MIN_BOX_HEIGHT,
    TerrainCfg,
    barrier_boxes,
    barrier_tile,
    boxes_tile,
    build_terrain,
    curriculum_update,
    eval_box_tile,
    flat_tile,
    make_terrain_cfg,
    random_boxes,
    tile_rng,
)

SMALL = dict(rows=3, cols=2, border=2.0)


def top_heights(mesh: trimesh.Trimesh, xy: np.ndarray, z_top: float = 5.0) -> np.ndarray:
    """Highest hit of a downward ray at each point (trimesh's exact pure-Python ray engine); NaN where none hit."""
    origins = np.column_stack([xy, np.full(len(xy), z_top)])
    directions = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    locations, index_ray, _ = RayMeshIntersector(mesh).intersects_location(origins, directions, multiple_hits=True)
    out = np.full(len(xy), np.nan)
    np.fmax.at(out, index_ray, locations[:, 2])
    return out


def box_corners_xy(boxes: np.ndarray) -> np.ndarray:
    """[K, 4, 2] footprint corners of boxes (cx, cy, cz, sx, sy, sz, yaw)."""
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * 0.5
    local = signs[None] * boxes[:, None, 3:5]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    return (
        np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]], -1)
        + boxes[:, None, 0:2]
    )


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("kind", "stairs"),
        ("rows", 0),
        ("cols", -1),
        ("rows", 2.5),
        ("tile_size", 0.0),
        ("border", -1.0),
        ("ground_thickness", 0.0),
        ("barrier_height_max", -0.1),
        ("barrier_segments", 3),
        ("box_size_range", (2.0, 0.8)),
        ("box_size_range", (0.0, 1.0)),
        ("box_height_range", (-0.1, 0.2)),
        ("boxes_per_tile", -1),
        ("spawn_clearance", 4.0),
        ("eval_box_size", 9.0),
        ("eval_box_height", 0.0),
        ("seed", -1),
        ("tile_size", float("nan")),
    ],
)
def test_cfg_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=f"TerrainCfg.{field}"):
        TerrainCfg(**{field: value})


def test_cfg_barrier_geometry_checked():
    # inner radius must clear the spawn square's half-diagonal sqrt(2) * 2 m = 2.83 m
    with pytest.raises(ValueError, match="barrier_radius"):
        TerrainCfg(kind="barrier", barrier_radius=2.8)
    # outer corner (r + t) / cos(pi / n) must stay inside the tile (4 m)
    with pytest.raises(ValueError, match="barrier_thickness"):
        TerrainCfg(kind="mixed", barrier_thickness=0.95)
    TerrainCfg(kind="boxes", barrier_radius=2.8)  # not checked where no barrier is built
    assert make_terrain_cfg("eval_box").rows == 1 and make_terrain_cfg("flat", seed=3).seed == 3


@pytest.mark.parametrize("difficulty", [0.0, 0.3, 1.0])
def test_random_boxes_within_ranges(difficulty):
    cfg = TerrainCfg(boxes_per_tile=200)
    boxes = random_boxes(cfg, difficulty, np.random.default_rng(1))
    h_lo, h_hi = cfg.box_height_range
    upper = h_lo + difficulty * (h_hi - h_lo)
    if difficulty == 0.0:
        assert len(boxes) == 0  # all heights 0 < MIN_BOX_HEIGHT: the easiest row is flat
        return
    assert 0 < len(boxes) <= 200
    assert np.all((boxes[:, 3:5] >= 0.8) & (boxes[:, 3:5] <= 2.0))
    assert np.all((boxes[:, 5] >= MIN_BOX_HEIGHT) & (boxes[:, 5] <= upper))
    assert boxes[:, 5].max() > 0.9 * upper  # the range is used, not a constant
    np.testing.assert_allclose(boxes[:, 2], 0.5 * boxes[:, 5])  # standing on z = 0
    assert np.all(boxes[:, 6] == 0.0)
    corners = box_corners_xy(boxes)
    assert np.all(np.abs(corners) <= 0.5 * cfg.tile_size + 1e-12)  # inside the tile
    # uniform side lengths: the mean of U[0.8, 2.0] is 1.4
    assert abs(boxes[:, 3:5].mean() - 1.4) < 0.06


def test_random_boxes_layout_independent_of_difficulty_and_heights_scale():
    cfg = TerrainCfg()
    easy = random_boxes(cfg, 0.5, np.random.default_rng(7))
    hard = random_boxes(cfg, 1.0, np.random.default_rng(7))
    keep = hard[:, 5] * 0.5 >= MIN_BOX_HEIGHT
    np.testing.assert_allclose(easy[:, [0, 1, 3, 4]], hard[keep][:, [0, 1, 3, 4]])
    np.testing.assert_allclose(easy[:, 5], 0.5 * hard[keep][:, 5])


def test_spawn_clearance_keeps_the_centre_free():
    cfg = TerrainCfg(boxes_per_tile=100, spawn_clearance=1.0)
    boxes = random_boxes(cfg, 1.0, np.random.default_rng(0))
    assert len(boxes) > 50
    # a box footprint overlaps [-c, c]^2 iff |cx| < c + sx / 2 and |cy| < c + sy / 2
    overlap = np.all(np.abs(boxes[:, 0:2]) < 1.0 + 0.5 * boxes[:, 3:5], axis=1)
    assert not overlap.any()
    unconstrained = random_boxes(replace(cfg, spawn_clearance=0.0), 1.0, np.random.default_rng(0))
    assert np.all(np.abs(unconstrained[:, 0:2]) < 1.0 + 0.5 * unconstrained[:, 3:5], axis=1).any()


@pytest.mark.parametrize("difficulty", [0.0, 0.25, 1.0])
def test_barrier_ring(difficulty):
    cfg = TerrainCfg(kind="barrier")
    walls = barrier_boxes(cfg, difficulty, np.random.default_rng(0))
    height = difficulty * cfg.barrier_height_max
    mesh = barrier_tile(cfg, difficulty, np.random.default_rng(0))
    np.testing.assert_allclose(mesh.vertices[:, 2].max(), height)
    if difficulty == 0.0:
        assert len(walls) == 0
        return
    assert len(walls) == cfg.barrier_segments
    np.testing.assert_allclose(walls[:, 5], height)
    # the footprint is the polygon annulus: every corner between the inner apothem and the outer corner radius
    radius = np.linalg.norm(box_corners_xy(walls), axis=-1)
    assert radius.min() >= cfg.barrier_radius - 1e-9
    np.testing.assert_allclose(radius.max(), cfg.barrier_outer_corner)
    # rays: inside the ring and at every spawn corner flat, on the wall the wall top, outside flat again
    n = cfg.barrier_segments
    bearings = 2 * np.pi * (np.arange(n) + 0.37) / n
    r_mid = cfg.barrier_radius + 0.5 * cfg.barrier_thickness
    on_wall = np.column_stack([r_mid * np.cos(bearings), r_mid * np.sin(bearings)])
    spawn_corners = cfg.spawn_half_extent * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    outside = 1.05 * cfg.barrier_outer_corner * on_wall / r_mid
    np.testing.assert_allclose(top_heights(mesh, on_wall), height, atol=1e-9)
    np.testing.assert_allclose(top_heights(mesh, np.vstack([spawn_corners, outside])), 0.0, atol=1e-9)


def test_tile_generators_stand_on_a_ground_slab():
    cfg = TerrainCfg()
    for generator in (flat_tile, barrier_tile, boxes_tile, eval_box_tile):
        mesh = generator(cfg, 1.0, np.random.default_rng(0))
        assert isinstance(mesh, trimesh.Trimesh)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        np.testing.assert_allclose(mesh.bounds[:, :2], [[-4.0, -4.0], [4.0, 4.0]])
        assert mesh.bounds[0, 2] == -cfg.ground_thickness
    # the slab's top is exactly z = 0 between obstacles
    flat = flat_tile(cfg, 1.0, np.random.default_rng(0))
    xy = np.random.default_rng(2).uniform(-3.9, 3.9, (50, 2))
    np.testing.assert_array_equal(top_heights(flat, xy), 0.0)
    np.testing.assert_allclose(flat.volume, 8.0 * 8.0 * cfg.ground_thickness)


def test_build_is_deterministic_by_seed():
    cfg = TerrainCfg(kind="mixed", **SMALL)
    a, b = build_terrain(cfg), build_terrain(cfg)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    c = build_terrain(replace(cfg, seed=1))
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)
    # the tile generator with the tile's generator reproduces the tile inside the grid
    tile = boxes_tile(cfg, float(a.tile_difficulty[2, 1]), tile_rng(cfg, 2, 1))
    in_tile = np.all(a.box_tile == [2, 1], axis=1)
    boxes = a.boxes[in_tile].astype(np.float64)
    boxes[:, 0:2] -= a.tile_origins[2, 1, 0:2]
    tile_tops = tile.vertices[tile.vertices[:, 2] > 0]
    np.testing.assert_allclose(np.sort(tile_tops[:, 2]), np.sort(np.repeat(boxes[:, 5], 4)), atol=1e-6)


@pytest.mark.parametrize("kind", ["flat", "barrier", "boxes", "mixed"])
def test_grid_layout(kind):
    cfg = TerrainCfg(kind=kind, **SMALL)
    terrain = build_terrain(cfg)
    assert terrain.tile_origins.shape == (3, 2, 3) and terrain.tile_origins.dtype == np.float32
    expected_x = (np.arange(3) - 1.0) * 8.0
    expected_y = (np.arange(2) - 0.5) * 8.0
    np.testing.assert_array_equal(terrain.tile_origins[..., 0], np.repeat(expected_x[:, None], 2, 1))
    np.testing.assert_array_equal(terrain.tile_origins[..., 1], np.repeat(expected_y[None, :], 3, 0))
    np.testing.assert_array_equal(terrain.tile_origins[..., 2], 0.0)
    np.testing.assert_allclose(terrain.tile_difficulty, [[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]])
    assert terrain.bounds == ((-14.0, -10.0), (14.0, 10.0))
    np.testing.assert_allclose(terrain.mesh.bounds[:, :2], [[-14.0, -10.0], [14.0, 10.0]])
    expected_kinds = {"mixed": ["barrier", "boxes"]}.get(kind, [kind, kind])
    assert terrain.tile_kind == expected_kinds
    assert terrain.vertices.dtype == np.float32 and terrain.faces.dtype == np.int32
    assert terrain.faces.shape[1] == 3 and terrain.faces.max() < len(terrain.vertices)
    assert terrain.mesh.is_watertight and terrain.mesh.is_winding_consistent
    assert terrain.boxes.shape[1] == 7 and terrain.box_tile.shape == (len(terrain.boxes), 2)
    # every box inside its own tile, and no taller than its row allows
    corners = box_corners_xy(terrain.boxes.astype(np.float64))
    origin = terrain.tile_origins[terrain.box_tile[:, 0], terrain.box_tile[:, 1], None, 0:2]
    assert np.all(np.abs(corners - origin) <= 4.0 + 1e-5)
    row_d = terrain.tile_difficulty[terrain.box_tile[:, 0], terrain.box_tile[:, 1]]
    assert np.all(terrain.boxes[:, 5] <= row_d * 0.2 + 1e-6)
    if kind == "flat":
        assert len(terrain.boxes) == 0 and terrain.max_height == 0.0
    else:
        assert set(terrain.box_tile[:, 0]) == {1, 2}  # row 0 (d = 0) is flat
        assert terrain.max_height > 0.05


def test_barrier_heights_per_row():
    terrain = build_terrain(TerrainCfg(kind="barrier", rows=5, cols=1))
    for r, d in enumerate(terrain.tile_difficulty[:, 0]):
        walls = terrain.boxes[terrain.box_tile[:, 0] == r]
        assert len(walls) == (0 if r == 0 else 16)
        np.testing.assert_allclose(walls[:, 5], d * 0.2, rtol=1e-6)


def test_eval_box_terrain():
    terrain = build_terrain(make_terrain_cfg("eval_box"))
    assert (terrain.rows, terrain.cols) == (1, 1)
    np.testing.assert_array_equal(terrain.tile_origins, np.zeros((1, 1, 3)))
    np.testing.assert_allclose(terrain.boxes, [[0.0, 0.0, 0.1, 1.4, 1.4, 0.2, 0.0]], atol=1e-7)
    # volume: ground slab (8 + 2 * 5)^2 x 0.5 plus the 1.4 x 1.4 x 0.2 box
    np.testing.assert_allclose(terrain.mesh.volume, 18.0**2 * 0.5 + 1.4 * 1.4 * 0.2)
    xy = np.array([[0.0, 0.0], [0.69, -0.69], [0.71, 0.0], [-2.0, 1.0], [8.9, 8.9]])
    np.testing.assert_allclose(top_heights(terrain.mesh, xy), [0.2, 0.2, 0.0, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(terrain.height_at(xy), [0.2, 0.2, 0.0, 0.0, 0.0], atol=1e-7)


def test_height_at_matches_mesh_rays():
    terrain = build_terrain(TerrainCfg(kind="mixed", **SMALL))
    xy = np.random.default_rng(3).uniform(-13.5, 13.5, (300, 2)) * [1.0, 9.5 / 13.5]
    np.testing.assert_allclose(terrain.height_at(xy), top_heights(terrain.mesh, xy), atol=1e-5)


def test_curriculum_update_hand_cases():
    rows = 5
    row = np.array([2, 2, 2, 2, 2, 4, 0, 0, 4])
    dist = np.array([0.1, 3.0, 1.0, 0.25, 2.0, 0.0, 5.0, 0.1, 2.5])
    expected = [3, 1, 2, 2, 2, 4, 0, 1, 3]  # up, down, stay, stay (not < 0.25), stay (not > 2), clamp top/bottom
    np.testing.assert_array_equal(curriculum_update(row, dist, rows, up_distance=0.25), expected)
    assert curriculum_update(0, 0.0, 1, up_distance=0.25) == 0
    with pytest.raises(ValueError, match="rows"):
        curriculum_update(row, dist, 0, up_distance=0.25)


def test_random_boxes_rejects_bad_difficulty():
    with pytest.raises(ValueError, match="difficulty"):
        random_boxes(TerrainCfg(), 1.5, np.random.default_rng(0))
    assert math.isclose(TerrainCfg().barrier_outer_corner, 3.3 / math.cos(math.pi / 16))


def test_env_cfg_sets_the_box_heights_of_the_terrain_it_builds():
    """The run's config carries the terrain's box heights: the evaluation box (0.18 m, the paper's hardware) and the
    random boxes' maximum (0.245 m, the original implementation's); None keeps the terrain's 0.2 m."""
    from dominic_newton.env_cfg import LocalNavEnvCfg

    eval_box = build_terrain(LocalNavEnvCfg(terrain="eval_box", terrain_eval_box_height=0.18).terrain_cfg())
    np.testing.assert_allclose(eval_box.boxes[:, 5], [0.18], atol=1e-7)
    assert build_terrain(LocalNavEnvCfg(terrain="eval_box").terrain_cfg()).boxes[0, 5] == pytest.approx(0.2)
    hardest = dict(terrain="boxes", terrain_rows=1, terrain_cols=3)  # a single row has difficulty 1
    paper = build_terrain(LocalNavEnvCfg(**hardest).terrain_cfg()).boxes[:, 5]
    original = build_terrain(LocalNavEnvCfg(**hardest, terrain_box_height_max=0.245).terrain_cfg()).boxes[:, 5]
    assert paper.max() <= 0.2 and original.max() <= 0.245 and original.max() > 0.2
    # one seed draws one layout: every box keeps its place and scales its height by 0.245 / 0.2 (boxes under 1 mm
    # are dropped, so one scaled down below that is missing from the paper's)
    scaled = original * 0.2 / 0.245
    np.testing.assert_allclose(scaled[scaled >= MIN_BOX_HEIGHT], paper, rtol=1e-6)
