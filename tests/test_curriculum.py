"""The authors' training terrain, curriculum and resets (docs/method.md, "Terrain" and "Resets"), on Warp's CPU device
with the real simulation: ring platforms and box fields, robots that finish the curriculum spread over every tile,
area-uniform targets, base-velocity reset noise, and the 3 x 3 terrain probe of the spawn and the fall test."""

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp

from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.kernels import resets as kresets
from dominic_newton.presets import paper_cfg
from dominic_newton.terrains import build_terrain, curriculum_update, make_terrain_cfg

SMALL_DOMINIC = dict(terrain="dominic", terrain_cols=4)  # 5 rows, 2 ring and 2 box-field columns


@pytest.fixture(scope="module")
def dominic_env():
    cfg = LocalNavEnvCfg(num_envs=256, **SMALL_DOMINIC, observation_noise=False, seed=3)
    return LocalNavEnv(cfg, device="cpu")


def test_dominic_terrain_is_the_authors():
    """5 rows x 20 columns: 10 ring columns with 1 m platforms 1.5-2.5 m from the tile centre, 0.05 m higher per row;
    10 box-field columns with 5 square boxes of one height per tile, (10 r + k) x 5 mm (0 to 0.245 m)."""
    t = build_terrain(make_terrain_cfg("dominic"))
    assert (t.rows, t.cols, t.start_columns) == (5, 20, 10)
    assert t.tile_kind == ["ring"] * 10 + ["box_field"] * 10
    for r in range(5):
        for c in range(20):
            boxes = t.boxes[np.all(t.box_tile == [r, c], axis=1)].astype(np.float64)
            origin = t.tile_origins[r, c, :2].astype(np.float64)
            height = 0.05 * r if c < 10 else 0.005 * (10 * r + c - 10)
            if height < 1e-3:
                assert len(boxes) == 0
                continue
            np.testing.assert_allclose(boxes[:, 5], height, rtol=1e-5)
            local = boxes[:, :2] - origin
            if c < 10:  # the ring: platforms exactly over |x| or |y| in [1.5, 2.5], both within 2.5
                assert len(boxes) == 4
                probe = np.array([[2.0, 0.0], [0.0, -2.0], [2.4, 2.4], [-1.6, 1.0], [1.4, 1.4], [0.0, 0.0], [2.6, 0.0]])
                expected = [height] * 4 + [0.0] * 3
                np.testing.assert_allclose(t.height_at(probe + origin), expected, atol=1e-6)
                np.testing.assert_allclose(np.sum(boxes[:, 3] * boxes[:, 4]), 5.0**2 - 3.0**2, rtol=1e-6)
            else:  # the box field: 5 squares of side 0.8-2.0 m inside the tile
                assert len(boxes) == 5
                np.testing.assert_array_equal(boxes[:, 3], boxes[:, 4])
                assert np.all((boxes[:, 3] >= 0.8) & (boxes[:, 3] <= 2.0))
                assert np.all(np.abs(local) + 0.5 * boxes[:, 3:4] <= 4.0 + 1e-5)
    assert t.max_height == pytest.approx(0.245)


def climb_share(kind: str, row: int, *, paths: int = 1500, seed: int = 0) -> float:
    """The share of straight spawn-to-target paths on row ``row`` (every column) that must get onto ground at least
    0.18 m above the spawn for at least 0.6 m: spawns +-2 m around the tile centre, targets 1-4 m away, uniform in
    the ring's area, the terrain read every 5 cm along the path."""
    t = build_terrain(make_terrain_cfg(kind))
    rng = np.random.default_rng(seed)
    start = t.tile_origins[row, rng.integers(0, t.cols, paths), :2].astype(np.float64)
    start += rng.uniform(-2.0, 2.0, (paths, 2))
    radius = np.sqrt(rng.uniform(1.0, 16.0, paths))
    heading = rng.uniform(-np.pi, np.pi, paths)
    step = 0.05
    along = np.arange(0.0, 4.0 + step, step)
    inside = along[None, :] <= radius[:, None]
    direction = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    points = start[:, None, :] + np.minimum(along[None, :], radius[:, None])[..., None] * direction[:, None, :]
    rise = t.height_at(points.reshape(-1, 2)).reshape(paths, -1) - t.height_at(start)[:, None]
    high = (rise >= 0.18) & inside
    run = longest = np.zeros(paths)
    for k in range(high.shape[1]):
        run = np.where(high[:, k], run + step, 0.0)
        longest = np.maximum(longest, run)
    return float(np.mean(longest >= 0.6 - 1e-9))


