"""The policy observation (171 values, the order of docs/method.md) with uniform sensor noise, written in place.

Layout of ``obs [N, 171]``:
    0:3     base linear velocity, base frame          noise lin_vel
    3:6     base angular velocity, base frame         noise ang_vel
    6:18    joint positions - default                 noise joint_pos
    18:30   joint velocities                          noise joint_vel
    30:33   projected gravity (unit), base frame      noise gravity
    33:154  height scan 11 x 11, relative to the base noise heights (``scan_kernel``)
    154:166 previous actions
    166:169 target position in the base yaw frame     noise command
    169     yaw error wrap(target yaw - yaw)          noise command
    170     remaining time (T - t) / T
Everything is clipped to +-obs_clip. Noise is U[-scale, scale] per channel, drawn from ``wp.rand_init(seed[0], .)``
with a seed that ``advance_seed_kernel`` moves on every step (graph-replayable), per channel of the world's random
stream ``rng_world[w]`` (``w`` itself, or ``w`` modulo the worlds of one population member).
"""

import warp as wp

from dominic_newton.kernels.height_scan import SCAN_POINTS_PER_SIDE, scan_point_height

from .common import BASE_COORDS, BASE_DOFS, NUM_JOINTS, base_pos, base_quat, wrap_to_pi, yaw_frame, yaw_of

OBS_DIM = 171
SCAN_START = 33
SCAN_POINTS = SCAN_POINTS_PER_SIDE**2  # 121
ACTIONS_START = SCAN_START + SCAN_POINTS
TARGET_START = ACTIONS_START + NUM_JOINTS
OBS_SLICES = {
    "base_lin_vel": (0, 3),
    "base_ang_vel": (3, 6),
    "joint_pos": (6, 18),
    "joint_vel": (18, 30),
    "projected_gravity": (30, 33),
    "height_scan": (SCAN_START, SCAN_START + SCAN_POINTS),
    "last_actions": (ACTIONS_START, ACTIONS_START + NUM_JOINTS),
    "target_pos": (TARGET_START, TARGET_START + 3),
    "yaw_error": (TARGET_START + 3, TARGET_START + 4),
    "remaining_time": (TARGET_START + 4, TARGET_START + 5),
}


@wp.struct
class ObsParams:
    """What the observation kernels read from the config: noise half-widths (0 without observation noise) and the
    clip (``LocalNavEnvCfg`` fields of the same names)."""

    noise_lin_vel: float
    noise_ang_vel: float
    noise_joint_pos: float
    noise_joint_vel: float
    noise_gravity: float
    noise_heights: float
    noise_command: float
    obs_clip: float


@wp.func
def noisy(value: float, scale: float, state: wp.uint32) -> float:
    # the state is consumed by value here: callers pass a fresh state per channel
    return value + scale * (2.0 * wp.randf(state) - 1.0)


@wp.func
def clipped(value: float, clip: float) -> float:
    return wp.clamp(value, -clip, clip)


@wp.kernel
def advance_seed_kernel(seed: wp.array[wp.int32]):
    seed[0] = seed[0] + 1


@wp.kernel
def observation_kernel(
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    default_q: wp.array[float],
    last_actions: wp.array2d[float],
    target_pos_w: wp.array[wp.vec3],
    target_yaw: wp.array[float],
    episode_step: wp.array[wp.int32],
    max_episode_length: int,
    params: wp.array[ObsParams],
    seed: wp.array[wp.int32],
    rng_world: wp.array[wp.int32],
    # out
    obs: wp.array2d[float],
):
    """Every observation entry of world ``w`` except the height scan."""
    w = wp.tid()
    n = params[0]
    clip = n.obs_clip
    base = rng_world[w] * OBS_DIM
    s = seed[0]
    q = base_quat(joint_q, w)
    p = base_pos(joint_q, w)
    v_b = wp.quat_rotate_inv(q, wp.vec3(joint_qd[w, 0], joint_qd[w, 1], joint_qd[w, 2]))
    w_b = wp.quat_rotate_inv(q, wp.vec3(joint_qd[w, 3], joint_qd[w, 4], joint_qd[w, 5]))
    g_b = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    for k in range(3):
        obs[w, k] = clipped(noisy(v_b[k], n.noise_lin_vel, wp.rand_init(s, base + k)), clip)
        obs[w, 3 + k] = clipped(noisy(w_b[k], n.noise_ang_vel, wp.rand_init(s, base + 3 + k)), clip)
        obs[w, 30 + k] = clipped(noisy(g_b[k], n.noise_gravity, wp.rand_init(s, base + 30 + k)), clip)
    for j in range(NUM_JOINTS):
        dq = joint_q[w, BASE_COORDS + j] - default_q[j]
        obs[w, 6 + j] = clipped(noisy(dq, n.noise_joint_pos, wp.rand_init(s, base + 6 + j)), clip)
        qd = joint_qd[w, BASE_DOFS + j]
        obs[w, 18 + j] = clipped(noisy(qd, n.noise_joint_vel, wp.rand_init(s, base + 18 + j)), clip)
        obs[w, ACTIONS_START + j] = clipped(last_actions[w, j], clip)
    yaw = yaw_of(q)
    x_b = yaw_frame(target_pos_w[w] - p, yaw)
    for k in range(3):
        c = TARGET_START + k
        obs[w, c] = clipped(noisy(x_b[k], n.noise_command, wp.rand_init(s, base + c)), clip)
    c = TARGET_START + 3
    obs[w, c] = clipped(noisy(wrap_to_pi(target_yaw[w] - yaw), n.noise_command, wp.rand_init(s, base + c)), clip)
    T = float(max_episode_length)
    obs[w, TARGET_START + 4] = (T - float(episode_step[w])) / T


@wp.kernel
def scan_kernel(
    mesh_id: wp.uint64,
    joint_q: wp.array2d[float],
    offsets_b: wp.array[wp.vec2],
    z_top: float,
    params: wp.array[ObsParams],
    seed: wp.array[wp.int32],
    rng_world: wp.array[wp.int32],
    # out
    obs: wp.array2d[float],
):
    """Launch (N, 121): obs[w, 33 + k] = terrain height at scan point k - base height (+ noise)."""
    w, k = wp.tid()
    n = params[0]
    q = base_quat(joint_q, w)
    h = scan_point_height(mesh_id, base_pos(joint_q, w), yaw_of(q), offsets_b[k], z_top)
    c = SCAN_START + k
    obs[w, c] = clipped(noisy(h, n.noise_heights, wp.rand_init(seed[0], rng_world[w] * OBS_DIM + c)), n.obs_clip)


__all__ = ["OBS_DIM", "ObsParams", "OBS_SLICES", "advance_seed_kernel", "observation_kernel", "scan_kernel"]
