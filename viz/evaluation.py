"""The paper's skill evaluation as pure NumPy: which side of the box a skill passed, success, returns, diversity.

Nothing here touches the simulator or Torch; ``examples/play_skills.py`` and the training logger feed it arrays
copied to the host once per evaluation.

Conventions: positions in metres in the world frame, yaw in radians, ``S`` skills, ``E`` seeds (episodes per skill),
``T`` policy steps, ``G`` reward groups, ``D`` successor-feature dimension.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BOX_SIDES: tuple[str, ...] = ("over", "left", "right", "none")
"""Outcomes of :func:`classify_box_side`."""

V_STAR_EPS: float = 1e-6
"""Expert values with |v*| at or below this give no percentage (NaN)."""

SUCCESS_RADIUS_M: float = 0.25
"""A skill reached its target when the final base-target distance is below this (metres; SPEC.md)."""


def _as_xy(name: str, value, shape: tuple[int, ...] = (2,)) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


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


def success(final_distance, *, radius: float = SUCCESS_RADIUS_M) -> np.ndarray:
    """Boolean array, True where the final base-target distance (m) is below ``radius`` (m)."""
    if radius <= 0.0:
        raise ValueError(f"radius must be > 0, got {radius}")
    return np.asarray(final_distance, dtype=np.float64) < radius


def discounted_return_to_go(rewards, gamma: float) -> np.ndarray:
    """Monte-Carlo return from every step of a fixed-length episode, not bootstrapped at the end.

    ``G_t = r_t + gamma G_{t+1}``, ``G_T = 0`` (time-outs are not bootstrapped, SPEC.md).

    Args:
        rewards: [..., T, G] rewards per step and group.
        gamma: discount in [0, 1].

    Returns:
        [..., T, G] float64.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    r = np.asarray(rewards, dtype=np.float64)
    if r.ndim < 2:
        raise ValueError(f"rewards must have shape [..., T, G], got {r.shape}")
    out = np.empty_like(r)
    acc = np.zeros(r.shape[:-2] + r.shape[-1:])
    for t in range(r.shape[-2] - 1, -1, -1):
        acc = r[..., t, :] + gamma * acc
        out[..., t, :] = acc
    return out


