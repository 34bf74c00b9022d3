"""Warp reward, feature, control and curriculum kernels against NumPy implementations of the paper's equations."""

import numpy as np
import pytest
import warp as wp
from numpy_refs import quat_from_rpy

from dominic_newton.kernels import control as kcontrol
from dominic_newton.kernels import features as kfeatures
from dominic_newton.kernels import resets as kresets
from dominic_newton.kernels import rewards as kr
from dominic_newton.robot import Solo12
from dominic_newton.terrains import curriculum_update

DEV = "cpu"
N = 64
Q0 = np.array(Solo12().default_q, np.float32)


def rotate_inv(q, v):
    """R(q)^T v for xyzw quaternions, batched."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return np.einsum("nji,nj->ni", R, v)


def random_state(rng):
    rpy = rng.uniform([-0.6, -0.6, -np.pi], [0.6, 0.6, np.pi], (N, 3))
    q = quat_from_rpy(*rpy.T)
    joint_q = np.concatenate([rng.uniform(-3, 3, (N, 3)), q, Q0 + rng.uniform(-1.5, 1.5, (N, 12))], 1)
    joint_qd = rng.uniform(-1.0, 1.0, (N, 18))
    # a quarter of the robots stand almost still, so the stall and alignment branches are both exercised
    joint_qd[: N // 4, :2] *= 0.01
    return joint_q.astype(np.float32), joint_qd.astype(np.float32), rpy[:, 2]


PARAMS = dict(
    sigma_action_rate=1.0,
    action_rate_scale=0.25,  # of the joint targets (action_scale 0.25)
    sigma_contact=1.0,
    sigma_foot_force=1.0,
    sigma_gravity=1.0,
    sigma_torque=300.0,
    sigma_stall=0.1,
    sigma_joint_default=5.0,
    joint_default_cap=0.9,
    stall_speed=0.3,
    reach_radius=0.25,
    contact_threshold=0.1,
    weight=2.5 * 9.81,
)


def params(struct, **values):
    """A one-element device array of a kernel parameter struct, every field set by name."""
    p = struct()
    for name, value in values.items():
        setattr(p, name, value)
    assert set(values) == set(struct.vars), set(struct.vars) ^ set(values)  # no field left at zero by accident
    return wp.array([p], dtype=struct, device=DEV)


def reference_rewards(
    joint_q, joint_qd, actions, last_actions, torque_sq, shape_force, is_foot, target, target_yaw, step, T, window
):
    """The paper's eqs. (task-reward ... sacrifiable-reward) in NumPy, term by term."""
    e = lambda x, s: np.exp(-((x / s) ** 2))  # noqa: E731
    p, q = joint_q[:, :3].astype(np.float64), joint_q[:, 3:7].astype(np.float64)
    yaw = np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))
    dist = np.linalg.norm(target - p, axis=1)
    yaw_err = np.angle(np.exp(1j * (target_yaw - yaw)))
    active = step > T - window
    r_pos = np.where(active, 1 / (1 + dist), 0.0)
    r_yaw = np.where(active, 1 / (1 + np.abs(yaw_err)) * (dist <= 0.25), 0.0)
    r_ar = e(0.25 * np.linalg.norm(actions - last_actions, axis=1), 1.0)
    fnorm = np.linalg.norm(shape_force, axis=2)
    n_contact = ((fnorm > 0.1) & ~is_foot[None]).sum(1)
    r_c = e(n_contact, 1.0)
    foot_xy = (np.linalg.norm(shape_force[:, :, :2], axis=2) * is_foot[None]).sum(1)
    r_f = e(foot_xy / (2.5 * 9.81), 1.0)
    g_b = rotate_inv(q, np.tile([0.0, 0.0, -1.0], (N, 1)))
    r_g = e(np.linalg.norm(g_b - [0, 0, -1], axis=1), 1.0)
    r_t = e(torque_sq, 300.0)
    speed = np.linalg.norm(joint_qd[:, :2], axis=1)
    r_st = e(np.where(dist > 0.25, np.clip(0.3 - speed, 0, None), 0.0), 0.1)
    r_q = np.minimum(e(np.linalg.norm(joint_q[:, 7:] - Q0, axis=1), 5.0), 0.9) / 0.9

    def align(a, b):
        c = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        return (c + 1) / 2

    d_xy = (target - p)[:, :2]
    r_ft = np.where(dist > 0.25, align(np.stack([np.cos(yaw), np.sin(yaw)], 1), d_xy), 1.0)
    r_mt = np.where(dist > 0.25, align(joint_qd[:, :2].astype(np.float64), d_xy), 1.0)
    terms = np.stack([r_pos, r_yaw, r_ar, r_c, r_f, r_g, r_t, r_st, r_q, r_ft, r_mt], 1)
    groups = np.stack([r_pos + r_yaw, r_ar * r_c * r_f * r_g * r_t * r_st, r_q * r_ft * r_mt], 1)
    return terms, groups, dist


