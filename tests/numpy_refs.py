"""NumPy references shared by the kernel tests."""

import numpy as np


def quat_from_rpy(roll, pitch, yaw):
    """Quaternion (x, y, z, w) of R = R_z(yaw) R_y(pitch) R_x(roll), broadcast over the angles' shape."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )
