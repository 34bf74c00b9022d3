"""The evaluation's math without the simulator (``dominic_newton.evaluation``): scenarios, rollouts assembled from host
arrays, outcomes, returns, psi diversity, quaternions and the summary table."""

from __future__ import annotations

import numpy as np
import pytest

from dominic_newton import evaluation as ev
from dominic_newton.terrains import build_terrain, make_terrain_cfg
from dominic_newton.terrains.geometry import BOX_SIDES


def test_discounted_return_to_go_matches_loop():
    rng = np.random.default_rng(1)
    r = rng.normal(size=(3, 2, 17, 3))
    gamma = 0.9
    got = ev.discounted_return_to_go(r, gamma)
    for t in range(17):
        want = sum(gamma ** (k - t) * r[:, :, k] for k in range(t, 17))
        np.testing.assert_allclose(got[:, :, t], want, rtol=1e-12)
    with pytest.raises(ValueError, match="gamma"):
        ev.discounted_return_to_go(r, 1.5)


def test_psi_diversity_nearest_neighbour():
    psi = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])
    div, nearest = ev.psi_diversity(psi)
    np.testing.assert_allclose(nearest, [1.0, np.sqrt(9 + 9), 1.0])
    assert div == pytest.approx((2.0 + np.sqrt(18)) / 3)
    with pytest.raises(ValueError, match="psi"):
        ev.psi_diversity(np.zeros((1, 3)))


def test_summarize_skills_rows_and_table():
    final = np.array([[0.1, 0.3, 0.2], [1.0, 2.0, 0.05]])
    rewards = np.zeros((2, 3, 4, 3))
    rewards[0, :, -1, 0] = 1.0  # skill 0: task reward 1 at the last of 4 steps
    rewards[1, :, :, 1] = 1.0  # skill 1: regulariser 1 every step
    gamma = 0.5
    rows = ev.summarize_skills(
        final_distance=final,
        rewards=rewards,
        gamma=gamma,
        sides=[["over", "left", "over"], ["right", "none", "right"]],
        v_star=[1.0, 2.0, 1.0],
        psi=np.array([[0.0, 1.0], [0.0, 3.0]]),
        success_radius=0.25,
    )
    assert [r.success_rate for r in rows] == pytest.approx([2 / 3, 1 / 3])
    assert rows[0].final_distance_mean == pytest.approx(0.2)
    # Return-to-go of a final reward 1 over 4 steps: [gamma^3, gamma^2, gamma, 1], mean over the states.
    assert rows[0].value[0] == pytest.approx((0.125 + 0.25 + 0.5 + 1.0) / 4)
    # Constant reward 1: [1 + g + g^2 + g^3, 1 + g + g^2, 1 + g, 1] -> mean 2.6875 / 4 * ... see below.
    rtg = [1 + 0.5 + 0.25 + 0.125, 1 + 0.5 + 0.25, 1 + 0.5, 1.0]
    assert rows[1].value[1] == pytest.approx(np.mean(rtg))
    assert rows[1].value_pct[1] == pytest.approx(100 * np.mean(rtg) / 2.0)
    assert rows[0].sides == {"over": 2, "left": 1, "right": 0, "none": 0}
    assert rows[1].sides == {"over": 0, "left": 0, "right": 2, "none": 1}
    assert rows[0].psi_nearest == pytest.approx(2.0)
    wider = ev.summarize_skills(final_distance=final, rewards=rewards, gamma=gamma, success_radius=0.35)
    assert [r.success_rate for r in wider] == pytest.approx([1.0, 1 / 3])  # the radius is the caller's (the env's)
    lines = ev.format_summary(rows, ("task", "regularizer", "style")).splitlines()
    assert lines[0].split() == ["skill", "success", "dist", "task", "regularizer", "style", *BOX_SIDES, "psi", "nn"]
    assert lines[1].split() == ["0", "67%", "0.20", "47%", "0%", "0%", "2", "1", "0", "0", "2.000"]
    assert lines[-1].split()[:3] == ["all", "50%", "0.61"] and set(lines[-2]) == {"-"}
    assert max(len(line) for line in lines) <= 80
    with pytest.raises(ValueError, match="sides"):
        ev.summarize_skills(
            final_distance=final, rewards=rewards, gamma=0.5, sides=[["up"] * 3, ["over"] * 3], success_radius=0.25
        )


