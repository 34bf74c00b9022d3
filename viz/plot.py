"""The paper's top-down figure ("diversity_sim") with matplotlib: one line per skill and seed, yaw arrows along
it, the box as a black square, the targets as black circles."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dominic_newton.terrains.geometry import box_footprints

from .colors import skill_color_hex


def _check_trajectories(xy, yaw) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.ndim != 4 or xy.shape[-1] != 2:
        raise ValueError(f"xy must have shape [S, E, T, 2], got {xy.shape}")
    if yaw.shape != xy.shape[:3]:
        raise ValueError(f"yaw must have shape {xy.shape[:3]} (= xy's [S, E, T]), got {yaw.shape}")
    return xy, yaw


def plot_skill_trajectories(
    xy,
    yaw,
    *,
    targets=None,
    boxes=None,
    arrow_every: int = 15,
    arrow_length: float = 0.15,
    title: str | None = None,
    path: str | Path | None = None,
    figsize: tuple[float, float] = (6.0, 6.0),
    dpi: int = 100,
):
    """Draw the top-down trajectories of every skill; save a PNG when ``path`` is given.

    Args:
        xy: base positions [S, E, T, 2] (m), S skills, E seeds, T steps.
        yaw: base yaw [S, E, T] (rad).
        targets: target positions [S, E, 2] or [K, 2] (m), drawn as black circles; None draws none.
        boxes: obstacles [K, 7] (cx, cy, cz, sx, sy, sz, yaw) as the terrain stores them (or [K, 6] with yaw 0),
            drawn as black footprints.
        arrow_every: one yaw arrow every this many steps (>= 1).
        arrow_length: arrow length (m).
        title: figure title.
        path: where to write the PNG; None writes nothing.
        figsize: figure size (inches).
        dpi: dots per inch of the PNG.

    Returns:
        The matplotlib ``Figure``: its axes hold exactly S * E trajectory lines (``ax.lines``), one quiver per line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    xy, yaw = _check_trajectories(xy, yaw)
    if arrow_every < 1:
        raise ValueError(f"arrow_every must be >= 1, got {arrow_every}")
    num_skills, num_seeds = xy.shape[:2]

    fig, ax = plt.subplots(figsize=figsize, dpi=dpi)
    if boxes is not None:
        for corners in box_footprints(boxes):
            ax.add_patch(Polygon(corners, closed=True, color="black", zorder=1))
    for z in range(num_skills):
        color = skill_color_hex(z)
        for e in range(num_seeds):
            p = xy[z, e]
            ax.plot(p[:, 0], p[:, 1], color=color, lw=1.5, zorder=2, label=f"skill {z}" if e == 0 else None)
            idx = np.arange(0, p.shape[0], arrow_every)
            ax.quiver(
                p[idx, 0],
                p[idx, 1],
                np.cos(yaw[z, e, idx]) * arrow_length,
                np.sin(yaw[z, e, idx]) * arrow_length,
                color=color,
                angles="xy",
                scale_units="xy",
                scale=1.0,
                width=0.004,
                zorder=3,
            )
    if targets is not None:
        t = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
        t = np.unique(np.round(t, 6), axis=0)
        ax.scatter(t[:, 0], t[:, 1], s=120, facecolors="none", edgecolors="black", linewidths=2.0, zorder=4)
    # Square limits around everything drawn, padded, so the box sits in context as in the paper's figure.
    pts = [xy.reshape(-1, 2)]
    if boxes is not None:
        pts.append(box_footprints(boxes).reshape(-1, 2))
    if targets is not None:
        pts.append(np.asarray(targets, dtype=np.float64).reshape(-1, 2))
    pts = np.concatenate(pts)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts):
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        center, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.5
        ax.set_xlim(center[0] - half, center[0] + half)
        ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_aspect("equal")
    ax.set_axisbelow(True)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize="small", ncol=2)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    return fig
