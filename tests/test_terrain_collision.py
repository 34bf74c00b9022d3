"""SimCfg.terrain_collision: the height field sampled from the trimesh and the box primitives the trimesh is built
from, against the trimesh itself, on Warp's CPU device with the real simulation (the evaluation box: one 1.4 m x 1.4 m
x 0.2 m box on flat ground; the box and barrier tiles at their hardest)."""

import mujoco_warp
import newton
import numpy as np
import pytest
import torch

from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.evaluation import rotate_by_quat_xyzw
from dominic_newton.metrics import EpisodeStats
from dominic_newton.sim_cfg import SimCfg
from dominic_newton.terrains import box_geometry

# worlds 0 and 1 on the box top, 2 and 3 on the ground beside it
SPAWN_XY = [(0.0, 0.0), (0.3, -0.25), (2.5, 0.0), (-2.0, 1.5)]
ON_BOX = np.array([True, True, False, False])


def stand(terrain_collision: str):
    """An env on the evaluation box and each world's base height [m] after 1 s standing in the default pose."""
    cfg = LocalNavEnvCfg(
        num_envs=len(SPAWN_XY),
        terrain="eval_box",
        sim=SimCfg(terrain_collision=terrain_collision, heightfield_resolution=0.02),
        observation_noise=False,
        push_interval_s=0.0,
        random_episode_start=False,
    )
    env = LocalNavEnv(cfg, device="cpu")
    n = env.num_envs
    pos = torch.zeros(n, 3)
    pos[:, :2] = torch.tensor(SPAWN_XY)
    pos[:, 2] = torch.from_numpy(env.terrain.height_at(pos[:, :2].numpy())).float() + cfg.robot.spawn_height
    env.reset_to(pos, torch.zeros(n), torch.tensor([[3.0, 0.0, 0.25]]).repeat(n, 1), torch.zeros(n))
    ended = torch.zeros(n, dtype=torch.bool)
    for _ in range(50):
        _, _, dones, info = env.step(torch.zeros(n, 12))
        ended |= dones
        assert not info["contact_overflow"].any(), f"{terrain_collision}: a standing robot's contacts overflowed"
    assert not ended.any(), f"{terrain_collision}: a standing robot fell"
    return env, env.base_pos_w[:, 2].numpy().copy()


@pytest.fixture(scope="module")
def standing():
    return {kind: stand(kind) for kind in ("mesh", "heightfield", "boxes")}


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
    sim = SimCfg(terrain_collision="heightfield", heightfield_resolution=0.05)
    cfg = LocalNavEnvCfg(num_envs=1, terrain="boxes", terrain_rows=1, terrain_cols=2, sim=sim)
    env = LocalNavEnv(cfg, device="cpu")
    heights, expected, clear = node_heights(env)
    assert heights.shape == (int(round(26.0 / 0.05)) + 1, int(round(18.0 / 0.05)) + 1)  # y: 2 tiles + border
    np.testing.assert_allclose(heights[clear], expected[clear], atol=1e-5)
    assert clear.mean() > 0.8 and len(np.unique(expected[clear].round(4))) > 5  # several box tops, not one level


@pytest.mark.parametrize("kind", ["mesh", "heightfield", "boxes"])
def test_robot_stands_on_the_box_top_as_on_the_ground(standing, kind):
    _, z = standing[kind]
    # on the box the base stands as high above the box top as it stands above the ground beside it (the standing pose
    # still sways by a few mm after 1 s: robots on the same flat ground differ by up to 6 mm)
    np.testing.assert_allclose(z[ON_BOX] - 0.2, z[~ON_BOX].mean(), atol=0.01)
    assert np.all((z[~ON_BOX] > 0.15) & (z[~ON_BOX] < 0.3)), z


@pytest.mark.parametrize("kind", ["heightfield", "boxes"])
def test_every_representation_stands_at_the_mesh_height(standing, kind):
    np.testing.assert_allclose(standing[kind][1], standing["mesh"][1], atol=0.01)


