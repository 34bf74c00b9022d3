"""The env's height scan (``kernels.observations.scan_kernel``, the observation's 121 heights) against trimesh's own
ray queries on the same terrain mesh (Warp CPU device)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from numpy_refs import quat_from_rpy
from trimesh.ray.ray_triangle import RayMeshIntersector

from dominic_newton.kernels import observations as kobs
from dominic_newton.kernels.common import BASE_COORDS, NUM_JOINTS
from dominic_newton.kernels.height_scan import OFF_TERRAIN_HEIGHT, scan_offsets, terrain_wp_mesh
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


def run_scan(wp_mesh, base_pos, quat, *, noise_scale=0.0, seed=1, clip=100.0, fill=0.0):
    """``scan_kernel`` as the env launches it, on bases at ``base_pos`` [N, 3] with orientations ``quat`` [N, 4]
    (x, y, z, w): the whole observation [N, 171], every entry but the scan's left at ``fill``."""
    n = len(base_pos)
    joint_q = np.zeros((n, BASE_COORDS + NUM_JOINTS), np.float32)
    joint_q[:, :3], joint_q[:, 3:7] = base_pos, quat
    params = kobs.ObsParams()
    for name in kobs.ObsParams.vars:
        setattr(params, name, 0.0)
    params.noise_heights, params.obs_clip = noise_scale, clip
    obs = wp.array(np.full((n, kobs.OBS_DIM), fill, np.float32), dtype=float, device=DEVICE)
    wp.launch(
        kobs.scan_kernel,
        dim=(n, kobs.SCAN_POINTS),
        inputs=[
            wp_mesh.id,
            wp.array(joint_q, dtype=float, device=DEVICE),
            wp.array(scan_offsets(), dtype=wp.vec2, device=DEVICE),
            5.0,
            wp.array([params], dtype=kobs.ObsParams, device=DEVICE),
            wp.array([seed], dtype=wp.int32, device=DEVICE),
            wp.array(np.arange(n, dtype=np.int32), device=DEVICE),
        ],
        outputs=[obs],
        device=DEVICE,
    )
    return obs.numpy()


def scan_of(obs):
    """The height-scan block [N, 121] of observations [N, 171]."""
    return obs[:, slice(*kobs.OBS_SLICES["height_scan"])]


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
    got = scan_of(run_scan(wp_mesh, base_pos, quat_from_rpy(roll, pitch, yaw)))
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
    got = scan_of(run_scan(wp_mesh, base_pos, quat))
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got[0], OFF_TERRAIN_HEIGHT - 0.3, atol=1e-6)
    np.testing.assert_allclose(got[2], OFF_TERRAIN_HEIGHT + 2.0, atol=1e-6)
    expected, _ = reference_scan(terrain, base_pos[1:2], np.array([-2.0]), offsets)  # half on, half off the mesh
    np.testing.assert_allclose(got[1], expected[0], atol=1e-4)


def test_scan_writes_only_its_block_and_clips_it(terrain, wp_mesh):
    base_pos = np.array([[0.0, 0.0, 0.4], [1.0, 2.0, 0.3]])
    quat = quat_from_rpy(np.zeros(2), np.zeros(2), np.array([0.0, 1.0]))
    obs = run_scan(wp_mesh, base_pos, quat, fill=-7.0)
    lo, hi = kobs.OBS_SLICES["height_scan"]
    assert (lo, hi) == (33, 154)
    np.testing.assert_array_equal(obs[:, :lo], -7.0)
    np.testing.assert_array_equal(obs[:, hi:], -7.0)
    expected, _ = reference_scan(terrain, base_pos, np.array([0.0, 1.0]), scan_offsets())
    np.testing.assert_allclose(obs[:, lo:hi], expected, atol=1e-4)
    # every entry is clipped to +-obs_clip, the scan's included
    clipped = scan_of(run_scan(wp_mesh, base_pos, quat, clip=0.35))
    np.testing.assert_allclose(clipped, np.clip(expected, -0.35, 0.35), atol=1e-4)
    assert np.any(expected < -0.35)


def test_scan_noise_uniform_and_seeded(wp_mesh):
    rng = np.random.default_rng(5)
    n = 40
    base_pos = np.column_stack([rng.uniform(-10, 10, n), rng.uniform(-7, 7, n), np.full(n, 0.35)])
    quat = quat_from_rpy(np.zeros(n), np.zeros(n), rng.uniform(-np.pi, np.pi, n))
    clean = scan_of(run_scan(wp_mesh, base_pos, quat))
    a = scan_of(run_scan(wp_mesh, base_pos, quat, noise_scale=0.02, seed=11))
    b = scan_of(run_scan(wp_mesh, base_pos, quat, noise_scale=0.02, seed=11))
    c = scan_of(run_scan(wp_mesh, base_pos, quat, noise_scale=0.02, seed=12))
    np.testing.assert_array_equal(a, b)  # same seed, same noise
    noise = a - clean
    assert np.all(np.abs(noise) <= 0.02 + 1e-6)
    # U[-0.02, 0.02]: mean 0, std 0.02 / sqrt(3) = 0.01155 (4840 samples)
    assert abs(noise.mean()) < 1e-3 and abs(noise.std() - 0.02 / np.sqrt(3)) < 1e-3
    assert np.mean(np.abs(c - a) > 1e-5) > 0.9  # a new seed draws new noise
    assert np.mean(np.abs(noise[1:] - noise[:1]) > 1e-5) > 0.9  # each world its own, from its random stream
