"""The three reward groups of the paper (eqs. task-reward ... sacrifiable-reward), one fused kernel.

Every term is a ``@wp.func``; ``reward_kernel`` writes all terms of all worlds ``terms [N, TERM_COUNT]`` and the three
groups ``groups [N, 3]`` (task, regulariser, style). Sigmas and thresholds are the fields of one ``RewardParams`` struct
in a device array (``params[0]``, read by name), so retuning a reward needs no recompilation and a recorded CUDA graph
reads the new values.

Task (sum), only in the last ``task_window`` policy steps (the last second):
    r_pos = 1 / (1 + |x*_b|),  r_yaw = 1 / (1 + |theta*_b|) * (|x*_b| <= 0.25)
Regulariser (product of r_x = exp(-(x / sigma_x)^2)):
    action rate x = s |a_t - a_{t-1}| (s = the action scale: the change of the joint targets; or 1);
    non-foot contact x = number of non-foot colliders in contact (|F| > 0.1 N);
    horizontal foot force x = sum_feet |F_xy| / (m g) (dimensionless: the share of the weight pushed sideways);
    gravity x = |g_b - g_w| with unit gravity (roll and pitch); torque x = sum over the substeps of sum_j tau_j^2;
    stall x = max(0.3 - |v_xy|, 0) while |x*_b| > 0.25, else 0.
Style (product):
    joint default r_q = min(exp(-(|q - q0| / 5)^2), 0.9) / 0.9; face target r_ft = (cos(angle(heading, x*)) + 1) / 2;
    move towards r_mt = (cos(angle(v_xy, x*)) + 1) / 2. Within the reach radius the direction to the target is
    undefined and both are 1 (the robot is where it should be; the task group rewards the yaw).
"""

import warp as wp

from .common import BASE_COORDS, NUM_JOINTS, base_pos, base_quat, exp_sq, wrap_to_pi, yaw_of

TERM_NAMES = (
    "task_pos",
    "task_yaw",
    "action_rate",
    "contact",
    "foot_force",
    "gravity",
    "torque",
    "stall",
    "joint_default",
    "face_target",
    "move_towards",
)
TERM_COUNT = len(TERM_NAMES)
GROUP_NAMES = ("task", "regularizer", "style")


@wp.struct
class RewardParams:
    """What the reward kernel reads from the config (``LocalNavEnvCfg`` fields of the same names; SI units)."""

    sigma_action_rate: float
    action_rate_scale: float  # x = action_rate_scale * |a_t - a_(t-1)|
    sigma_contact: float
    sigma_foot_force: float
    sigma_gravity: float
    sigma_torque: float
    sigma_stall: float
    sigma_joint_default: float
    joint_default_cap: float
    stall_speed: float
    reach_radius: float
    contact_threshold: float
    weight: float  # m g [N] of the robot
    task_window: int  # policy steps at the end of the episode with a task reward


@wp.func
def position_reward(dist: float) -> float:
    # r_pos = (1 + |x*_b|)^-1
    return 1.0 / (1.0 + dist)


@wp.func
def yaw_reward(dist: float, yaw_err: float, reach: float) -> float:
    # r_yaw = (1 + |theta*_b|)^-1 * (|x*_b| <= 0.25)
    r = 1.0 / (1.0 + wp.abs(yaw_err))
    if dist > reach:
        r = 0.0
    return r


@wp.func
def stall_value(speed_xy: float, dist: float, stall_speed: float, reach: float) -> float:
    # x = clip(0.3 - |v|, 0) while the target is farther than the reach radius
    x = wp.max(stall_speed - speed_xy, 0.0)
    if dist <= reach:
        x = 0.0
    return x


@wp.func
def joint_default_reward(dq_norm: float, sigma: float, cap: float) -> float:
    # r_q = min(exp(-(|q - q0| / 5)^2), 0.9) / 0.9
    return wp.min(exp_sq(dq_norm, sigma), cap) / cap


@wp.func
def alignment_reward(a_x: float, a_y: float, b_x: float, b_y: float) -> float:
    # (cos(angle(a, b)) + 1) / 2; a zero vector has no direction: cos = 0
    na = wp.sqrt(a_x * a_x + a_y * a_y)
    nb = wp.sqrt(b_x * b_x + b_y * b_y)
    c = float(0.0)
    if na > 1.0e-6 and nb > 1.0e-6:
        c = (a_x * b_x + a_y * b_y) / (na * nb)
    return 0.5 * (c + 1.0)