def test_box_primitives_are_the_trimesh_boxes():
    """On the mixed grid (random boxes, and barrier walls yawed to 16 bearings) the static shapes are a plane over the
    terrain's extent at z = 0 and one box per row of ``terrain.boxes``, in order, whose corners are the trimesh's box
    vertices: the collision boxes and the mesh come from the same list."""
    sim = SimCfg(terrain_collision="boxes")
    cfg = LocalNavEnvCfg(num_envs=2, terrain="mixed", terrain_rows=2, terrain_cols=2, sim=sim)
    env = LocalNavEnv(cfg, device="cpu")
    m, t, shapes = env.sim.model, env.terrain, np.array(env.sim.terrain_shapes)
    assert len(t.boxes) > 20 and np.any(t.boxes[:, 6] != 0.0)  # yawed walls are among them
    kinds = m.shape_type.numpy()[shapes]
    assert len(shapes) == len(t.boxes) + 1
    assert kinds[0] == newton.GeoType.PLANE and np.all(kinds[1:] == newton.GeoType.BOX)
    assert np.all(m.shape_body.numpy()[shapes] == -1) and np.all(m.shape_world.numpy()[shapes] == -1)
    # every other shape is a robot's: the terrain is nothing else
    assert m.shape_count - len(shapes) == cfg.num_envs * env.sim.shapes_per_world
    xform, scale = m.shape_transform.numpy()[shapes], m.shape_scale.numpy()[shapes]
    (xmin, ymin), (xmax, ymax) = t.bounds
    np.testing.assert_allclose(xform[0], [(xmin + xmax) / 2, (ymin + ymax) / 2, 0, 0, 0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(scale[0, :2], [xmax - xmin, ymax - ymin])
    # box corners p = x + R(q) (+-hx, +-hy, +-hz) against the trimesh's (its vertices after the slab's, 8 per box)
    signs = np.array([[(i & 1), (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64) * 2.0 - 1.0
    local = signs[None] * scale[1:, None, :]
    corners = xform[1:, None, :3] + rotate_by_quat_xyzw(xform[1:, None, 3:], local)
    mesh_corners = t.vertices[len(t.vertices) - 8 * len(t.boxes) :].reshape(-1, 8, 3)
    np.testing.assert_allclose(corners, mesh_corners, atol=2e-5)
    np.testing.assert_allclose(mesh_corners, box_geometry(t.boxes)[0].reshape(-1, 8, 3), atol=2e-5)


def random_steps(sim: SimCfg, terrain_cols: int):
    """40 steps of the same random actions (0.5 standard deviations) in 8 worlds on one row of the hardest box tiles
    (world w on column w % terrain_cols, for the whole run): the env and each step's contact count, rewards [8, 3] and
    base positions."""
    cfg = LocalNavEnvCfg(
        num_envs=8,
        terrain="boxes",
        terrain_rows=1,
        terrain_cols=terrain_cols,
        curriculum_finish="clamp",
        sim=sim,
        observation_noise=False,
        push_interval_s=0.0,
        seed=1,
    )
    env = LocalNavEnv(cfg, device="cpu")
    env.reset()
    gen = torch.Generator().manual_seed(0)
    steps = []
    for _ in range(40):
        _, rewards, _, info = env.step(0.5 * torch.randn(8, 12, generator=gen))
        assert not info["contact_overflow"].any(), f"{sim}: contacts dropped at the default capacity"
        contacts = int(env.sim.contacts.rigid_contact_count.numpy()[0])
        steps.append((contacts, rewards.numpy().copy(), env.base_pos_w.numpy().copy()))
    return env, steps


def assert_same_steps(a, b) -> None:
    """Two ``random_steps`` rollouts step alike: each step's contact count, rewards and base positions to the bit."""
    for (c_a, r_a, x_a), (c_b, r_b, x_b) in zip(a, b, strict=True):
        assert c_a == c_b
        np.testing.assert_array_equal(r_a, r_b)
        np.testing.assert_array_equal(x_a, x_b)


@pytest.fixture(scope="module")
def rollouts():
    """Each representation's contact count and reward-group sums over ``random_steps`` on 2 columns (3 of the robots
    end up on a box)."""
    out = {}
    for kind in ("mesh", "boxes"):
        env, steps = random_steps(SimCfg(terrain_collision=kind), terrain_cols=2)
        on_box = env.terrain.height_at(env.base_pos_w[:, :2].numpy()) > 0.0
        out[kind] = sum(c for c, _, _ in steps), sum(r.sum(axis=0) for _, r, _ in steps), on_box
    return out


def test_boxes_earn_the_mesh_rewards(rollouts):
    _, mesh, on_box = rollouts["mesh"]
    _, boxes, _ = rollouts["boxes"]
    assert on_box.sum() >= 2  # the boxes are in play, not only the ground
    np.testing.assert_allclose(boxes, mesh, rtol=0.01)  # the 1 % on each group


def test_boxes_give_about_the_mesh_contacts(rollouts):
    # the primitives' manifolds differ from the mesh's reduced triangle contacts (a capsule lying on the ground plane
    # keeps both end points, a foot on a box edge one contact where the mesh gives one per face: +8 % here, +4 % over
    # 256 worlds, benchmarks/contact_counts.py), but not by the height field's multiples
    assert rollouts["boxes"][0] == pytest.approx(rollouts["mesh"][0], rel=0.15)


def test_box_pairs_near_the_world_column_give_every_box_pairs_contacts():
    """box_pair_columns = 1 pairs each world's 13 colliders with the ground plane and the boxes of its own column and
    the next one either side, and nothing else; over the same rollout the contacts, rewards and base positions are
    those of the pairs with every box, to the bit (robots on boxes, in the columns at the edge and in the middle)."""
    near, near_steps = random_steps(SimCfg(terrain_collision="boxes", box_pair_columns=1), terrain_cols=4)
    every, every_steps = random_steps(SimCfg(terrain_collision="boxes", box_pair_columns=None), terrain_cols=4)
    t, sim = near.terrain, near.sim
    box_col = t.box_tile[:, 1]
    world_col = np.arange(8) % 4
    shape_world = sim.model.shape_world.numpy()
    shape_box = np.full(sim.model.shape_count, -1)
    shape_box[sim.terrain_shapes[1:]] = np.arange(len(t.boxes))
    pairs = sim.collision.shape_pairs_filtered.numpy().reshape(-1, 2)
    world = shape_world[pairs].max(axis=1)
    box = shape_box[pairs].max(axis=1)
    plane = (pairs == sim.terrain_shapes[0]).any(axis=1)
    assert np.all(plane | (box >= 0))  # a collider with the plane or a box, nothing else
    for w in range(8):
        near_boxes = np.flatnonzero(np.abs(box_col - world_col[w]) <= 1)
        assert len(near_boxes) < len(t.boxes)  # every world, at the edge or in the middle, leaves boxes out
        assert np.sum(plane & (world == w)) == 13
        assert sorted(box[~plane & (world == w)]) == sorted(np.repeat(near_boxes, 13))
    assert len(pairs) < len(every.sim.collision.shape_pairs_filtered)
    on_box = t.height_at(near.base_pos_w[:, :2].numpy()) > 0.0
    assert on_box.sum() >= 2
    assert_same_steps(near_steps, every_steps)


def test_the_triangle_pair_buffer_sized_per_collider_keeps_newtons_contacts():
    """--env.sim.triangle-pairs-per-collider 2 (208 pairs for 8 worlds, where Newton's estimate keeps 1 M) gives
    the contacts, rewards and base positions of Newton's estimate to the bit on the hardest box tiles; 1 is too
    few and loses contacts, so the flag is what sizes the buffer."""
    _, estimate = random_steps(SimCfg(terrain_collision="mesh"), terrain_cols=2)
    _, two = random_steps(SimCfg(terrain_collision="mesh", triangle_pairs_per_collider=2), terrain_cols=2)
    _, one = random_steps(SimCfg(terrain_collision="mesh", triangle_pairs_per_collider=1), terrain_cols=2)
    assert_same_steps(two, estimate)
    assert sum(c for c, _, _ in one) < sum(c for c, _, _ in estimate)


def test_the_boxes_need_no_triangle_pair_estimate():
    """The box path skips Newton's triangle-pair estimate (0.8 s of start-up at 4096 worlds, and a warning of half a
    GB there): one pair per collider and world, and it steps as with Newton's 128 per collider, the contacts, rewards
    and base positions to the bit (Newton routes none of the boxes' pairs through that buffer)."""
    env, default = random_steps(SimCfg(terrain_collision="boxes"), terrain_cols=2)
    assert env.sim.collision.narrow_phase.max_triangle_pairs == 13 * 8
    _, generous = random_steps(SimCfg(terrain_collision="boxes", triangle_pairs_per_collider=128), terrain_cols=2)
    assert_same_steps(default, generous)


@pytest.mark.parametrize(
    ("sim", "bit"),
    [
        # 4 worlds of 4 feet on the ground: 16 contacts against 4 x 2 in both buffers
        (SimCfg(contacts_per_world=2), newton.solvers.SolverMuJoCo.OverflowBits.SOLVER_NCONMAX),
        # 4 feet x 4 pyramid rows against 8 rows
        (SimCfg(constraints_per_world=8), mujoco_warp.OverflowType.NEFC),
    ],
)
def test_a_capacity_too_small_is_reported_not_silent(sim, bit):
    """Robots standing on flat ground with a buffer too small for their feet: every world says so
    (``info["contact_overflow"]``, ``Solo12Sim.overflow``'s bit) and the metrics count it (``contact_overflows``)."""
    cfg = LocalNavEnvCfg(
        num_envs=4, terrain="flat", sim=sim, observation_noise=False, push_interval_s=0.0, random_episode_start=False
    )
    env = LocalNavEnv(cfg, device="cpu")
    env.reset()
    stats = EpisodeStats(3, len(env.reward_term_names), reach_radius=cfg.reach_radius, device=torch.device("cpu"))
    ep_return = torch.zeros(4, 3)
    flagged, bits, world_steps = torch.zeros(4, dtype=torch.bool), np.zeros(4, np.int32), 0
    for _ in range(25):
        _, rewards, dones, info = env.step(torch.zeros(4, 12))
        stats.add(ep_return, rewards, dones, torch.zeros(4, dtype=torch.bool), info)
        flagged |= info["contact_overflow"]
        world_steps += int(info["contact_overflow"].sum())
        bits |= env.sim.overflow.numpy()
    assert flagged.all() and np.all(bits & int(bit))
    assert stats.overflows.item() == world_steps


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (
            dict(contacts_per_world=0),
            "--env.sim.contacts-per-world: got 0, allowed: an integer in [1, 4096] (or None)",
        ),
        (
            dict(ls_iterations=0),
            "--env.sim.ls-iterations: got 0, allowed: an integer in [1, 1000]",
        ),
        (
            dict(box_pair_columns=-1),
            "--env.sim.box-pair-columns: got -1, allowed: an integer in [0, 1000] (or None)",
        ),
        (
            dict(terrain_collision="plane"),
            "--env.sim.terrain-collision: got 'plane', allowed: one of 'mesh', 'heightfield', 'boxes'",
        ),
        (
            dict(terrain_collision=None),
            "--env.sim.terrain-collision: got None, allowed: one of 'mesh', 'heightfield', 'boxes'",
        ),
        (
            dict(heightfield_resolution=0.0),
            "--env.sim.heightfield-resolution: got 0.0, allowed: a number in [0.005, 0.5]",
        ),
        (
            dict(heightfield_resolution=0.6),
            "--env.sim.heightfield-resolution: got 0.6, allowed: a number in [0.005, 0.5]",
        ),
        (dict(heightfield_resolution="0.02"), "--env.sim.heightfield-resolution: got '0.02', allowed: a number in"),
    ],
)
def test_terrain_collision_fields_are_validated(value, message):
    with pytest.raises(ValueError) as err:
        SimCfg(**value)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)
