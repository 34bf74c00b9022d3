"""Height scan: terrain heights on a yaw-aligned grid around each robot base, by Warp mesh ray casts.

The grid (like Rudin et al. 2022 / legged_gym) is n x n points with spacing s, centred on the base and rotated by the
base heading (yaw) only, so it stays level when the base rolls or pitches. The default 11 x 11 points at 0.1 m cover
a 1.0 x 1.0 m square (121 values, docs/method.md's observation). Point k = i n + j sits at the base-yaw-frame offset
(x_i, y_j) = ((i - (n - 1) / 2) s, (j - (n - 1) / 2) s): i runs along the heading (x, forward), j to the left (y).

Each value is a ray cast straight down from ``z_top`` (world frame) onto the terrain mesh:

    h_k = terrain_height(p_k) - z_base + noise,  p_k = p_base,xy + R_z(yaw) (x_i, y_j)

with noise ~ U[-noise_scale, noise_scale] (default 0.02 m) when noise_scale > 0. A ray that misses the mesh (a point
beyond the terrain's extent) reads :data:`OFF_TERRAIN_HEIGHT` = 0 (the ground level), never NaN or inf.

Everything runs on the device without host synchronisation, so the launch can be recorded in a CUDA graph; the noise
seed lives in a device array that the caller advances (in a kernel) between steps.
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
def heading_yaw(q: wp.quat) -> float:
    """Heading (yaw about world z) [rad] of the body orientation ``q`` (Warp order x, y, z, w):
    yaw = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))."""
    return wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))


@wp.func
def scan_point_height(mesh_id: wp.uint64, base_pos: wp.vec3, yaw: float, offset_b: wp.vec2, z_top: float) -> float:
    """Terrain height relative to the base [m] at the yaw-frame offset ``offset_b`` [m] from the base:
    terrain_height(p_xy + R_z(yaw) offset) - p_z."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    x = base_pos[0] + c * offset_b[0] - s * offset_b[1]
    y = base_pos[1] + s * offset_b[0] + c * offset_b[1]
    return terrain_height(mesh_id, x, y, z_top) - base_pos[2]


@wp.kernel
def height_scan_kernel(
    mesh_id: wp.uint64,
    base_pos_w: wp.array[wp.vec3],
    base_quat_w: wp.array[wp.quat],
    offsets_b: wp.array[wp.vec2],
    z_top: float,
    noise_scale: float,
    noise_seed: wp.array[wp.int32],
    out: wp.array2d[float],
    col_offset: int,
):
    """Launch with dim (world_count, point_count). Writes out[i, col_offset + k] = height of scan point k of world i
    relative to its base [m] (+ U[-noise_scale, noise_scale] noise drawn from seed noise_seed[0] when noise_scale > 0;
    noise_seed: int32 [>= 1], not read (may be None) when noise_scale = 0)."""
    i, k = wp.tid()
    yaw = heading_yaw(base_quat_w[i])
    h = scan_point_height(mesh_id, base_pos_w[i], yaw, offsets_b[k], z_top)
    if noise_scale > 0.0:
        state = wp.rand_init(noise_seed[0], i * offsets_b.shape[0] + k)
        h += wp.randf(state, -noise_scale, noise_scale)
    out[i, col_offset + k] = h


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


def launch_height_scan(
    mesh: wp.Mesh,
    base_pos_w: wp.array,
    base_quat_w: wp.array,
    offsets_b: wp.array,
    out: wp.array,
    *,
    z_top: float,
    col_offset: int = 0,
    noise_scale: float = 0.0,
    noise_seed: wp.array | None = None,
) -> None:
    """Launch :func:`height_scan_kernel` over all worlds and points on ``out``'s device (no host sync; capturable).

    Args:
        mesh: terrain ``wp.Mesh`` (see :func:`terrain_wp_mesh`).
        base_pos_w: wp.vec3 [N] base positions [m]; base_quat_w: wp.quat [N] base orientations (x, y, z, w).
        offsets_b: wp.vec2 [K] scan offsets [m] (see :func:`scan_offsets`).
        out: float [N, >= col_offset + K]; columns col_offset .. col_offset + K - 1 are written, the rest untouched.
        z_top: ray start height [m], above the terrain's highest point (e.g. ``Terrain.max_height + 1``).
        noise_scale: half width of the uniform noise [m] (0: none); noise_seed: int32 [>= 1] device array, required
            when noise_scale > 0 (the caller advances it between steps to draw new noise).
    """
    if out.shape[1] < col_offset + offsets_b.shape[0]:
        raise ValueError(
            f"out.shape = {out.shape} is invalid: allowed at least col_offset + K = {col_offset + offsets_b.shape[0]} "
            "columns"
        )
    if noise_scale > 0.0 and noise_seed is None:
        raise ValueError("noise_seed = None is invalid: allowed an int32 device array when noise_scale > 0")
    wp.launch(
        height_scan_kernel,
        dim=(base_pos_w.shape[0], offsets_b.shape[0]),
        inputs=[mesh.id, base_pos_w, base_quat_w, offsets_b, z_top, noise_scale, noise_seed, out, col_offset],
        device=out.device,
    )