def run_reward_kernel(
    joint_q, joint_qd, actions, last_actions, torque_sq, shape_force, is_foot, target, target_yaw, step, T, window,
    valid=None,
):  # fmt: skip
    """kr.reward_kernel on NumPy inputs (the arguments of ``reference_rewards``, plus the valid-world mask):
    returns terms [N, TERM_COUNT], groups [N, 3] and the target distance [N] as NumPy arrays."""
    valid = np.ones(N, bool) if valid is None else valid
    terms = wp.zeros((N, kr.TERM_COUNT), dtype=float, device=DEV)
    groups = wp.zeros((N, 3), dtype=float, device=DEV)
    dist = wp.zeros(N, dtype=float, device=DEV)
    wp.launch(
        kr.reward_kernel,
        dim=N,
        inputs=[
            wp.array(joint_q, device=DEV),
            wp.array(joint_qd, device=DEV),
            wp.array(Q0, device=DEV),
            wp.array(actions, device=DEV),
            wp.array(last_actions, device=DEV),
            wp.array(torque_sq, device=DEV),
            wp.array(shape_force, dtype=wp.vec3, device=DEV),
            wp.array(is_foot.astype(np.int32), dtype=wp.int32, device=DEV),
            wp.array(target, dtype=wp.vec3, device=DEV),
            wp.array(target_yaw, device=DEV),
            wp.array(step, dtype=wp.int32, device=DEV),
            T,
            params(kr.RewardParams, **PARAMS, task_window=window),
            wp.array(valid, dtype=wp.bool, device=DEV),
        ],
        outputs=[terms, groups, dist],
        device=DEV,
    )
    return terms.numpy(), groups.numpy(), dist.numpy()


@pytest.mark.parametrize("seed", [0, 1])
def test_reward_kernel_matches_paper_equations(seed):
    rng = np.random.default_rng(seed)
    joint_q, joint_qd, _ = random_state(rng)
    actions = rng.uniform(-1, 1, (N, 12)).astype(np.float32)
    last_actions = (actions + rng.normal(0, 0.3, (N, 12))).astype(np.float32)
    torque_sq = rng.uniform(0, 300, N).astype(np.float32)
    is_foot = np.array([False] + [False, False, True] * 4)
    shape_force = rng.normal(0, 3, (N, 13, 3)).astype(np.float32)
    shape_force[rng.random((N, 13)) < 0.6] = 0.0  # most colliders out of contact
    target = (joint_q[:, :3] + rng.uniform(-2, 2, (N, 3)) * rng.choice([0.05, 1.0], (N, 1))).astype(np.float32)
    target_yaw = rng.uniform(-np.pi, np.pi, N).astype(np.float32)
    T, window = 300, 50
    step = rng.integers(1, T + 1, N).astype(np.int32)
    terms, groups, dist = run_reward_kernel(
        joint_q, joint_qd, actions, last_actions, torque_sq, shape_force, is_foot, target, target_yaw, step, T, window
    )
    ref_terms, ref_groups, ref_dist = reference_rewards(
        joint_q, joint_qd, actions, last_actions, torque_sq, shape_force, is_foot, target, target_yaw, step, T, window
    )
    np.testing.assert_allclose(dist, ref_dist, rtol=1e-5, atol=1e-5)
    for k, name in enumerate(kr.TERM_NAMES):
        np.testing.assert_allclose(terms[:, k], ref_terms[:, k], rtol=2e-4, atol=2e-5, err_msg=name)
    np.testing.assert_allclose(groups, ref_groups, rtol=2e-4, atol=2e-5)
    # the inputs really cover both sides of every branch
    assert 0 < (step > T - window).sum() < N
    assert 0 < (ref_dist <= 0.25).sum() < N
    assert 0 < (ref_terms[:, 3] < 1).sum() < N
    # every group lies in its range: task in [0, 2], products in [0, 1]
    assert (groups[:, 0] >= 0).all() and (groups[:, 0] <= 2).all()
    assert (groups[:, 1:] >= 0).all() and (groups[:, 1:] <= 1 + 1e-6).all()


