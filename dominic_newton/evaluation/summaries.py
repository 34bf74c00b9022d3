"""Per-skill summaries, NumPy on the host rollouts: success, how each episode ended (:func:`episode_outcomes`), the
side of the box it took (:func:`box_sides`), the value per reward group against the expert's v*
(:func:`summarize_skills`) and the diversity of psi (:func:`psi_diversity`, :func:`monte_carlo_psi`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dominic_newton.terrains.geometry import classify_box_side, side_counts

from .rollouts import SkillRollouts
from .scenarios import EvalScenario

V_STAR_EPS: float = 1e-6
"""Expert values with |v*| at or below this give no percentage (NaN)."""


def success(final_distance, *, radius: float) -> np.ndarray:
    """Boolean array, True where the final base-target distance (m) is below ``radius`` (m; the env's
    ``reach_radius``)."""
    if radius <= 0.0:
        raise ValueError(f"radius must be > 0, got {radius}")
    return np.asarray(final_distance, dtype=np.float64) < radius


@dataclass
class EpisodeOutcomes:
    """How each episode ended, [S, E]: every episode is exactly one of reached (final distance below the reach
    radius), fell (terminated away from the target) and short (timed out away from it)."""

    reached: np.ndarray
    fell: np.ndarray
    short: np.ndarray
    fell_on_box: np.ndarray
    """Fell with its base over a box (the terrain under it higher than the ground)."""
    arrival_s: np.ndarray
    """Time [s] of the first step that ended within the reach radius; NaN where none did."""
    end_s: np.ndarray
    """Time [s] at which the episode ended (the fall, or the time-out)."""
    final_distance: np.ndarray


def episode_outcomes(rollouts: SkillRollouts, terrain, *, radius: float) -> EpisodeOutcomes:
    """:class:`EpisodeOutcomes` of ``rollouts`` on ``terrain`` (its ``height_at``), success radius ``radius`` [m]."""
    reached = success(rollouts.final_distance, radius=radius)
    fell = rollouts.terminated & ~reached
    within = rollouts.target_distance < radius  # [S, E, T], after each step
    first = within.argmax(axis=-1)
    arrival = np.where(within.any(axis=-1), (first + 1) * rollouts.dt, np.nan)
    last = rollouts.episode_steps - 1
    end_xy = np.take_along_axis(rollouts.xy, last[..., None, None], axis=2)[..., 0, :]
    over_box = np.asarray(terrain.height_at(end_xy)).reshape(last.shape) > 0.0
    return EpisodeOutcomes(
        reached=reached,
        fell=fell,
        short=~reached & ~fell,
        fell_on_box=fell & over_box,
        arrival_s=arrival,
        end_s=rollouts.episode_steps * rollouts.dt,
        final_distance=rollouts.final_distance,
    )


def box_sides(rollouts: SkillRollouts, scenario: EvalScenario) -> list[list[str]] | None:
    """:func:`classify_box_side` of every episode, [S][E]; None without a box."""
    if scenario.boxes is None:
        return None
    s, e = scenario.num_skills, scenario.num_seeds
    boxes = scenario.boxes.reshape(s, e, 7)
    return [
        [
            classify_box_side(
                rollouts.xy[i, j],
                boxes[i, j, :2],
                boxes[i, j, 3:5],
                rollouts.start_xy[i, j],
                rollouts.target_xy[i, j],
                box_yaw=float(boxes[i, j, 6]),
            )
            for j in range(e)
        ]
        for i in range(s)
    ]


def monte_carlo_psi(rollouts: SkillRollouts, gamma_sf: float) -> np.ndarray:
    """psi^z measured in the rollouts [S, d]: mean over seeds of sum_t gamma_sf^t phi(s_{t+1}) (what the SF network
    predicts at the start, eq. FE_SFs, up to the episode's truncation)."""
    if not 0.0 <= gamma_sf < 1.0:
        raise ValueError(f"gamma_sf must be in [0, 1), got {gamma_sf}")
    t = rollouts.features.shape[2]
    w = gamma_sf ** np.arange(t)
    return np.einsum("setd,t->sed", rollouts.features, w).mean(axis=1)


def discounted_return_to_go(rewards, gamma: float) -> np.ndarray:
    """Monte-Carlo return from every step of a fixed-length episode, not bootstrapped at the end.

    ``G_t = r_t + gamma G_{t+1}``, ``G_T = 0`` (time-outs are not bootstrapped, docs/method.md).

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
    success_radius: float,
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
        success_radius: success threshold (m): the env's ``reach_radius``.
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
        counts = None if sides is None else side_counts(sides[z], name=f"sides[{z}]")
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
