"""Actions to joint torques: targets with clamps, the actuator delay, and the PD law (docs/method.md, "Task")."""

import warp as wp

from .common import BASE_COORDS, BASE_DOFS, NUM_JOINTS


@wp.struct
class ControlParams:
    """What the control kernels read from the config (``Solo12Cfg`` and ``LocalNavEnvCfg.action_clip``)."""

    action_scale: float  # joint target = default + action_scale * action [rad]
    action_clip: float  # actions are clipped to +- this before scaling
    kp: float  # PD stiffness [N m / rad]
    kd: float  # PD damping [N m s / rad]
    torque_limit: float  # |tau| limit [N m]
    delay_substeps: int  # actuator delay in physics substeps


@wp.kernel
def action_kernel(
    actions: wp.array2d[float],
    default_q: wp.array[float],
    target_clamp: wp.array[float],
    params: wp.array[ControlParams],
    # in/out
    target_prev: wp.array2d[float],
    target_curr: wp.array2d[float],
    actions_clipped: wp.array2d[float],
):
    """q_target = clamp(q0 + scale * a); the previous target stays in ``target_prev`` for the delay."""
    w, j = wp.tid()
    p = params[0]
    a = actions[w, j]
    # a non-finite action (a diverged policy) holds the default pose instead of saturating a joint
    if not wp.isfinite(a):
        a = 0.0
    a = wp.clamp(a, -p.action_clip, p.action_clip)
    actions_clipped[w, j] = a
    lim = target_clamp[j]
    target_prev[w, j] = target_curr[w, j]
    target_curr[w, j] = wp.clamp(default_q[j] + p.action_scale * a, -lim, lim)


@wp.kernel
def pd_torque_kernel(
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    target_prev: wp.array2d[float],
    target_curr: wp.array2d[float],
    substep: int,
    params: wp.array[ControlParams],
    # out
    joint_f: wp.array2d[float],
    torque_sq_sum: wp.array[float],
):
    """tau = clamp(kp (q* - q) - kd qd, +-limit), with q* the target of ``delay_substeps`` physics steps ago.

    The policy sets a new target at substep 0; with a delay of d substeps the new target acts from substep d on,
    the previous one before. ``torque_sq_sum[w]`` accumulates sum_j tau_j^2 over the substeps of a policy step
    (the regulariser's torque term).
    """
    w, j = wp.tid()
    p = params[0]
    q_star = target_curr[w, j]
    if substep < p.delay_substeps:
        q_star = target_prev[w, j]
    q = joint_q[w, BASE_COORDS + j]
    qd = joint_qd[w, BASE_DOFS + j]
    tau = wp.clamp(p.kp * (q_star - q) - p.kd * qd, -p.torque_limit, p.torque_limit)
    if not wp.isfinite(tau):
        tau = 0.0
    joint_f[w, BASE_DOFS + j] = tau
    wp.atomic_add(torque_sq_sum, w, tau * tau)


__all__ = ["NUM_JOINTS", "ControlParams", "action_kernel", "pd_torque_kernel"]
