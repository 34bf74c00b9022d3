"""Warp height scan against trimesh's own ray queries on the same terrain mesh (Warp CPU device)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from numpy_refs import quat_from_rpy
from trimesh.ray.ray_triangle import RayMeshIntersector

from dominic_newton.kernels.height_scan import (
    OFF_TERRAIN_HEIGHT,
    launch_height_scan,
    scan_offsets,
    terrain_wp_mesh,
)
from dominic_newton.terrains import TerrainCfg, build_terrain

DEVICE = "cpu"


@pytest.fixture(scope="module")
def terrain():
    wp.init()
    return build_terrain(TerrainCfg(kind="mixed", rows=3, cols=2, border=2.0, seed=4))


@pytest.fixture(scope="module")
def wp_mesh(terrain):
    return terrain_wp_mesh(terrain.vertices, terrain.faces, device=DEVICE)


def reference_scan(terrain, base_pos: np.ndarray, yaw: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """NumPy + trimesh reference: h[i, k] = (highest ray hit at p_i,xy + R_z(yaw_i) o_k, else 0) - p_i,z."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    px = base_pos[:, 0:1] + c * offsets[None, :, 0] - s * offsets[None, :, 1]
    py = base_pos[:, 1:2] + s * offsets[None, :, 0] + c * offsets[None, :, 1]
    xy = np.stack([px, py], -1).reshape(-1, 2)
    origins = np.column_stack([xy, np.full(len(xy), 5.0)])
    directions = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    loc, index_ray, _ = RayMeshIntersector(terrain.mesh).intersects_location(origins, directions, multiple_hits=True)
    top = np.full(len(xy), np.nan)
    np.fmax.at(top, index_ray, loc[:, 2])
    top = np.where(np.isnan(top), OFF_TERRAIN_HEIGHT, top)
    return top.reshape(px.shape) - base_pos[:, 2:3], xy


def run_scan(wp_mesh, base_pos, quat, offsets, *, cols=None, col_offset=0, noise_scale=0.0, seed=None, fill=0.0):
    n, k = len(base_pos), len(offsets)
    out = wp.array(np.full((n, cols or k), fill, np.float32), dtype=float, device=DEVICE)
    launch_height_scan(
        wp_mesh,
        wp.array(base_pos.astype(np.float32), dtype=wp.vec3, device=DEVICE),
        wp.array(quat.astype(np.float32), dtype=wp.quat, device=DEVICE),
        wp.array(offsets, dtype=wp.vec2, device=DEVICE),
        out,
        z_top=5.0,
        col_offset=col_offset,
        noise_scale=noise_scale,
        noise_seed=None if seed is None else wp.array([seed], dtype=wp.int32, device=DEVICE),
    )
    return out.numpy()


def test_scan_offsets_grid():
    offsets = scan_offsets()
    assert offsets.shape == (121, 2) and offsets.dtype == np.float32
    np.testing.assert_allclose(offsets.min(0), [-0.5, -0.5], atol=1e-7)
    np.testing.assert_allclose(offsets.max(0), [0.5, 0.5], atol=1e-7)
    np.testing.assert_allclose(offsets.mean(0), [0.0, 0.0], atol=1e-7)
    # x-major: point k = 11 i + j at ((i - 5) 0.1, (j - 5) 0.1)
    np.testing.assert_allclose(offsets[11 * 3 + 7], [-0.2, 0.2], atol=1e-7)
    np.testing.assert_allclose(np.diff(offsets[:11, 1]), 0.1, atol=1e-6)
    assert scan_offsets(3, 0.5).tolist() == [[-0.5, -0.5], [-0.5, 0.0], [-0.5, 0.5], [0.0, -0.5], [0.0, 0.0],
                                             [0.0, 0.5], [0.5, -0.5], [0.5, 0.0], [0.5, 0.5]]  # fmt: skip
    with pytest.raises(ValueError, match="spacing"):
        scan_offsets(11, 0.0)