def _scenario(num_skills: int, num_seeds: int):
    terrain = build_terrain(make_terrain_cfg("eval_box"))
    return ev.eval_box_scenario(
        terrain, num_skills=num_skills, num_seeds=num_seeds, spawn_height=0.4, target_height=0.25, seed=3
    )


def test_eval_box_scenario_places_start_and_target_around_the_box():
    sc = _scenario(3, 4)
    assert sc.num_worlds == 12 and list(sc.skills) == [0] * 4 + [1] * 4 + [2] * 4
    np.testing.assert_allclose(sc.start_pos_w[:, 0], -1.75)
    np.testing.assert_allclose(sc.target_pos_w, np.tile([1.75, 0.0, 0.25], (12, 1)), atol=1e-6)
    np.testing.assert_allclose(sc.start_pos_w[:, 2], 0.4)  # spawn height above flat ground
    # Seed 0 exactly on the axis; the other seeds' offsets are the same for every skill and within the jitter.
    y = sc.start_pos_w[:, 1].reshape(3, 4)
    assert np.all(y[:, 0] == 0.0) and np.all(np.abs(y) <= 0.1) and np.all(y == y[0])
    np.testing.assert_allclose(sc.boxes, np.tile([0, 0, 0.1, 1.4, 1.4, 0.2, 0], (12, 1)), atol=1e-6)
    with pytest.raises(ValueError, match="distance"):
        ev.eval_box_scenario(
            build_terrain(make_terrain_cfg("eval_box")),
            num_skills=1,
            num_seeds=1,
            distance=1.0,
            spawn_height=0.4,
            target_height=0.25,
        )


def test_assemble_rollouts_freezes_after_termination():
    sc = _scenario(2, 1)
    t, n = 6, 2
    pos = np.zeros((t, n, 3))
    pos[:, :, 0] = np.arange(t)[:, None] * 0.1  # 0.1 m per 0.02 s step: 5 m/s
    pos[:, 1, 0] += 1.0
    yaw = np.array([0.3, -2.0])
    quat = np.zeros((t, n, 4))
    quat[..., 2], quat[..., 3] = np.sin(yaw / 2), np.cos(yaw / 2)
    done = np.zeros((t, n), dtype=bool)
    done[2, 1] = True  # world 1 falls at step 2; after it the env reset it somewhere else
    done[-1, :] = True  # the time-out
    pos[3:, 1] = 42.0
    dist = np.tile(np.arange(t, 0, -1.0)[:, None], (1, n))
    host = dict(
        pos=pos,
        quat=quat,
        dist=dist,
        rew=np.ones((t, n, 3)),
        feat=np.ones((t, n, 3)),
        done=done,
        obs0=np.zeros((n, 171)),
    )
    r = ev.assemble_rollouts(host, None, sc, t, 0.02)
    assert r.xy.shape == (2, 1, t, 2) and r.rewards.shape == (2, 1, t, 3)
    assert list(r.terminated[:, 0]) == [False, True]
    np.testing.assert_allclose(r.final_distance[:, 0], [dist[-1, 0], dist[2, 1]])
    np.testing.assert_allclose(r.xy[1, 0, :, 0], [1.0, 1.1, 1.2, 1.2, 1.2, 1.2])  # frozen, not 42
    assert r.rewards[1, 0, :, 0].tolist() == [1, 1, 1, 0, 0, 0]
    np.testing.assert_allclose(r.yaw[:, 0, 0], yaw)
    np.testing.assert_allclose(r.base_speed[0, 0], 5.0)
    np.testing.assert_allclose(ev.monte_carlo_psi(r, 0.5)[1], [1 + 0.5 + 0.25] * 3)