def test_reward_kernel_zeroes_invalid_worlds():
    rng = np.random.default_rng(3)
    joint_q, joint_qd, _ = random_state(rng)
    joint_qd[:3] = np.nan
    valid = np.ones(N, bool)
    valid[:3] = False
    zeros = np.zeros((N, 12), np.float32)
    terms, g, _ = run_reward_kernel(
        joint_q, joint_qd, zeros, zeros, np.zeros(N, np.float32), np.zeros((N, 13, 3), np.float32), np.zeros(13, bool),
        joint_q[:, :3], np.zeros(N, np.float32), np.full(N, 300, np.int32), 300, 50, valid=valid,
    )  # fmt: skip
    assert np.isfinite(g).all() and np.isfinite(terms).all()
    assert (g[:3] == 0).all() and (g[3:, 0] > 0).all()


@pytest.mark.parametrize("kind", list(kfeatures.FEATURE_DIMS))
def test_features_kernel(kind):
    rng = np.random.default_rng(4)
    joint_q, joint_qd, _ = random_state(rng)
    joint_qd[:4, :3] = 0.0  # at rest: the direction shrinks to zero instead of blowing up
    d = kfeatures.FEATURE_DIMS[kind]
    phi = wp.zeros((N, d), dtype=float, device=DEV)
    wp.launch(
        kfeatures.features_kernel,
        dim=N,
        inputs=[
            wp.array(joint_q, device=DEV),
            wp.array(joint_qd, device=DEV),
            wp.array(Q0, device=DEV),
            kfeatures.FEATURE_IDS[kind],
            wp.ones(N, dtype=wp.bool, device=DEV),
        ],
        outputs=[phi],
        device=DEV,
    )
    v_b = rotate_inv(joint_q[:, 3:7].astype(np.float64), joint_qd[:, :3].astype(np.float64))
    if kind == "velocity_direction":
        ref = v_b / np.maximum(np.linalg.norm(v_b, axis=1, keepdims=True), kfeatures.MIN_SPEED)
        moving = np.linalg.norm(v_b, axis=1) > kfeatures.MIN_SPEED
        np.testing.assert_allclose(np.linalg.norm(phi.numpy()[moving], axis=1), 1.0, rtol=1e-5)
        assert (phi.numpy()[:4] == 0).all()
    else:
        ref = np.concatenate([v_b, joint_q[:, 7:] - Q0], 1)
    np.testing.assert_allclose(phi.numpy(), ref, rtol=1e-5, atol=1e-5)


def test_pd_kernel_applies_the_delayed_target_and_sums_squared_torques():
    rng = np.random.default_rng(5)
    n = 16
    joint_q = rng.uniform(-1, 1, (n, 19)).astype(np.float32)
    joint_qd = rng.uniform(-3, 3, (n, 18)).astype(np.float32)
    prev = rng.uniform(-1, 1, (n, 12)).astype(np.float32)
    curr = rng.uniform(-1, 1, (n, 12)).astype(np.float32)
    kp, kd, lim, delay = 2.5, 0.1, 2.5, 3
    torque_sq = wp.zeros(n, dtype=float, device=DEV)
    total = np.zeros(n)
    for substep in range(4):
        joint_f = wp.zeros((n, 18), dtype=float, device=DEV)
        wp.launch(
            kcontrol.pd_torque_kernel,
            dim=(n, 12),
            inputs=[
                wp.array(joint_q, device=DEV),
                wp.array(joint_qd, device=DEV),
                wp.array(prev, device=DEV),
                wp.array(curr, device=DEV),
                substep,
                params(
                    kcontrol.ControlParams,
                    kp=kp,
                    kd=kd,
                    torque_limit=lim,
                    delay_substeps=delay,
                    action_scale=0.25,
                    action_clip=100.0,
                ),
            ],
            outputs=[joint_f, torque_sq],
            device=DEV,
        )
        target = prev if substep < delay else curr
        ref = np.clip(kp * (target - joint_q[:, 7:]) - kd * joint_qd[:, 6:], -lim, lim)
        np.testing.assert_allclose(joint_f.numpy()[:, 6:], ref, rtol=1e-5, atol=1e-6)
        assert (joint_f.numpy()[:, :6] == 0).all()
        total += (ref**2).sum(1)
    np.testing.assert_allclose(torque_sq.numpy(), total, rtol=1e-5)