def test_scan_matches_trimesh_rays(terrain, wp_mesh):
    rng = np.random.default_rng(0)
    n = 6
    (xmin, ymin), (xmax, ymax) = terrain.bounds
    base_pos = np.column_stack(
        [rng.uniform(xmin + 1, xmax - 1, n), rng.uniform(ymin + 1, ymax - 1, n), rng.uniform(0.2, 0.5, n)]
    )
    # base over the tallest rows so that most scans see boxes and walls
    base_pos[:3, 0] = rng.uniform(0.0, 12.0, 3)
    yaw, roll, pitch = rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)
    offsets = scan_offsets()
    got = run_scan(wp_mesh, base_pos, quat_from_rpy(roll, pitch, yaw), offsets)
    expected, xy = reference_scan(terrain, base_pos, yaw, offsets)
    np.testing.assert_allclose(got, expected, atol=1e-4)
    # the scan actually crossed obstacles (the test would pass on a flat terrain otherwise)
    assert np.mean(expected + base_pos[:, 2:3] > 0.01) > 0.05
    np.testing.assert_allclose(got + base_pos[:, 2:3].astype(np.float32), terrain.height_at(xy).reshape(n, -1),
                               atol=1e-4)  # fmt: skip


def test_scan_off_terrain_fallback_is_finite(terrain, wp_mesh):
    (xmin, ymin), (xmax, ymax) = terrain.bounds
    base_pos = np.array([[xmax + 10.0, 0.0, 0.3], [xmin - 0.3, ymax + 0.2, 0.4], [1e4, -1e4, -2.0]])
    quat = quat_from_rpy(np.zeros(3), np.zeros(3), np.array([0.3, -2.0, 1.0]))
    offsets = scan_offsets()
    got = run_scan(wp_mesh, base_pos, quat, offsets)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got[0], OFF_TERRAIN_HEIGHT - 0.3, atol=1e-6)
    np.testing.assert_allclose(got[2], OFF_TERRAIN_HEIGHT + 2.0, atol=1e-6)
    expected, _ = reference_scan(terrain, base_pos[1:2], np.array([-2.0]), offsets)  # half on, half off the mesh
    np.testing.assert_allclose(got[1], expected[0], atol=1e-4)


def test_scan_writes_only_its_columns(wp_mesh):
    offsets = scan_offsets(3, 0.1)
    base_pos = np.array([[0.0, 0.0, 0.4], [1.0, 2.0, 0.3]])
    quat = quat_from_rpy(np.zeros(2), np.zeros(2), np.zeros(2))
    out = run_scan(wp_mesh, base_pos, quat, offsets, cols=15, col_offset=4, fill=-7.0)
    np.testing.assert_array_equal(out[:, :4], -7.0)
    np.testing.assert_array_equal(out[:, 13:], -7.0)
    plain = run_scan(wp_mesh, base_pos, quat, offsets)
    np.testing.assert_array_equal(out[:, 4:13], plain)
    with pytest.raises(ValueError, match="out.shape"):
        run_scan(wp_mesh, base_pos, quat, offsets, cols=12, col_offset=4)


def test_scan_noise_uniform_and_seeded(wp_mesh):
    rng = np.random.default_rng(5)
    n = 40
    base_pos = np.column_stack([rng.uniform(-10, 10, n), rng.uniform(-7, 7, n), np.full(n, 0.35)])
    quat = quat_from_rpy(np.zeros(n), np.zeros(n), rng.uniform(-np.pi, np.pi, n))
    offsets = scan_offsets()
    clean = run_scan(wp_mesh, base_pos, quat, offsets)
    a = run_scan(wp_mesh, base_pos, quat, offsets, noise_scale=0.02, seed=11)
    b = run_scan(wp_mesh, base_pos, quat, offsets, noise_scale=0.02, seed=11)
    c = run_scan(wp_mesh, base_pos, quat, offsets, noise_scale=0.02, seed=12)
    np.testing.assert_array_equal(a, b)  # same seed, same noise
    noise = (a - clean).ravel()
    assert np.all(np.abs(noise) <= 0.02 + 1e-6)
    # U[-0.02, 0.02]: mean 0, std 0.02 / sqrt(3) = 0.01155 (4840 samples)
    assert abs(noise.mean()) < 1e-3 and abs(noise.std() - 0.02 / np.sqrt(3)) < 1e-3
    assert np.mean(np.abs(c - a) > 1e-5) > 0.9  # a new seed draws new noise
    with pytest.raises(ValueError, match="noise_seed"):
        run_scan(wp_mesh, base_pos, quat, offsets, noise_scale=0.02)
