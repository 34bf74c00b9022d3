"""Diversity features phi(s) (paper, "Diversity Measures"; docs/method.md, "Diversity features").

- ``velocity_direction`` (3): the base velocity direction in the base frame, v_b / max(|v_b|, v_min): a unit vector
  while the robot moves faster than ``v_min`` (5 cm/s), shrinking to 0 at rest instead of amplifying noise.
- ``velocity_joints`` (15): the base velocity in the base frame [m/s] (3) and the joint angles relative to the
  default pose [rad] (12), for the controllability study.
"""

import warp as wp

from dominic_newton.env_cfg import FEATURE_KINDS

from .common import BASE_COORDS, NUM_JOINTS, base_quat

FEATURE_DIMS = dict(zip(FEATURE_KINDS, (3, 15), strict=True))
"""Dimension d of each feature map (the kernel's ``kind`` is the map's index in ``FEATURE_KINDS``)."""
FEATURE_IDS = {kind: i for i, kind in enumerate(FEATURE_KINDS)}
MIN_SPEED = 0.05


@wp.kernel
def features_kernel(
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    default_q: wp.array[float],
    kind: int,
    valid: wp.array[wp.bool],
    # out
    phi: wp.array2d[float],
):
    w = wp.tid()
    if not valid[w]:
        for k in range(phi.shape[1]):
            phi[w, k] = 0.0
        return
    q = base_quat(joint_q, w)
    v_b = wp.quat_rotate_inv(q, wp.vec3(joint_qd[w, 0], joint_qd[w, 1], joint_qd[w, 2]))
    if kind == 0:
        d = v_b / wp.max(wp.length(v_b), MIN_SPEED)
        phi[w, 0] = d[0]
        phi[w, 1] = d[1]
        phi[w, 2] = d[2]
    else:
        phi[w, 0] = v_b[0]
        phi[w, 1] = v_b[1]
        phi[w, 2] = v_b[2]
        for j in range(NUM_JOINTS):
            phi[w, 3 + j] = joint_q[w, BASE_COORDS + j] - default_q[j]


__all__ = ["FEATURE_DIMS", "FEATURE_IDS", "MIN_SPEED", "features_kernel"]