@wp.kernel
def reward_kernel(
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    default_q: wp.array[float],
    actions: wp.array2d[float],
    last_actions: wp.array2d[float],
    torque_sq_sum: wp.array[float],
    shape_force: wp.array2d[wp.vec3],
    shape_is_foot: wp.array[wp.int32],
    target_pos_w: wp.array[wp.vec3],
    target_yaw: wp.array[float],
    episode_step: wp.array[wp.int32],
    max_episode_length: int,
    params: wp.array[RewardParams],
    valid: wp.array[wp.bool],
    # outputs
    terms: wp.array2d[float],
    groups: wp.array2d[float],
    target_distance: wp.array[float],
):
    """Reward terms and groups of world ``w`` after a policy step; ``episode_step`` already counts this step."""
    w = wp.tid()
    if not valid[w]:
        # a world whose physics blew up earns nothing and is reset; no NaN leaves this kernel
        for k in range(wp.static(len(TERM_NAMES))):
            terms[w, k] = 0.0
        groups[w, 0] = 0.0
        groups[w, 1] = 0.0
        groups[w, 2] = 0.0
        target_distance[w] = 0.0
        return
    p = params[0]
    reach = p.reach_radius
    q = base_quat(joint_q, w)
    pos = base_pos(joint_q, w)
    yaw = yaw_of(q)

    # target in the base frame x*_b and yaw error theta*_b
    to_target_w = target_pos_w[w] - pos
    dist = wp.length(to_target_w)
    target_distance[w] = dist
    yaw_err = wrap_to_pi(target_yaw[w] - yaw)

    # task group: only in the last second of the episode
    r_pos = float(0.0)
    r_yaw = float(0.0)
    if episode_step[w] > max_episode_length - p.task_window:
        r_pos = position_reward(dist)
        r_yaw = yaw_reward(dist, yaw_err, reach)

    # regulariser group
    da_sq = float(0.0)
    dq_sq = float(0.0)
    for j in range(NUM_JOINTS):
        da = actions[w, j] - last_actions[w, j]
        da_sq += da * da
        dq = joint_q[w, BASE_COORDS + j] - default_q[j]
        dq_sq += dq * dq
    r_action_rate = exp_sq(p.action_rate_scale * wp.sqrt(da_sq), p.sigma_action_rate)

    n_contact = float(0.0)
    foot_xy = float(0.0)
    for k in range(shape_force.shape[1]):
        f = shape_force[w, k]
        if shape_is_foot[k] != 0:
            foot_xy += wp.sqrt(f[0] * f[0] + f[1] * f[1])
        elif wp.length(f) > p.contact_threshold:
            n_contact += 1.0
    r_contact = exp_sq(n_contact, p.sigma_contact)
    r_foot = exp_sq(foot_xy / p.weight, p.sigma_foot_force)

    g_b = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    r_gravity = exp_sq(wp.length(g_b - wp.vec3(0.0, 0.0, -1.0)), p.sigma_gravity)
    r_torque = exp_sq(torque_sq_sum[w], p.sigma_torque)

    vx = joint_qd[w, 0]
    vy = joint_qd[w, 1]
    speed_xy = wp.sqrt(vx * vx + vy * vy)
    r_stall = exp_sq(stall_value(speed_xy, dist, p.stall_speed, reach), p.sigma_stall)

    # style group
    r_q = joint_default_reward(wp.sqrt(dq_sq), p.sigma_joint_default, p.joint_default_cap)
    r_ft = float(1.0)
    r_mt = float(1.0)
    if dist > reach:
        r_ft = alignment_reward(wp.cos(yaw), wp.sin(yaw), to_target_w[0], to_target_w[1])
        r_mt = alignment_reward(vx, vy, to_target_w[0], to_target_w[1])

    terms[w, 0] = r_pos
    terms[w, 1] = r_yaw
    terms[w, 2] = r_action_rate
    terms[w, 3] = r_contact
    terms[w, 4] = r_foot
    terms[w, 5] = r_gravity
    terms[w, 6] = r_torque
    terms[w, 7] = r_stall
    terms[w, 8] = r_q
    terms[w, 9] = r_ft
    terms[w, 10] = r_mt
    groups[w, 0] = r_pos + r_yaw
    groups[w, 1] = r_action_rate * r_contact * r_foot * r_gravity * r_torque * r_stall
    groups[w, 2] = r_q * r_ft * r_mt


__all__ = ["GROUP_NAMES", "TERM_COUNT", "TERM_NAMES", "RewardParams", "reward_kernel"]
