"""Solo12Cfg.terrain_collision: the height field sampled from the trimesh against the trimesh itself, on Warp's CPU
device with the real simulation (the evaluation box: one 1.4 m x 1.4 m x 0.2 m box on flat ground)."""

import numpy as np
import pytest
import torch

from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.robot import Solo12Cfg

# worlds 0 and 1 on the box top, 2 and 3 on the ground beside it
SPAWN_XY = [(0.0, 0.0), (0.3, -0.25), (2.5, 0.0), (-2.0, 1.5)]
ON_BOX = np.array([True, True, False, False])


def stand(terrain_collision: str):
    """An env on the evaluation box and each world's base height [m] after 1 s standing in the default pose."""
    robot = Solo12Cfg(terrain_collision=terrain_collision, heightfield_resolution=0.02)
    cfg = LocalNavEnvCfg(
        num_envs=len(SPAWN_XY),
        terrain="eval_box",
        robot=robot,
        observation_noise=False,
        push_interval_s=0.0,
        random_episode_start=False,
    )
    env = LocalNavEnv(cfg, device="cpu")
    n = env.num_envs
    pos = torch.zeros(n, 3)
    pos[:, :2] = torch.tensor(SPAWN_XY)
    pos[:, 2] = torch.from_numpy(env.terrain.height_at(pos[:, :2].numpy())).float() + robot.spawn_height
    env.reset_to(pos, torch.zeros(n), torch.tensor([[3.0, 0.0, 0.25]]).repeat(n, 1), torch.zeros(n))
    ended = torch.zeros(n, dtype=torch.bool)
    for _ in range(50):
        _, _, dones, _ = env.step(torch.zeros(n, 12))
        ended |= dones
    assert not ended.any(), f"{terrain_collision}: a standing robot fell"
    return env, env.base_pos_w[:, 2].numpy().copy()


@pytest.fixture(scope="module")
def standing():
    return {kind: stand(kind) for kind in ("mesh", "heightfield")}


def node_heights(env):
    """The height field's node heights [nrow, ncol] [m] (rows along y, columns along x), the trimesh's heights at the
    same points, and the nodes farther than 3 cm from every box edge and from the terrain's outline."""
    hf = env.sim.heightfield
    (xmin, ymin), (xmax, ymax) = env.terrain.bounds
    gx, gy = np.meshgrid(np.linspace(xmin, xmax, hf.ncol), np.linspace(ymin, ymax, hf.nrow))
    expected = env.terrain.height_at(np.stack([gx, gy], -1))
    clear = (gx > xmin + 0.03) & (gx < xmax - 0.03) & (gy > ymin + 0.03) & (gy < ymax - 0.03)
    for cx, cy, _, sx, sy, _, yaw in env.terrain.boxes:
        assert yaw == 0.0  # random and evaluation boxes are axis-aligned
        clear &= (np.abs(np.abs(gx - cx) - 0.5 * sx) > 0.03) | (np.abs(gy - cy) > 0.5 * sy + 0.03)
        clear &= (np.abs(np.abs(gy - cy) - 0.5 * sy) > 0.03) | (np.abs(gx - cx) > 0.5 * sx + 0.03)
    return hf.min_z + hf.data * (hf.max_z - hf.min_z), expected, clear


def test_height_field_nodes_are_the_trimesh_heights_away_from_box_edges(standing):
    env, _ = standing["heightfield"]
    assert standing["mesh"][0].sim.heightfield is None
    hf = env.sim.heightfield
    assert 2 * hf.hx / (hf.ncol - 1) == pytest.approx(0.02, rel=1e-3)
    heights, expected, clear = node_heights(env)
    np.testing.assert_allclose(heights[clear], expected[clear], atol=1e-5)
    # both levels are there: the box top (70 x 70 nodes) and the ground
    assert np.isclose(heights[clear], 0.2, atol=1e-5).sum() > 60 * 60 and np.isclose(heights[clear], 0.0).any()


def test_height_field_of_random_boxes_on_an_oblong_grid():
    robot = Solo12Cfg(terrain_collision="heightfield", heightfield_resolution=0.05)
    cfg = LocalNavEnvCfg(num_envs=1, terrain="boxes", terrain_rows=1, terrain_cols=2, robot=robot)
    env = LocalNavEnv(cfg, device="cpu")
    heights, expected, clear = node_heights(env)
    assert heights.shape == (int(round(26.0 / 0.05)) + 1, int(round(18.0 / 0.05)) + 1)  # y: 2 tiles + border
    np.testing.assert_allclose(heights[clear], expected[clear], atol=1e-5)
    assert clear.mean() > 0.8 and len(np.unique(expected[clear].round(4))) > 5  # several box tops, not one level


@pytest.mark.parametrize("kind", ["mesh", "heightfield"])
def test_robot_stands_on_the_box_top_as_on_the_ground(standing, kind):
    _, z = standing[kind]
    # on the box the base stands as high above the box top as it stands above the ground beside it (the standing pose
    # still sways by a few mm after 1 s: robots on the same flat ground differ by up to 6 mm)
    np.testing.assert_allclose(z[ON_BOX] - 0.2, z[~ON_BOX].mean(), atol=0.01)
    assert np.all((z[~ON_BOX] > 0.15) & (z[~ON_BOX] < 0.3)), z


def test_both_representations_stand_at_the_same_height(standing):
    np.testing.assert_allclose(standing["heightfield"][1], standing["mesh"][1], atol=0.01)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (
            dict(terrain_collision="boxes"),
            "--env.robot.terrain-collision: got 'boxes', allowed: one of 'mesh', 'heightfield'",
        ),
        (
            dict(terrain_collision=None),
            "--env.robot.terrain-collision: got None, allowed: one of 'mesh', 'heightfield'",
        ),
        (
            dict(heightfield_resolution=0.0),
            "--env.robot.heightfield-resolution: got 0.0, allowed: a number in [0.005, 0.5]",
        ),
        (
            dict(heightfield_resolution=0.6),
            "--env.robot.heightfield-resolution: got 0.6, allowed: a number in [0.005, 0.5]",
        ),
        (dict(heightfield_resolution="0.02"), "--env.robot.heightfield-resolution: got '0.02', allowed: a number in"),
    ],
)
def test_terrain_collision_fields_are_validated(value, message):
    with pytest.raises(ValueError) as err:
        Solo12Cfg(**value)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)
