"""Terrain curriculum (docs/method.md): after an episode a robot moves one row (difficulty level) up when its final
distance to the target is below the reach radius (0.25 m, ``LocalNavEnvCfg.reach_radius``), one row down when it is
above 2.0 m, and stays otherwise; rows are clamped to [0, rows - 1]. This NumPy function is the reference; the
environment applies the same rule on the device:

    row' = clip(row + [dist < up_distance] - [dist > down_distance], 0, rows - 1)
"""

from __future__ import annotations

import numpy as np

CURRICULUM_DOWN_DISTANCE = 2.0
"""Final distance to the target [m] above which a robot moves one difficulty row down."""


def curriculum_update(
    row: np.ndarray | int,
    final_distance: np.ndarray | float,
    rows: int,
    *,
    up_distance: float,
    down_distance: float = CURRICULUM_DOWN_DISTANCE,
) -> np.ndarray:
    """New difficulty row of each robot.

    Args:
        row: int [N] (or scalar) current row in [0, rows - 1].
        final_distance: float [N] (or scalar) distance base -> target at the end of the episode [m].
        rows: number of rows (>= 1).
        up_distance: the reach radius [m]; down_distance [m], at least up_distance.

    Returns:
        int64 [N] (or a 0-d array): clip(row + (d < up) - (d > down), 0, rows - 1).
    """
    if rows < 1:
        raise ValueError(f"rows = {rows!r} is invalid: allowed an integer >= 1")
    if not up_distance <= down_distance:
        raise ValueError(
            f"up_distance = {up_distance!r} is invalid: allowed a value <= down_distance = {down_distance}"
        )
    row = np.asarray(row, dtype=np.int64)
    dist = np.asarray(final_distance, dtype=np.float64)
    step = (dist < up_distance).astype(np.int64) - (dist > down_distance).astype(np.int64)
    return np.clip(row + step, 0, rows - 1)