def test_action_kernel_scales_clamps_and_keeps_the_previous_target():
    n = 4
    robot = Solo12()
    actions = np.array([[0.0] * 12, [100.0] * 12, [-100.0] * 12, [np.nan] + [1.0] * 11], np.float32)
    prev, curr = wp.zeros((n, 12), dtype=float, device=DEV), wp.full((n, 12), 0.3, dtype=float, device=DEV)
    clipped = wp.zeros((n, 12), dtype=float, device=DEV)
    wp.launch(
        kcontrol.action_kernel,
        dim=(n, 12),
        inputs=[
            wp.array(actions, device=DEV),
            wp.array(Q0, device=DEV),
            wp.array(np.array(robot.target_clamp, np.float32), device=DEV),
            params(
                kcontrol.ControlParams,
                action_scale=0.25,
                action_clip=100.0,
                kp=2.5,
                kd=0.1,
                torque_limit=2.5,
                delay_substeps=3,
            ),
        ],
        outputs=[prev, curr, clipped],
        device=DEV,
    )
    lim = np.array(robot.target_clamp)
    np.testing.assert_allclose(prev.numpy(), 0.3)
    np.testing.assert_allclose(curr.numpy()[0], Q0, atol=1e-7)
    np.testing.assert_allclose(curr.numpy()[1], lim, rtol=1e-6)
    np.testing.assert_allclose(curr.numpy()[2], -lim, rtol=1e-6)
    assert curr.numpy()[3, 0] == pytest.approx(Q0[0]) and np.isfinite(clipped.numpy()).all()


def test_curriculum_kernel_matches_reference_rule():
    """The clamping rule (curriculum_finish 'clamp'): rows move by the reference, columns and flags stay."""
    rng = np.random.default_rng(6)
    n, rows, cols = 200, 5, 3
    row = rng.integers(0, rows, n).astype(np.int32)
    col = rng.integers(0, cols, n).astype(np.int32)
    dist = rng.choice([0.1, 0.24, 0.26, 1.0, 1.99, 2.01, 3.0], n).astype(np.float32)
    dones = rng.random(n) < 0.7
    ints = dict(push_interval=0, curriculum=1, curriculum_spread=0, target_area_uniform=0, terrain_probe_3x3=0)
    reset = dict.fromkeys(kresets.ResetParams.vars, 0.0) | ints
    reset.update(curriculum_up_distance=0.25, curriculum_down_distance=2.0)
    env_row = wp.array(row, dtype=wp.int32, device=DEV)
    env_col = wp.array(col, dtype=wp.int32, device=DEV)
    finished = wp.zeros(n, dtype=wp.bool, device=DEV)
    wp.launch(
        kresets.curriculum_kernel,
        dim=n,
        inputs=[
            wp.array(dones, dtype=wp.bool, device=DEV),
            wp.ones(n, dtype=wp.bool, device=DEV),
            wp.array(dist, device=DEV),
            rows,
            cols,
            wp.array([7], dtype=wp.int32, device=DEV),
            wp.array(np.arange(n, dtype=np.int32), device=DEV),
            params(kresets.ResetParams, **reset),
        ],
        outputs=[env_row, env_col, finished],
        device=DEV,
    )
    ref = np.where(dones, curriculum_update(row, dist, rows, up_distance=0.25, down_distance=2.0), row)
    np.testing.assert_array_equal(env_row.numpy(), ref)
    np.testing.assert_array_equal(env_col.numpy(), col)
    assert (ref != row).any() and not finished.numpy().any()
