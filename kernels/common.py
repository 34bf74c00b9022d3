"""Small Warp helpers shared by the kernel families (frames, angles, the paper's exp kernel).

Random numbers: each world owns a ``wp.uint32`` state in a device array; a kernel loads it, draws with
``wp.randf(state)`` inline (a ``@wp.func`` receives the state by value, so draws inside one would not advance
the caller's state), and stores it back. That keeps every kernel replayable inside a CUDA graph.
"""

import warp as wp

# Free-joint layout of one world in Newton's generalized coordinates:
# joint_q = [p_w (3), q_w (4, xyzw), 12 joint angles], joint_qd = [v_com_w (3), omega_w (3), 12 joint rates].
BASE_COORDS = 7
BASE_DOFS = 6
NUM_JOINTS = 12


@wp.func
def base_quat(joint_q: wp.array2d[float], w: int) -> wp.quat:
    return wp.quat(joint_q[w, 3], joint_q[w, 4], joint_q[w, 5], joint_q[w, 6])


@wp.func
def base_pos(joint_q: wp.array2d[float], w: int) -> wp.vec3:
    return wp.vec3(joint_q[w, 0], joint_q[w, 1], joint_q[w, 2])


@wp.func
def yaw_of(q: wp.quat) -> float:
    """Heading of a unit quaternion (x, y, z, w) about world z [rad]."""
    return wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))


@wp.func
def wrap_to_pi(a: float) -> float:
    return wp.atan2(wp.sin(a), wp.cos(a))


@wp.func
def yaw_frame(v_w: wp.vec3, yaw: float) -> wp.vec3:
    """Rotate a world vector into the base's yaw frame (heading only, no roll or pitch)."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec3(c * v_w[0] + s * v_w[1], -s * v_w[0] + c * v_w[1], v_w[2])


@wp.func
def exp_sq(x: float, sigma: float) -> float:
    """The paper's term kernel r_x = exp(-(x / sigma)^2)."""
    y = x / sigma
    return wp.exp(-y * y)
