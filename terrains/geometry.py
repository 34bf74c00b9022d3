"""Box geometry of the terrains' obstacles: footprints, which boxes lie near a path, and which way a path got past a
box (``over`` / ``left`` / ``right`` / ``none``), in NumPy.

Boxes follow the terrain's convention (``Terrain.boxes``): rows (cx, cy, cz, sx, sy, sz, yaw), centre and side
lengths in metres, yaw about z in radians; rows of 6 mean yaw 0. Positions are world-frame xy [m].
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["BOX_SIDES", "as_boxes", "boxes_near", "box_footprints", "classify_box_side", "side_counts"]

BOX_SIDES: tuple[str, ...] = ("over", "left", "right", "none")
"""Outcomes of :func:`classify_box_side`."""


def as_boxes(boxes) -> np.ndarray:
    """Obstacles as [K, 7] (cx, cy, cz, sx, sy, sz, yaw) (m, rad), the terrain's convention; [K, 6] means yaw 0."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, 7))
    if b.ndim != 2 or b.shape[1] not in (6, 7):
        raise ValueError(f"boxes must have shape [K, 7] (centre xyz, size xyz, yaw) or [K, 6], got {b.shape}")
    if b.shape[1] == 6:
        b = np.concatenate([b, np.zeros((len(b), 1))], axis=1)
    return b


def box_footprints(boxes) -> np.ndarray:
    """Corners [K, 4, 2] (m, counter-clockwise) of the xy footprints of boxes [K, 7] or [K, 6]."""
    b = as_boxes(boxes)
    unit = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    local = unit[None] * b[:, None, 3:5]
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    # p_w = centre + R_z(yaw) p_local
    x = c * local[..., 0] - s * local[..., 1] + b[:, None, 0]
    y = s * local[..., 0] + c * local[..., 1] + b[:, None, 1]
    return np.stack([x, y], axis=-1)


def boxes_near(boxes, points, *, clearance: float) -> np.ndarray:
    """The rows of ``boxes`` [K, 7] or [K, 6] whose footprint may come within ``clearance`` [m, >= 0] of any of
    ``points`` [P, 2]: the centre closer than half the footprint's diagonal plus ``clearance``."""
    if clearance < 0.0:
        raise ValueError(f"clearance must be >= 0, got {clearance}")
    b = as_boxes(boxes)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    reach = 0.5 * np.hypot(b[:, 3], b[:, 4]) + clearance
    near = np.linalg.norm(b[:, None, :2] - pts[None, :, :], axis=-1).min(axis=1, initial=np.inf) < reach
    return b[near]


def _as_xy(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _polyline_hits_box(pts: np.ndarray, half: np.ndarray) -> bool:
    """Whether a polyline [T, 2] (box frame) touches the box |x| <= half[0], |y| <= half[1] (slab test)."""
    if np.any(np.all(np.abs(pts) <= half, axis=1)):
        return True
    p0, d = pts[:-1], pts[1:] - pts[:-1]
    # Segment p0 + t d, t in [0, 1], is inside slab k for t between (-h_k - p0_k) / d_k and (h_k - p0_k) / d_k.
    t_lo, t_hi = np.zeros(len(p0)), np.ones(len(p0))
    for k in range(2):
        moving = np.abs(d[:, k]) > 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (-half[k] - p0[:, k]) / d[:, k]
            b = (half[k] - p0[:, k]) / d[:, k]
        t_lo = np.where(moving, np.maximum(t_lo, np.minimum(a, b)), t_lo)
        t_hi = np.where(moving, np.minimum(t_hi, np.maximum(a, b)), t_hi)
        # A segment parallel to slab k is inside it everywhere or nowhere.
        t_hi = np.where(~moving & (np.abs(p0[:, k]) > half[k]), -1.0, t_hi)
    return bool(np.any(t_lo <= t_hi))


def classify_box_side(
    xy,
    box_center,
    box_size,
    start,
    target,
    *,
    box_yaw: float = 0.0,
    margin: float = 0.0,
) -> str:
    """Which way a base trajectory got past a box: ``"over"``, ``"left"``, ``"right"`` or ``"none"``.

    - ``"over"``: the trajectory (the polyline through its samples) touches the box footprint grown by
      ``margin``, i.e. the robot climbed onto the box.
    - ``"left"`` / ``"right"``: the trajectory crossed the line through the box centre perpendicular to the
      travel direction ``d = target - start`` outside the footprint; left / right as seen when facing along ``d``
      (left: ``d x (p - c) > 0``, the z component of the cross product).
    - ``"none"``: it did neither (stopped in front of the box or turned back before reaching its centre line).

    Args:
        xy: base positions [T, 2] (m), world frame, in time order.
        box_center: box centre [2] (m).
        box_size: box side lengths, a scalar or [2] (m), along the box's own x and y axes.
        start: spawn position [2] (m).
        target: target position [2] (m); must differ from ``start``.
        box_yaw: rotation of the box about z (rad).
        margin: grows the footprint by this much on every side (m, >= 0).
    """
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1:
        raise ValueError(f"xy must have shape [T >= 1, 2], got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("xy must be finite")
    c = _as_xy("box_center", box_center)
    size = np.broadcast_to(np.asarray(box_size, dtype=np.float64), (2,))
    if not np.all(size > 0.0):
        raise ValueError(f"box_size must be > 0, got {box_size}")
    if margin < 0.0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    p0 = _as_xy("start", start)
    p1 = _as_xy("target", target)
    travel = p1 - p0
    length = float(np.linalg.norm(travel))
    if length < 1e-9:
        raise ValueError(f"target must differ from start, got start={p0}, target={p1}")

    # Footprint test in the box frame: |R(-yaw) (p - c)| <= size / 2 + margin, per axis.
    rel = pts - c
    cy, sy = np.cos(box_yaw), np.sin(box_yaw)
    local = np.stack([cy * rel[:, 0] + sy * rel[:, 1], -sy * rel[:, 0] + cy * rel[:, 1]], axis=1)
    if _polyline_hits_box(local, 0.5 * size + margin):
        return "over"

    # Along-track s = d_hat . (p - c) and lateral l = d_hat x (p - c) (positive = left of the travel direction).
    d_hat = travel / length
    s = rel @ d_hat
    lateral = d_hat[0] * rel[:, 1] - d_hat[1] * rel[:, 0]
    crossing = np.nonzero((s[:-1] < 0.0) & (s[1:] >= 0.0))[0]
    if crossing.size == 0:
        return "none"
    i = int(crossing[0])
    # Linear interpolation of the lateral offset where s = 0 between samples i and i + 1.
    w = -s[i] / (s[i + 1] - s[i])
    l_cross = (1.0 - w) * lateral[i] + w * lateral[i + 1]
    return "left" if l_cross > 0.0 else "right"


def side_counts(sides: Iterable[str], *, name: str = "sides") -> dict[str, int]:
    """How many of ``sides`` (outcomes of :func:`classify_box_side`) are each of :data:`BOX_SIDES`; ``name`` names
    the argument in the error about an unknown outcome."""
    counts = {k: 0 for k in BOX_SIDES}
    for side in sides:
        if side not in counts:
            raise ValueError(f"{name} holds {side!r}; allowed: {BOX_SIDES}")
        counts[side] += 1
    return counts