def test_episode_outcomes_partition_the_episodes_and_place_the_falls():
    """Four episodes of 6 steps: one reaches the target at step 3, one falls on the box, one falls before it and one
    times out 1 m short; each is exactly one outcome, and the sentence counts them."""
    terrain = build_terrain(make_terrain_cfg("eval_box"))
    sc = ev.eval_box_scenario(terrain, num_skills=4, num_seeds=1, spawn_height=0.4, target_height=0.25)
    t, n = 6, 4
    pos = np.zeros((t, n, 3))
    pos[:, :, 0] = -1.0
    pos[:, 1, 0] = np.linspace(-1.0, 0.2, t)  # world 1 walks onto the box (|x| < 0.7) and falls there at step 4
    quat = np.zeros((t, n, 4))
    quat[..., 3] = 1.0
    dist = np.full((t, n), 2.0)
    dist[:, 0] = [2.0, 1.0, 0.2, 0.1, 0.1, 0.1]  # within 0.25 m after step 2: at 3 x 0.02 s
    dist[:, 3] = 1.0
    done = np.zeros((t, n), dtype=bool)
    done[4, 1] = done[1, 2] = True
    done[-1, :] = True
    host = dict(pos=pos, quat=quat, dist=dist, rew=np.zeros((t, n, 3)), feat=np.zeros((t, n, 3)), done=done)
    r = ev.assemble_rollouts(dict(host, obs0=np.zeros((n, 171))), None, sc, t, 0.02)
    o = ev.episode_outcomes(r, terrain, radius=0.25)
    assert o.reached[:, 0].tolist() == [True, False, False, False]
    assert o.fell[:, 0].tolist() == [False, True, True, False]
    assert o.fell_on_box[:, 0].tolist() == [False, True, False, False]
    assert o.short[:, 0].tolist() == [False, False, False, True]
    assert (o.reached.astype(int) + o.fell + o.short == 1).all()
    np.testing.assert_allclose(o.arrival_s[0, 0], 0.06)
    assert np.isnan(o.arrival_s[1:, 0]).all()
    np.testing.assert_allclose(o.end_s[:, 0], [0.12, 0.10, 0.04, 0.12])
    text = ev.format_outcomes(o, radius=0.25)
    assert text == (
        "episodes: 1 of 4 reached the target (first within 0.25 m at 0.06-0.06 s, median 0.06 s); "
        "2 fell (1 over a box) at 0.04-0.10 s; 1 was short at the time-out, 1.00-1.00 m away"
    )


def test_yaw_from_quaternion():
    from dominic_newton.evaluation import yaw_from_quat_xyzw

    rng = np.random.default_rng(0)
    yaw = rng.uniform(-np.pi, np.pi, 50)
    pitch = rng.uniform(-0.5, 0.5, 50)
    # q = q_z(yaw) * q_y(pitch) (xyzw): the yaw of the base's heading is unchanged by the pitch.
    cz, sz, cy, sy = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    q = np.stack([-sz * sy, cz * sy, sz * cy, cz * cy], axis=1)
    np.testing.assert_allclose(yaw_from_quat_xyzw(q), yaw, atol=1e-12)


def test_rotation_by_quaternion_is_the_rotation_matrix():
    """rotate_by_quat_xyzw against R(q) of a unit quaternion (x, y, z, w) written out, and a yaw of 90 degrees."""
    rng = np.random.default_rng(1)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(20, 5, 3))
    x, y, z, w = q.T
    r = np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)  # [20, 3, 3]
    np.testing.assert_allclose(ev.rotate_by_quat_xyzw(q[:, None], v), np.einsum("nij,nkj->nki", r, v), atol=1e-12)
    quarter = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    np.testing.assert_allclose(ev.rotate_by_quat_xyzw(quarter, np.array([1.0, 0.0, 0.0])), [0, 1, 0], atol=1e-12)


def test_text_table_aligns_every_cell_and_cuts_none():
    header = ["name", "a", "b", "c", "value"]
    rows = [["x", "1", "22", "3", "0.5"], ["longer name", "100", "2", "3", "12.25"]]
    lines = ev.text_table(header, rows, footer=[["all", "101", "24", "6", "-"]], tight=(2, 3)).splitlines()
    assert lines == [
        "name           a   b c  value",
        "x              1  22 3    0.5",
        "longer name  100   2 3  12.25",
        "-----------------------------",
        "all          101  24 6      -",
    ]
    assert ev.text_table(header, []) == "name  a  b  c  value"
    assert ev.text_table(["k", "sim", "n"], [["0", "MuJoCo", "1"], ["1", "Newton", "22"]], labels=2).splitlines() == [
        "k  sim      n",
        "0  MuJoCo   1",
        "1  Newton  22",
    ]
    with pytest.raises(ValueError, match="5 cells"):
        ev.text_table(header, [["x", "1"]])
