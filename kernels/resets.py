"""Terminations, time-outs, the curriculum, masked resets, pushes and evaluation placement.

Everything works by mask: a kernel runs over all worlds and touches only those whose flag is set, so nothing is
read back to the host and the other worlds stay bit-for-bit untouched.
"""

import warp as wp

from dominic_newton.kernels.height_scan import terrain_height

from .common import BASE_COORDS, BASE_DOFS, NUM_JOINTS, base_pos


@wp.struct
class ResetParams:
    """What the reset, termination, curriculum and push kernels read from the config (``LocalNavEnvCfg``; SI units)."""

    spawn_xy: float  # +- half-width of the spawn square around the tile centre [m]
    spawn_height: float  # base height above the terrain at spawn [m]
    joint_pos_noise: float  # +- joint angle noise [rad]
    joint_vel_noise: float  # +- joint velocity noise [rad/s]
    base_vel_noise: float  # +- base linear [m/s] and angular [rad/s] velocity noise, each axis
    target_area_uniform: int  # 1: target radius uniform in the ring's area, 0: uniform in radius
    terrain_probe_3x3: int  # 1: spawn above the highest, fall below the lowest of 3 x 3 points; 0: the centre point
    target_radius_min: float  # target ring inner radius [m]
    target_radius_max: float  # target ring outer radius [m]
    target_height: float  # target height above the terrain [m] (the nominal base height)
    min_base_height: float  # termination: base lower than terrain + this [m]
    max_base_speed: float  # blow-up: base speed above this [m/s] counts as a non-finite state
    curriculum: int  # 1: move rows at episode ends, 0: keep them
    curriculum_spread: int  # 1: past the last row a robot is finished: a random tile at every reset; 0: clamp
    curriculum_up_distance: float  # final distance below this moves a row up [m] (the reach radius)
    curriculum_down_distance: float  # final distance above this moves a row down [m]
    push_interval: int  # policy steps between pushes; 0: no pushes
    push_lin_vel: float  # +- push on the planar base velocity [m/s]
    push_ang_vel: float  # +- push on the base angular velocity [rad/s]


PROBE_SPACING = 0.1
"""Spacing of the 3 x 3 terrain probe points under the base [m] (the authors' height-field cells)."""


@wp.func
def terrain_under_base(mesh_id: wp.uint64, x: float, y: float, z_top: float, probe_3x3: int, highest: int) -> float:
    """Terrain height under a base at (x, y) [m]: with ``probe_3x3`` the highest (``highest`` = 1) or lowest of the
    3 x 3 points PROBE_SPACING apart around it, else the point under the centre."""
    h = terrain_height(mesh_id, x, y, z_top)
    if probe_3x3 != 0:
        for i in range(-1, 2):
            for j in range(-1, 2):
                hk = terrain_height(mesh_id, x + float(i) * PROBE_SPACING, y + float(j) * PROBE_SPACING, z_top)
                if highest != 0:
                    h = wp.max(h, hk)
                else:
                    h = wp.min(h, hk)
    return h


@wp.kernel
def termination_kernel(
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    mesh_id: wp.uint64,
    z_top: float,
    bounds_lo: wp.vec2,
    bounds_hi: wp.vec2,
    max_episode_length: int,
    params: wp.array[ResetParams],
    # in/out
    episode_step: wp.array[wp.int32],
    # out
    valid: wp.array[wp.bool],
    time_outs: wp.array[wp.bool],
    nonfinite: wp.array[wp.bool],
    dones: wp.array[wp.bool],
):
    """Advance the episode clock and decide who ends: a fall (base below terrain + 0.1 m, the terrain being the lowest
    of the 3 x 3 probe points, ``terrain_under_base``), a time-out (300 steps)
    or a physics blow-up (non-finite state, a base faster than ``max_base_speed`` or outside the terrain's bounds)."""
    w = wp.tid()
    episode_step[w] = episode_step[w] + 1
    ok = bool(True)
    for k in range(joint_q.shape[1]):
        if not wp.isfinite(joint_q[w, k]):
            ok = False
    for k in range(joint_qd.shape[1]):
        if not wp.isfinite(joint_qd[w, k]):
            ok = False
    fell = bool(False)
    p = params[0]
    if ok:
        pos = base_pos(joint_q, w)
        speed = wp.length(wp.vec3(joint_qd[w, 0], joint_qd[w, 1], joint_qd[w, 2]))
        if speed > p.max_base_speed:
            ok = False
        if pos[0] < bounds_lo[0] or pos[1] < bounds_lo[1] or pos[0] > bounds_hi[0] or pos[1] > bounds_hi[1]:
            ok = False
        if ok:
            ground = terrain_under_base(mesh_id, pos[0], pos[1], z_top, p.terrain_probe_3x3, 0)
            fell = pos[2] < ground + p.min_base_height
    out = episode_step[w] >= max_episode_length
    valid[w] = ok
    nonfinite[w] = not ok
    time_outs[w] = out and ok and (not fell)
    dones[w] = fell or out or (not ok)