def test_the_authors_hardest_row_asks_for_the_climbs_the_old_terrain_let_robots_step_over():
    """On the authors' hardest row about a third of the straight paths must get onto a platform or box at least
    0.18 m high for 0.6 m or more; on the old mixed terrain's hardest row, whose 0.3 m walls are stepped over, under
    1 % (docs/method.md, Terrain)."""
    assert climb_share("dominic", row=4) > 0.2
    assert climb_share("mixed", row=19) < 0.02


def spread_reference(row, col, finished, dist, rows, *, up=0.25, down=2.0):
    """The authors' rule for the worlds it moves deterministically: (row', finished'); a finished world's row and
    column are then drawn uniformly (not reproduced here)."""
    moved = row + (dist < up) - ((dist > down) & ~(dist < up))
    finished = finished | (moved >= rows)
    return np.clip(moved, 0, rows - 1), finished


def test_curriculum_moves_rows_then_spreads_finished_robots(dominic_env):
    env = dominic_env
    n, rows, cols = env.num_envs, env.terrain.rows, env.terrain.cols
    rng = np.random.default_rng(0)
    row = rng.integers(0, rows, n).astype(np.int32)
    col = rng.integers(0, 2, n).astype(np.int32)
    finished = rng.random(n) < 0.25
    dist = rng.choice([0.1, 1.0, 3.0], n).astype(np.float32)
    done = rng.random(n) < 0.8
    env.reset()
    env.terrain_row.copy_(torch.from_numpy(row))
    env.terrain_col.copy_(torch.from_numpy(col))
    env.terrain_finished.copy_(torch.from_numpy(finished))
    with wp.ScopedDevice("cpu"):
        wp.launch(
            kresets.curriculum_kernel,
            dim=n,
            inputs=[
                wp.array(done, dtype=wp.bool),
                wp.ones(n, dtype=wp.bool),
                wp.array(dist, dtype=float),
                rows,
                cols,
                env._seed,
                env._rng_world,
                env._reset_params,
            ],
            outputs=[env._env_row, env._env_col, env._env_finished],
        )
    new_row, new_col, new_fin = env.terrain_row.numpy(), env.terrain_col.numpy(), env.terrain_finished.numpy()
    ref_row, ref_fin = spread_reference(row, col, finished, dist, rows)
    np.testing.assert_array_equal(new_fin, np.where(done, ref_fin, finished))
    staying = ~done | ~ref_fin  # an episode that did not end, or a robot still climbing: the deterministic rule
    np.testing.assert_array_equal(new_row[staying], np.where(done, ref_row, row)[staying])
    np.testing.assert_array_equal(new_col[staying], col[staying])
    np.testing.assert_array_equal(ref_row[~ref_fin], curriculum_update(row, dist, rows, up_distance=0.25)[~ref_fin])
    spread = done & ref_fin  # finished robots land on a random row and a random column of all of them
    assert spread.sum() > 40
    assert np.all((new_row[spread] >= 0) & (new_row[spread] < rows) & (new_col[spread] >= 0) & (new_col[spread] < cols))
    assert len(set(new_col[spread])) == cols and len(set(new_row[spread])) == rows
    assert np.mean(new_col[spread] >= 2) > 0.3  # box-field columns too, which no unfinished robot visits


def test_reset_spawns_as_the_authors(dominic_env):
    env = dominic_env
    env.terrain_row.fill_(2)  # 0.1 m rings (row 0, where every robot starts, is flat)
    env.terrain_col.copy_(torch.arange(env.num_envs) % 2)
    env.terrain_finished.zero_()
    env.reset()
    n = env.num_envs
    qd = env.sim.state_0.joint_qd.numpy().reshape(n, -1)
    base_vel, joint_vel = qd[:, :6], qd[:, 6:]
    assert np.all(np.abs(base_vel) <= 0.5) and base_vel.std() == pytest.approx(0.5 / np.sqrt(3), rel=0.15)
    np.testing.assert_array_equal(joint_vel, 0.0)
    # the spawn height is 0.4 m over the highest of the 3 x 3 probe points 0.1 m apart
    pos = env.base_pos_w.numpy().astype(np.float64)
    offsets = np.array([(i, j) for i in (-0.1, 0.0, 0.1) for j in (-0.1, 0.0, 0.1)])
    probes = env.terrain.height_at(pos[:, None, :2] + offsets[None])
    np.testing.assert_allclose(pos[:, 2], probes.max(axis=1) + 0.4, atol=1e-4)
    assert np.any(probes.max(axis=1) > probes.min(axis=1))  # some robots spawn over a ring's edge
    # targets uniform in the ring's area: P(r < 2.5) = (2.5^2 - 1) / (4^2 - 1) = 0.35 (0.5 if uniform in r)
    r = (env.target_pos_w[:, :2] - env.base_pos_w[:, :2]).norm(dim=1).numpy()
    assert np.all((r >= 1.0 - 1e-5) & (r <= 4.0 + 1e-5))
    assert np.mean(r < 2.5) == pytest.approx(0.35, abs=0.09)


