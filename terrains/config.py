"""Terrain configuration: one kw-only dataclass, validated on construction.

Units are SI (metres, radians). The terrain is a grid of square tiles, rows by difficulty and columns by tile type,
surrounded by a flat border; every surface is built from axis-aligned or yawed boxes standing on a ground slab whose
top is z = 0 (see ``terrains/tiles.py`` and ``terrains/grid.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

TERRAIN_KINDS = ("dominic", "flat", "barrier", "boxes", "mixed", "eval_box")
"""Allowed values of :attr:`TerrainCfg.kind`."""

TILE_KINDS = ("flat", "barrier", "boxes", "ring", "box_field", "eval_box")
"""Kinds of a single tile (``"mixed"`` is a grid of ``"barrier"`` and ``"boxes"`` columns, ``"dominic"`` one of
``"ring"`` and ``"box_field"`` columns)."""


def _fail(name: str, value: object, allowed: str) -> None:
    raise ValueError(f"TerrainCfg.{name} = {value!r} is invalid: allowed {allowed}")


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True, kw_only=True)
class TerrainCfg:
    """Procedural terrain of ``rows x cols`` tiles plus a flat border (docs/method.md, "Terrain and curriculum")."""

    kind: str = "boxes"
    """Terrain type, one of :data:`TERRAIN_KINDS`. ``"dominic"``: the authors' training terrain (docs/method.md,
    "Terrain and curriculum"): the first half of the columns are ring tiles (a square ring of 1 m-wide platforms
    around the tile centre, ``ring_*``), the second half box-field tiles (``box_field_count`` square boxes of one
    height per tile, ``box_field_height_max``); ``"flat"``: flat tiles; ``"barrier"``: every tile has a ring of walls
    around its centre; ``"boxes"``: random boxes; ``"mixed"``: columns alternate barrier (even column index) and boxes
    (odd); ``"eval_box"``: the paper's evaluation obstacle, one ``eval_box_size`` square box at each tile centre (with
    ``rows = cols = 1``, see :func:`make_terrain_cfg`, exactly one box centred at the world origin)."""

    rows: int = 20
    """Number of tile rows = difficulty levels (>= 1). Row r has difficulty d = r / (rows - 1) in [0, 1]; a single row
    has d = 1 (the hardest setting). Rows run along world x."""

    cols: int = 5
    """Number of tile columns (>= 1), the tile types of ``"mixed"``. Columns run along world y."""

    tile_size: float = 8.0
    """Side length of a square tile [m] (> 0)."""

    border: float = 5.0
    """Width of the flat border around the tile grid [m] (>= 0)."""

    ground_thickness: float = 0.5
    """Thickness of the ground slab under the terrain [m] (> 0): its top is z = 0, its bottom z = -ground_thickness."""

    barrier_height_max: float = 0.2
    """Wall height of the barrier ring in the hardest row [m] (>= 0); row difficulty d gives height d * max."""

    barrier_radius: float = 3.0
    """Inner radius (apothem of the regular polygon) of the barrier ring [m]. Must exceed the spawn square's
    half-diagonal ``sqrt(2) * spawn_half_extent`` so that walls never stand under a spawn."""

    barrier_thickness: float = 0.3
    """Radial thickness of the barrier walls [m] (> 0). The ring's outer corners must stay inside the tile."""

    barrier_segments: int = 16
    """Number of straight wall segments of the ring (>= 4): a regular polygon, each segment one yawed box."""

    box_size_range: tuple[float, float] = (0.8, 2.0)
    """(min, max) side length of the random boxes [m], each side drawn U[min, max] on its own (0 < min <= max <=
    tile_size)."""

    box_height_range: tuple[float, float] = (0.0, 0.2)
    """(lo, hi) box height range [m] (0 <= lo <= hi). Difficulty scales the upper bound: a box in a tile of difficulty
    d has height U[lo, lo + d * (hi - lo)], so row 0 is flat (for lo = 0) and the hardest row draws U[lo, hi]."""

    boxes_per_tile: int = 10
    """Number of random boxes drawn per ``"boxes"`` tile (>= 0). Boxes may overlap each other (the surface is their
    union). Boxes lower than 1 mm are dropped (they are drawn all the same, so the layout does not depend on d)."""

    spawn_half_extent: float = 2.0
    """Half side of the square around each tile centre where the environment spawns robots [m] (default: xy +-2 m).
    Used to check the barrier ring clears every spawn."""

    spawn_clearance: float = 0.0
    """Half side of a square around each tile centre kept free of random boxes [m] (0 <= value < tile_size / 2).
    0 (default, as in the paper) lets boxes lie under spawns: the environment ray-casts the spawn height. A box whose
    footprint would overlap the square is redrawn (up to 64 tries, then dropped)."""

    ring_inner: float = 1.5
    """``"ring"`` tiles: distance from the tile centre to the ring's inner edge on all four sides [m] (> 0)."""

    ring_width: float = 1.0
    """``"ring"`` tiles: width of the ring's platforms [m] (> 0); the outer edge, ring_inner + ring_width, must stay
    inside the tile."""

    ring_height_max: float = 0.2
    """``"ring"`` tiles: platform height in the hardest row [m] (>= 0); row difficulty d gives d * max (0, 0.05, ...,
    0.2 m over 5 rows)."""

    box_field_count: int = 5
    """``"box_field"`` tiles: number of square boxes (>= 0), each of side U[box_size_range], its corner uniform so that
    it lies inside the tile; boxes may overlap (the surface is their union)."""

    box_field_height_max: float = 0.245
    """``"box_field"`` tiles: every box of a tile has one height, d * max, where the tile's difficulty d interleaves
    rows and columns (:func:`terrains.grid.tile_difficulty`: row r, box column k of K gives d = (r K + k) /
    (rows K - 1)), so the 50 box tiles of the 5 x 20 grid step from 0 to 0.245 m by 5 mm."""

    eval_box_size: float = 1.4
    """Side of the square evaluation box [m] (0 < value <= tile_size)."""

    eval_box_height: float = 0.2
    """Height of the evaluation box [m] (> 0; 0.18 m on the paper's hardware)."""

    seed: int = 0
    """Seed of the terrain generator (>= 0). Tile (r, c) draws from ``np.random.default_rng([seed, r, c])``."""

    def __post_init__(self) -> None:
        if self.kind not in TERRAIN_KINDS:
            _fail("kind", self.kind, f"one of {TERRAIN_KINDS}")
        for name in ("rows", "cols"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                _fail(name, value, "an integer >= 1")
        for name, low_open in (
            ("tile_size", True),
            ("border", False),
            ("ground_thickness", True),
            ("barrier_height_max", False),
            ("barrier_radius", True),
            ("barrier_thickness", True),
            ("spawn_half_extent", False),
            ("spawn_clearance", False),
            ("ring_inner", True),
            ("ring_width", True),
            ("ring_height_max", False),
            ("box_field_height_max", False),
            ("eval_box_size", True),
            ("eval_box_height", True),
        ):
            value = getattr(self, name)
            if not _is_real(value) or value < 0.0 or (low_open and value == 0.0):
                _fail(name, value, "a finite number " + ("> 0" if low_open else ">= 0"))
        if not _is_int(self.barrier_segments) or self.barrier_segments < 4:
            _fail("barrier_segments", self.barrier_segments, "an integer >= 4")
        for name in ("boxes_per_tile", "box_field_count"):
            if not _is_int(getattr(self, name)) or getattr(self, name) < 0:
                _fail(name, getattr(self, name), "an integer >= 0")
        if not _is_int(self.seed) or self.seed < 0:
            _fail("seed", self.seed, "an integer >= 0")
        half = 0.5 * self.tile_size
        lo, hi = _pair(self.box_size_range, "box_size_range")
        if not 0.0 < lo <= hi <= self.tile_size:
            _fail(
                "box_size_range", self.box_size_range, f"(min, max) with 0 < min <= max <= tile_size = {self.tile_size}"
            )
        lo, hi = _pair(self.box_height_range, "box_height_range")
        if not 0.0 <= lo <= hi:
            _fail("box_height_range", self.box_height_range, "(lo, hi) with 0 <= lo <= hi")
        if self.spawn_clearance >= half:
            _fail("spawn_clearance", self.spawn_clearance, f"0 <= value < tile_size / 2 = {half}")
        if self.eval_box_size > self.tile_size:
            _fail("eval_box_size", self.eval_box_size, f"0 < value <= tile_size = {self.tile_size}")
        if self.kind == "dominic":
            if self.cols < 2:
                _fail("cols", self.cols, "an integer >= 2 for kind 'dominic' (ring columns, then box-field columns)")
            if self.ring_inner + self.ring_width > half:
                _fail("ring_width", self.ring_width, f"a value with ring_inner + ring_width <= tile_size / 2 = {half}")
        if self.kind in ("barrier", "mixed"):
            spawn_diag = math.sqrt(2.0) * self.spawn_half_extent
            if self.barrier_radius <= spawn_diag:
                _fail(
                    "barrier_radius",
                    self.barrier_radius,
                    f"> sqrt(2) * spawn_half_extent = {spawn_diag:.4f} (walls must clear every spawn)",
                )
            corner = self.barrier_outer_corner
            if corner > half:
                _fail(
                    "barrier_thickness",
                    self.barrier_thickness,
                    f"a value with (barrier_radius + barrier_thickness) / cos(pi / barrier_segments) <= tile_size / 2 "
                    f"= {half} (the ring's outer corner is at {corner:.4f} m)",
                )

    @property
    def barrier_outer_corner(self) -> float:
        """Distance from the tile centre to the ring's outer polygon corners [m]."""
        return (self.barrier_radius + self.barrier_thickness) / math.cos(math.pi / self.barrier_segments)


def _pair(value: object, name: str) -> tuple[float, float]:
    if not isinstance(value, (tuple, list)) or len(value) != 2 or not all(_is_real(v) for v in value):
        _fail(name, value, "a pair of finite numbers (min, max)")
    return float(value[0]), float(value[1])


def make_terrain_cfg(kind: str, **overrides: object) -> TerrainCfg:
    """The preset terrain of a kind: ``"flat"`` and ``"eval_box"`` as one tile (``rows = cols = 1``), ``"dominic"`` as
    the authors' 5 difficulty rows x 20 columns (10 ring, 10 box-field), ``"barrier"``, ``"boxes"`` and ``"mixed"`` as
    20 rows x 5 columns; keyword ``overrides`` replace any field afterwards."""
    base = TerrainCfg(kind=kind)
    if kind in ("flat", "eval_box"):
        base = replace(base, rows=1, cols=1)
    elif kind == "dominic":
        base = replace(base, rows=5, cols=20)
    return replace(base, **overrides) if overrides else base