@wp.kernel
def curriculum_kernel(
    dones: wp.array[wp.bool],
    valid: wp.array[wp.bool],
    target_distance: wp.array[float],
    rows: int,
    cols: int,
    seed: wp.array[wp.int32],
    rng_world: wp.array[wp.int32],
    params: wp.array[ResetParams],
    # in/out
    env_row: wp.array[wp.int32],
    env_col: wp.array[wp.int32],
    env_finished: wp.array[wp.bool],
):
    """At an episode's end: up one difficulty row when it ended within the reach radius of the target, down when
    farther than ``curriculum_down_distance`` (``terrains.curriculum``). Below row 0 a robot stays on row 0; past the
    last row it is clamped there, or with ``curriculum_spread`` it is finished: from then on every reset puts it on
    a uniformly drawn row and column (the authors' curriculum)."""
    w = wp.tid()
    p = params[0]
    if p.curriculum == 0 or not dones[w] or not valid[w]:
        return
    d = target_distance[w]
    r = env_row[w]
    if d < p.curriculum_up_distance:
        r = r + 1
    elif d > p.curriculum_down_distance:
        r = r - 1
    if p.curriculum_spread != 0 and r >= rows:
        env_finished[w] = True
    if env_finished[w]:
        state = wp.rand_init(seed[0] * 7919 + 3, rng_world[w])
        env_row[w] = wp.min(int(wp.randf(state) * float(rows)), rows - 1)
        env_col[w] = wp.min(int(wp.randf(state) * float(cols)), cols - 1)
    else:
        env_row[w] = wp.clamp(r, 0, rows - 1)


@wp.func
def place_base(joint_q: wp.array2d[float], joint_qd: wp.array2d[float], w: int, p: wp.vec3, yaw: float):
    """Base of world ``w`` at ``p`` with heading ``yaw``, level and at rest."""
    rot = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    for k in range(3):
        joint_q[w, k] = p[k]
    for k in range(4):
        joint_q[w, 3 + k] = rot[k]
    for k in range(BASE_DOFS):
        joint_qd[w, k] = 0.0


@wp.func
def clear_action_history(
    default_q: wp.array[float],
    w: int,
    j: int,
    last_actions: wp.array2d[float],
    target_prev: wp.array2d[float],
    target_curr: wp.array2d[float],
):
    """A fresh episode starts with no previous action and the default pose as the (delayed) joint target."""
    last_actions[w, j] = 0.0
    target_prev[w, j] = default_q[j]
    target_curr[w, j] = default_q[j]