@pytest.mark.parametrize(("probe", "falls"), [("3x3", False), ("centre", True)])
def test_fall_test_reads_the_lowest_probe_point(probe, falls):
    """A base 5 cm over the 0.2 m evaluation box, 5 cm inside its edge: the point under its centre is the box top (a
    fall, 5 cm < 10 cm), the lowest of the 3 x 3 points is the ground beside the box (no fall, 25 cm)."""
    cfg = LocalNavEnvCfg(num_envs=1, terrain="eval_box", terrain_probe=probe, push_interval_s=0.0, seed=0)
    env = LocalNavEnv(cfg, device="cpu")
    env.reset_to(torch.tensor([[0.65, 0.0, 0.25]]), torch.zeros(1), torch.tensor([[3.0, 0.0, 0.25]]), torch.zeros(1))
    _, _, dones, info = env.step(torch.zeros(1, 12))
    assert bool(dones[0]) == falls and not bool(info["time_outs"][0])


def test_paper_preset_trains_on_the_authors_terrain():
    cfg = paper_cfg()
    env = cfg.env
    assert (env.terrain, env.curriculum_finish, env.target_sampling, env.terrain_probe) == (
        "dominic",
        "spread",
        "area",
        "3x3",
    )
    assert (env.joint_vel_noise, env.base_vel_noise) == (0.0, 0.5)
    assert env.sim.terrain_collision == "boxes"  # the trimesh's box primitives: faster, in less memory
    assert cfg.schedule.expert_stop == "plateau"


def test_box_pair_culling_needs_worlds_that_keep_their_column():
    from dominic_newton.sim_cfg import SimCfg

    sim = SimCfg(terrain_collision="boxes", box_pair_columns=1)
    with pytest.raises(ValueError, match="^--env.sim.box-pair-columns: .*curriculum-finish spread"):
        LocalNavEnvCfg(terrain="dominic", sim=sim)
    assert LocalNavEnvCfg(terrain="boxes", sim=sim, curriculum_finish="clamp").sim.box_pair_columns == 1
    assert dataclasses.replace(sim, box_pair_columns=None).box_pair_columns is None


def test_a_run_takes_a_checkpoints_curriculum_only_on_the_same_terrain(tmp_path):
    """start_from (an expert, a shared warm start) puts each world on its saved row, column and finished flag, but
    only where the checkpoint trained on this run's terrain: on other tiles the saved rows mean nothing."""
    from dominic_newton.checkpoint import Checkpoint
    from dominic_newton.presets import smoke_cfg
    from dominic_newton.runner import Runner

    def runner(name, **env):
        cfg = smoke_cfg()
        cfg.run_dir = str(tmp_path / name)
        cfg.env = dataclasses.replace(cfg.env, **env)
        return Runner(cfg, display=False)

    saved = runner("saved", **SMALL_DOMINIC, num_envs=4)
    saved.env.terrain_row.copy_(torch.tensor([1, 2, 3, 4], dtype=torch.int32))
    saved.env.terrain_col.copy_(torch.tensor([0, 1, 3, 2], dtype=torch.int32))
    saved.env.terrain_finished.copy_(torch.tensor([False, False, True, True]))
    ckpt = Checkpoint.open(saved.save_compact("compact.pt"))
    same = runner("same", **SMALL_DOMINIC, num_envs=6)  # world w takes saved world w mod 4
    same.start_from(ckpt)
    assert same.env.terrain_row.tolist() == [1, 2, 3, 4, 1, 2]
    assert same.env.terrain_col.tolist() == [0, 1, 3, 2, 0, 1]
    assert same.env.terrain_finished.tolist() == [False, False, True, True, False, False]
    other = runner("other", terrain="boxes", terrain_rows=2, terrain_cols=2, num_envs=4)
    other.start_from(ckpt)
    assert other.env.terrain_row.tolist() == [0, 0, 0, 0] and not other.env.terrain_finished.any()
    assert other.iteration == same.iteration == ckpt.iteration
