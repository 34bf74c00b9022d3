"""Height scan: terrain heights on a yaw-aligned grid around each robot base, by Warp mesh ray casts.

The grid (like Rudin et al. 2022 / legged_gym) is n x n points with spacing s, centred on the base and rotated by the
base heading (yaw) only, so it stays level when the base rolls or pitches. The default 11 x 11 points at 0.1 m cover
a 1.0 x 1.0 m square (121 values, docs/method.md's observation). Point k = i n + j sits at the base-yaw-frame offset
(x_i, y_j) = ((i - (n - 1) / 2) s, (j - (n - 1) / 2) s): i runs along the heading (x, forward), j to the left (y).

Each value is a ray cast straight down from ``z_top`` (world frame) onto the terrain mesh:

    h_k = terrain_height(p_k) - z_base + noise,  p_k = p_base,xy + R_z(yaw) (x_i, y_j)

with noise ~ U[-noise_heights, noise_heights] (``LocalNavEnvCfg.noise_heights``, 0.02 m). A ray that misses the
mesh (a point beyond the terrain's extent) reads :data:`OFF_TERRAIN_HEIGHT` = 0 (the ground level), never NaN or inf.

The observation's scan is ``kernels.observations.scan_kernel``, which calls :func:`scan_point_height` for every
world and point, adds the noise from the observation's seed and clips; the resets read :func:`terrain_height`.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from dominic_newton.terrains.grid import OFF_TERRAIN_HEIGHT

RAY_MAX_T = 1.0e4
"""Longest ray [m]: any terrain below ``z_top`` is hit."""


@wp.func
def terrain_height(mesh_id: wp.uint64, x: float, y: float, z_top: float) -> float:
    """Height [m] of the terrain's top surface at world (x, y): the first hit of a ray cast from (x, y, z_top)
    straight down. ``z_top`` must lie above the terrain's highest point (``Terrain.max_height``). A miss returns
    OFF_TERRAIN_HEIGHT (0)."""
    query = wp.mesh_query_ray(mesh_id, wp.vec3(x, y, z_top), wp.vec3(0.0, 0.0, -1.0), RAY_MAX_T)
    if query.result:
        return z_top - query.t
    return OFF_TERRAIN_HEIGHT


@wp.func
def scan_point_height(mesh_id: wp.uint64, base_pos: wp.vec3, yaw: float, offset_b: wp.vec2, z_top: float) -> float:
    """Terrain height relative to the base [m] at the yaw-frame offset ``offset_b`` [m] from the base:
    terrain_height(p_xy + R_z(yaw) offset) - p_z."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    x = base_pos[0] + c * offset_b[0] - s * offset_b[1]
    y = base_pos[1] + s * offset_b[0] + c * offset_b[1]
    return terrain_height(mesh_id, x, y, z_top) - base_pos[2]


SCAN_POINTS_PER_SIDE = 11
"""n of the observation's grid: n x n = 121 heights (the observation's ``height_scan`` block, so the networks' input
size; docs/method.md's observation). The env, the MuJoCo comparison (``dominic_newton.sim2sim``) and the exported
controller description (``dominic_newton.export``) all read it here."""
SCAN_SPACING = 0.1
"""s of the observation's grid [m]: 11 points 0.1 m apart cover 1.0 m on each side."""


def scan_offsets(n: int = SCAN_POINTS_PER_SIDE, spacing: float = SCAN_SPACING) -> np.ndarray:
    """Scan-point offsets in the base yaw frame, float32 [n * n, 2] [m]: row k = i n + j is
    ((i - (n - 1) / 2) spacing, (j - (n - 1) / 2) spacing), x (forward) major. Default: the observation's grid."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n = {n!r} is invalid: allowed an integer >= 1")
    if not np.isfinite(spacing) or spacing <= 0.0:
        raise ValueError(f"spacing = {spacing!r} is invalid: allowed a finite number > 0")
    axis = (np.arange(n) - 0.5 * (n - 1)) * spacing
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)


def terrain_wp_mesh(vertices: np.ndarray, faces: np.ndarray, device: wp.DeviceLike = None) -> wp.Mesh:
    """A ``wp.Mesh`` of the terrain for the ray casts: ``vertices`` [V, 3] [m], ``faces`` [F, 3] int. Keep the
    returned object alive as long as its ``id`` is used (the id dangles once the mesh is garbage-collected)."""
    return wp.Mesh(
        points=wp.array(np.asarray(vertices, np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(np.asarray(faces, np.int32).ravel(), dtype=wp.int32, device=device),
    )