@wp.kernel
def reset_kernel(
    mask: wp.array[wp.bool],
    seed: wp.array[wp.int32],
    rng_world: wp.array[wp.int32],
    salt: int,
    mesh_id: wp.uint64,
    z_top: float,
    tile_origins: wp.array2d[wp.vec3],
    env_row: wp.array[wp.int32],
    env_col: wp.array[wp.int32],
    default_q: wp.array[float],
    params: wp.array[ResetParams],
    random_episode_start: int,
    max_episode_length: int,
    # out (only masked worlds are written)
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    target_pos_w: wp.array[wp.vec3],
    target_yaw: wp.array[float],
    episode_step: wp.array[wp.int32],
    last_actions: wp.array2d[float],
    target_prev: wp.array2d[float],
    target_curr: wp.array2d[float],
):
    """Spawn world ``w`` afresh on its tile: xy +-2 m around the tile centre, random yaw, 0.4 m above the terrain (its
    highest 3 x 3 probe point, ``terrain_under_base``), joints default +-0.5 rad, base velocities +-0.5 m/s and
    rad/s on each axis, the target on a 1-4 m ring (uniform in its area) at a uniform direction and yaw (the defaults
    of ``ResetParams``' config fields, docs/method.md)."""
    w = wp.tid()
    if not mask[w]:
        return
    p = params[0]
    state = wp.rand_init(seed[0] * 7919 + salt, rng_world[w])
    origin = tile_origins[env_row[w], env_col[w]]
    xy = p.spawn_xy
    x = origin[0] + xy * (2.0 * wp.randf(state) - 1.0)
    y = origin[1] + xy * (2.0 * wp.randf(state) - 1.0)
    yaw = wp.pi * (2.0 * wp.randf(state) - 1.0)
    z = terrain_under_base(mesh_id, x, y, z_top, p.terrain_probe_3x3, 1) + p.spawn_height
    place_base(joint_q, joint_qd, w, wp.vec3(x, y, z), yaw)
    if p.base_vel_noise > 0.0:  # (no draws without it: the joint and target draws keep their streams)
        for k in range(BASE_DOFS):
            joint_qd[w, k] = p.base_vel_noise * (2.0 * wp.randf(state) - 1.0)
    for j in range(NUM_JOINTS):
        joint_q[w, BASE_COORDS + j] = default_q[j] + p.joint_pos_noise * (2.0 * wp.randf(state) - 1.0)
        joint_qd[w, BASE_DOFS + j] = p.joint_vel_noise * (2.0 * wp.randf(state) - 1.0)
        clear_action_history(default_q, w, j, last_actions, target_prev, target_curr)
    u = wp.randf(state)
    r0 = p.target_radius_min
    r1 = p.target_radius_max
    r = r0 + (r1 - r0) * u
    if p.target_area_uniform != 0:
        r = wp.sqrt(r0 * r0 + (r1 * r1 - r0 * r0) * u)  # P(radius < r) proportional to the ring's area inside r
    heading = wp.pi * (2.0 * wp.randf(state) - 1.0)
    tx = x + r * wp.cos(heading)
    ty = y + r * wp.sin(heading)
    target_pos_w[w] = wp.vec3(tx, ty, terrain_height(mesh_id, tx, ty, z_top) + p.target_height)
    target_yaw[w] = wp.pi * (2.0 * wp.randf(state) - 1.0)
    start = int(0)
    if random_episode_start != 0:
        # spread the first episodes over the horizon so the batch does not see every world at one phase
        start = int(wp.randf(state) * float(max_episode_length))
    episode_step[w] = start


@wp.kernel
def place_kernel(
    base_pos_w: wp.array[wp.vec3],
    base_yaw: wp.array[float],
    target_pos: wp.array[wp.vec3],
    target_yaw_in: wp.array[float],
    default_q: wp.array[float],
    # out
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    target_pos_w: wp.array[wp.vec3],
    target_yaw: wp.array[float],
    episode_step: wp.array[wp.int32],
    last_actions: wp.array2d[float],
    target_prev: wp.array2d[float],
    target_curr: wp.array2d[float],
):
    """Evaluation placement: every world at a given pose, default joints at rest, a given target."""
    w = wp.tid()
    place_base(joint_q, joint_qd, w, base_pos_w[w], base_yaw[w])
    for j in range(NUM_JOINTS):
        joint_q[w, BASE_COORDS + j] = default_q[j]
        joint_qd[w, BASE_DOFS + j] = 0.0
        clear_action_history(default_q, w, j, last_actions, target_prev, target_curr)
    target_pos_w[w] = target_pos[w]
    target_yaw[w] = target_yaw_in[w]
    episode_step[w] = 0


@wp.kernel
def push_kernel(
    episode_step: wp.array[wp.int32],
    seed: wp.array[wp.int32],
    rng_world: wp.array[wp.int32],
    params: wp.array[ResetParams],
    # in/out
    joint_qd: wp.array2d[float],
):
    """Every ``push_interval`` policy steps of its episode a world's base gets a velocity kick (defaults: every 2 s,
    up to 0.5 m/s planar and 0.5 rad/s angular)."""
    w = wp.tid()
    p = params[0]
    t = episode_step[w]
    interval = p.push_interval
    if interval <= 0 or t == 0 or t % interval != 0:
        return
    state = wp.rand_init(seed[0] * 104729 + 17, rng_world[w])
    lin = p.push_lin_vel
    ang = p.push_ang_vel
    joint_qd[w, 0] = joint_qd[w, 0] + lin * (2.0 * wp.randf(state) - 1.0)
    joint_qd[w, 1] = joint_qd[w, 1] + lin * (2.0 * wp.randf(state) - 1.0)
    for k in range(3):
        joint_qd[w, 3 + k] = joint_qd[w, 3 + k] + ang * (2.0 * wp.randf(state) - 1.0)


__all__ = [
    "ResetParams",
    "curriculum_kernel",
    "place_kernel",
    "push_kernel",
    "reset_kernel",
    "termination_kernel",
]