def psi_diversity(psi) -> tuple[float, np.ndarray]:
    """The paper's diversity: mean over skills of the distance from psi^z to its nearest other psi^k.

    Args:
        psi: successor features [S >= 2, D].

    Returns:
        (diversity, nearest [S]) with ``nearest[z] = min_{k != z} ||psi^z - psi^k||``.
    """
    p = np.asarray(psi, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 2:
        raise ValueError(f"psi must have shape [S >= 2, D], got {p.shape}")
    dist = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    np.fill_diagonal(dist, np.inf)
    nearest = dist.min(axis=1)
    return float(nearest.mean()), nearest


@dataclass(kw_only=True)
class SkillSummary:
    """Evaluation of one skill over its seeds."""

    skill: int
    """Skill index z."""
    success_rate: float
    """Fraction of seeds whose final distance is below the success radius."""
    final_distance_mean: float
    """Mean final base-target distance (m)."""
    final_distance_std: float
    """Standard deviation of the final distance over seeds (m)."""
    value: np.ndarray
    """[G] mean over seeds and visited states of the discounted return-to-go per group."""
    value_pct: np.ndarray | None
    """[G] ``100 * value / v*`` per group (NaN where |v*| <= V_STAR_EPS), or None without the expert's v*."""
    sides: dict[str, int] | None = None
    """How many seeds passed the box over / left / right / none of these; None without a box."""
    psi_nearest: float | None = None
    """Distance from this skill's psi to the nearest other skill's psi, or None."""


def summarize_skills(
    *,
    final_distance,
    rewards,
    gamma: float,
    sides: list[list[str]] | None = None,
    v_star=None,
    psi=None,
    success_radius: float = SUCCESS_RADIUS_M,
) -> list[SkillSummary]:
    """Per-skill rows of the evaluation table.

    The value per group is the Monte-Carlo analogue of what the learner constrains: the discounted return-to-go
    averaged over every visited state of the episode (:func:`discounted_return_to_go`), then over seeds; as a
    percentage of the expert's v* it reads like the paper's "% of the expert's return".

    Args:
        final_distance: [S, E] final base-target distance (m).
        rewards: [S, E, T, G] rewards per step.
        gamma: discount of the values (the learner's gamma).
        sides: [S][E] outcomes of :func:`classify_box_side`, or None.
        v_star: [G] the expert's values, or None.
        psi: [S, D] successor features, or None.
        success_radius: success threshold (m).
    """
    fd = np.asarray(final_distance, dtype=np.float64)
    r = np.asarray(rewards, dtype=np.float64)
    if fd.ndim != 2:
        raise ValueError(f"final_distance must have shape [S, E], got {fd.shape}")
    if r.ndim != 4 or r.shape[:2] != fd.shape:
        raise ValueError(f"rewards must have shape [S, E, T, G] with [S, E] = {fd.shape}, got {r.shape}")
    num_skills = fd.shape[0]
    values = discounted_return_to_go(r, gamma).mean(axis=(1, 2))  # [S, G]
    vs = None
    if v_star is not None:
        vs = np.asarray(v_star, dtype=np.float64)
        if vs.shape != (r.shape[-1],):
            raise ValueError(f"v_star must have shape [{r.shape[-1]}], got {vs.shape}")
    if sides is not None and (len(sides) != num_skills or any(len(s) != fd.shape[1] for s in sides)):
        raise ValueError(f"sides must be [S={num_skills}][E={fd.shape[1]}] lists")
    nearest = None
    if psi is not None:
        p = np.asarray(psi)
        if p.shape[0] != num_skills:
            raise ValueError(f"psi must have {num_skills} rows, got shape {p.shape}")
        _, nearest = psi_diversity(p)
    ok = success(fd, radius=success_radius)
    rows = []
    for z in range(num_skills):
        counts = None
        if sides is not None:
            counts = {k: 0 for k in BOX_SIDES}
            for side in sides[z]:
                if side not in counts:
                    raise ValueError(f"sides[{z}] holds {side!r}; allowed: {BOX_SIDES}")
                counts[side] += 1
        pct = None
        if vs is not None:
            # A v* of (about) zero has no meaningful percentage: NaN, shown as "-".
            with np.errstate(divide="ignore", invalid="ignore"):
                pct = np.where(np.abs(vs) > V_STAR_EPS, 100.0 * values[z] / vs, np.nan)
        rows.append(
            SkillSummary(
                skill=z,
                success_rate=float(ok[z].mean()),
                final_distance_mean=float(fd[z].mean()),
                final_distance_std=float(fd[z].std()),
                value=values[z],
                value_pct=pct,
                sides=counts,
                psi_nearest=None if nearest is None else float(nearest[z]),
            )
        )
    return rows


def fmt_value(v: float, pct: bool) -> str:
    """A value or percentage for the table; "-" for NaN / inf."""
    if not np.isfinite(v):
        return "-"
    return f"{v:.0f}%" if pct else f"{v:.2f}"


def summary_table(rows: list[SkillSummary], group_names: tuple[str, ...], *, title: str = "Skills"):
    """A ``rich.table.Table`` of :func:`summarize_skills` rows (one line per skill plus the mean)."""
    from rich.table import Table

    from .colors import skill_color_hex

    table = Table(title=title)
    table.add_column("skill")
    table.add_column("success", justify="right")
    table.add_column("final dist [m]", justify="right")
    pct = rows and rows[0].value_pct is not None
    for g in group_names:
        table.add_column(f"{g} [% v*]" if pct else f"{g} value", justify="right")
    for side in BOX_SIDES:
        table.add_column(side, justify="right")
    table.add_column("psi nearest", justify="right")

    def fmt_groups(row: SkillSummary) -> list[str]:
        vals = row.value_pct if row.value_pct is not None else row.value
        return [fmt_value(v, pct) for v in vals]

    for row in rows:
        color = skill_color_hex(row.skill)
        table.add_row(
            f"[{color}]skill {row.skill}[/]",
            f"{100 * row.success_rate:.0f}%",
            f"{row.final_distance_mean:.2f} ± {row.final_distance_std:.2f}",
            *fmt_groups(row),
            *[str(row.sides[s]) if row.sides is not None else "-" for s in BOX_SIDES],
            "-" if row.psi_nearest is None else f"{row.psi_nearest:.3f}",
        )
    if rows:
        mean_vals = np.mean([r.value_pct if pct else r.value for r in rows], axis=0)
        nearest = [r.psi_nearest for r in rows if r.psi_nearest is not None]
        table.add_section()
        table.add_row(
            "all",
            f"{100 * np.mean([r.success_rate for r in rows]):.0f}%",
            f"{np.mean([r.final_distance_mean for r in rows]):.2f}",
            *[fmt_value(v, pct) for v in mean_vals],
            *[str(sum(r.sides[s] for r in rows)) if rows[0].sides is not None else "-" for s in BOX_SIDES],
            f"div {np.mean(nearest):.3f}" if nearest else "-",
        )
    return table
