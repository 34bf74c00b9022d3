"""The paper's evaluation of skills in one place: scenes, scenarios, rollouts and per-skill summaries (success,
returns, the side of the box, psi diversity). ``examples/play_skills.py``, ``examples/sim2sim.py`` and the training
viewer evaluate through :class:`SkillEvaluator`; ``dominic_newton.viz`` only draws what it returns.

- The evaluation env is the run's own environment configuration with the scene's overrides on top
  (:func:`evaluation_env_cfg`): a run is evaluated in the env it trained in, whatever today's defaults are.
- Scenarios place every skill (:func:`eval_box_scenario`: the 1.4 m box between spawn and target;
  :func:`random_tile_scenario`), :func:`rollout_skills` runs one episode of every world and copies it to the host
  once, the rest is NumPy on those host arrays. The box geometry (footprints, the side of the box a path took) is
  ``dominic_newton.terrains.geometry``.

Conventions: positions in metres in the world frame, yaw in radians, ``S`` skills, ``E`` seeds (episodes per skill),
``T`` policy steps, ``G`` reward groups, ``D`` successor-feature dimension. World ``w = z * E + e`` of a scenario runs
skill ``z`` from seed ``e``. Torch and the env are imported inside the functions that need them.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dominic_newton.terrains.geometry import BOX_SIDES, as_boxes, classify_box_side, side_counts

if TYPE_CHECKING:
    from dominic_newton.terrains import Terrain

__all__ = [
    "EVAL_TERRAINS",
    "EpisodeOutcomes",
    "EvalScenario",
    "RunnerEvaluator",
    "SkillEvaluation",
    "SkillEvaluator",
    "SkillRollouts",
    "SkillSummary",
    "box_sides",
    "discounted_return_to_go",
    "episode_outcomes",
    "eval_box_scenario",
    "evaluation_env_cfg",
    "fit_lines",
    "format_outcomes",
    "format_summary",
    "monte_carlo_psi",
    "psi_diversity",
    "random_tile_scenario",
    "rollout_skills",
    "rotate_by_quat_xyzw",
    "success",
    "summarize_skills",
    "text_table",
]

EVAL_TERRAINS: tuple[str, ...] = ("eval_box", "boxes")
"""Evaluation scenes: ``eval_box``, the 1.4 m box between spawn and target (:func:`eval_box_scenario`); ``boxes``,
random tiles of a 4 x 4 grid of box tiles (:func:`random_tile_scenario`)."""


def evaluation_env_cfg(
    run_env_cfg, num_worlds: int, *, terrain: str = "eval_box", pushes: bool = False, seed=None, **fields
):
    """The run's environment configuration moved to the evaluation scene: ``num_worlds`` worlds on ``terrain`` (one
    of :data:`EVAL_TERRAINS`), the clock starting at 0, no curriculum and (unless ``pushes``) no pushes; ``seed``
    (None: the run's) seeds the noise and the domain randomisation; ``fields`` are further ``LocalNavEnvCfg`` fields
    the scene sets. Every other field (rewards, noise, robot, ...) is the run's."""
    if terrain not in EVAL_TERRAINS:
        raise ValueError(f"terrain: got {terrain!r}, allowed: one of {', '.join(EVAL_TERRAINS)}")
    grid = dict(terrain_rows=4, terrain_cols=4) if terrain == "boxes" else dict(terrain_rows=None, terrain_cols=None)
    overrides = dict(num_envs=num_worlds, terrain=terrain, **grid, random_episode_start=False, curriculum=False)
    if not pushes:
        overrides["push_interval_s"] = 0.0
    if seed is not None:
        overrides["seed"] = seed
    return dataclasses.replace(run_env_cfg, **{**overrides, **fields})


# ---------------------------------------------------------------------------------------------------------------------
# scenarios and rollouts


@dataclass(kw_only=True)
class EvalScenario:
    """Where every world starts and where its target is."""

    num_skills: int
    """S."""
    num_seeds: int
    """E (episodes per skill)."""
    start_pos_w: np.ndarray
    """[S * E, 3] base spawn positions (m), world frame."""
    start_yaw: np.ndarray
    """[S * E] base yaw at spawn (rad)."""
    target_pos_w: np.ndarray
    """[S * E, 3] target positions (m)."""
    target_yaw: np.ndarray
    """[S * E] target yaw (rad)."""
    boxes: np.ndarray | None
    """[S * E, 7] the obstacle each world must get past (cx, cy, cz, sx, sy, sz, yaw), or None when the scenario
    has no single obstacle (random tiles)."""

    @property
    def skills(self) -> np.ndarray:
        """[S * E] skill of each world."""
        return np.repeat(np.arange(self.num_skills), self.num_seeds)

    @property
    def num_worlds(self) -> int:
        return self.num_skills * self.num_seeds


def _check_counts(num_skills: int, num_seeds: int) -> None:
    if num_skills < 1:
        raise ValueError(f"num_skills must be >= 1, got {num_skills}")
    if num_seeds < 1:
        raise ValueError(f"num_seeds must be >= 1, got {num_seeds}")


def eval_box_scenario(
    terrain,
    *,
    num_skills: int,
    num_seeds: int,
    distance: float = 3.5,
    spawn_height: float,
    target_height: float,
    lateral_jitter: float = 0.1,
    yaw_jitter: float = 0.1,
    seed: int = 0,
) -> EvalScenario:
    """The paper's test: start in front of the evaluation box, target behind it, facing it.

    The box is the terrain's obstacle nearest the origin (the ``eval_box`` terrain has one, centred at the origin).
    Travel is along +x: start ``(cx - distance / 2, cy + dy)``, target ``(cx + distance / 2, cy)``, target yaw 0.
    Seed 0 of every skill starts exactly on the axis facing the target; other seeds add ``dy ~ U(+-lateral_jitter)``
    and a yaw offset ``U(+-yaw_jitter)`` drawn from ``seed`` (the same offsets for every skill; seed e's are the same
    whatever ``num_seeds``: more seeds add episodes).

    Args:
        terrain: a ``dominic_newton.terrains.Terrain`` (``boxes``, ``height_at``).
        num_skills: S.
        num_seeds: E.
        distance: start-to-target distance (m); must clear the box (> its side length).
        spawn_height: base height above the terrain at the start (m; the env's ``robot.spawn_height``).
        target_height: target height above the terrain (m; the env's ``target_height``).
        lateral_jitter: half-range of the lateral start offset (m, >= 0).
        yaw_jitter: half-range of the start yaw offset (rad, >= 0).
        seed: seed of the offsets.
    """
    _check_counts(num_skills, num_seeds)
    boxes = as_boxes(terrain.boxes)
    if len(boxes) == 0:
        raise ValueError("terrain has no box: eval_box_scenario needs the 'eval_box' terrain (or any with a box)")
    box = boxes[np.argmin(np.linalg.norm(boxes[:, :2], axis=1))]
    if not distance > max(box[3], box[4]):
        raise ValueError(f"distance must exceed the box side {max(box[3], box[4]):.2f} m, got {distance}")
    if lateral_jitter < 0 or yaw_jitter < 0:
        raise ValueError(f"jitters must be >= 0, got lateral_jitter={lateral_jitter}, yaw_jitter={yaw_jitter}")
    u = np.random.default_rng(seed).uniform(-1.0, 1.0, (num_seeds, 2))  # row e: seed e's draws, whatever num_seeds
    dy, dyaw = lateral_jitter * u[:, 0], yaw_jitter * u[:, 1]
    dy[0], dyaw[0] = 0.0, 0.0
    n = num_skills * num_seeds
    start = np.zeros((n, 3))
    start[:, 0] = box[0] - 0.5 * distance
    start[:, 1] = box[1] + np.tile(dy, num_skills)
    target = np.zeros((n, 3))
    target[:, 0] = box[0] + 0.5 * distance
    target[:, 1] = box[1]
    yaw = np.tile(dyaw, num_skills)
    heights = (spawn_height, target_height)
    return _finish(terrain, num_skills, num_seeds, start, yaw, target, np.zeros(n), heights, boxes=box)


def random_tile_scenario(
    terrain,
    *,
    num_skills: int,
    num_seeds: int,
    distance: float = 3.5,
    spawn_height: float,
    target_height: float,
    seed: int = 0,
) -> EvalScenario:
    """Start at random tile centres, target ``distance`` away in a random direction, facing the target.

    Seed ``e`` uses the same tile, direction and target for every skill, so skills are compared on equal terms, and
    the same whatever ``num_seeds``.
    ``spawn_height`` and ``target_height``: base and target heights above the terrain (m; the env's
    ``robot.spawn_height`` and ``target_height``).
    """
    _check_counts(num_skills, num_seeds)
    if not distance > 0:
        raise ValueError(f"distance must be > 0, got {distance}")
    origins = np.asarray(terrain.tile_origins, dtype=np.float64).reshape(-1, 3)
    u = np.random.default_rng(seed).random((num_seeds, 2))  # row e: seed e's draws, whatever num_seeds
    tiles = np.minimum((u[:, 0] * len(origins)).astype(np.int64), len(origins) - 1)
    heading = np.pi * (2.0 * u[:, 1] - 1.0)
    start_e = origins[tiles] - 0.5 * distance * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
    target_e = start_e + distance * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
    start = np.tile(start_e, (num_skills, 1))
    target = np.tile(target_e, (num_skills, 1))
    yaw = np.tile(heading, num_skills)
    heights = (spawn_height, target_height)
    return _finish(terrain, num_skills, num_seeds, start, yaw, target, yaw.copy(), heights, boxes=None)


def _finish(terrain, num_skills, num_seeds, start, start_yaw, target, target_yaw, heights, *, boxes) -> EvalScenario:
    start = start.copy()
    target = target.copy()
    start[:, 2] = terrain.height_at(start[:, :2]) + heights[0]
    target[:, 2] = terrain.height_at(target[:, :2]) + heights[1]
    n = num_skills * num_seeds
    return EvalScenario(
        num_skills=num_skills,
        num_seeds=num_seeds,
        start_pos_w=start.astype(np.float32),
        start_yaw=np.asarray(start_yaw, dtype=np.float32),
        target_pos_w=target.astype(np.float32),
        target_yaw=np.asarray(target_yaw, dtype=np.float32),
        boxes=None if boxes is None else np.tile(np.asarray(boxes, dtype=np.float32), (n, 1)),
    )


@dataclass(kw_only=True)
class SkillRollouts:
    """One episode per world, on the host, reshaped to [S, E, ...]. Steps after a termination repeat the last valid
    sample (and carry zero reward), so paths end where the robot fell."""

    dt: float
    """Policy step (s)."""
    xy: np.ndarray
    """[S, E, T, 2] base position (m) before each step."""
    z: np.ndarray
    """[S, E, T] base height (m)."""
    yaw: np.ndarray
    """[S, E, T] base yaw (rad)."""
    base_speed: np.ndarray
    """[S, E, T] base speed (m/s), finite differences of the base position."""
    target_distance: np.ndarray
    """[S, E, T] base-target distance (m) after each step."""
    rewards: np.ndarray
    """[S, E, T, G] rewards per group."""
    features: np.ndarray
    """[S, E, T, d] phi(s_{t+1})."""
    final_distance: np.ndarray
    """[S, E] distance at the end of the episode (or at the termination)."""
    terminated: np.ndarray
    """[S, E] bool: the episode ended before its last step (fell)."""
    episode_steps: np.ndarray
    """[S, E] policy steps the episode lasted (up to and including the one that ended it)."""
    start_xy: np.ndarray
    """[S, E, 2] spawn positions (m)."""
    target_xy: np.ndarray
    """[S, E, 2] targets (m)."""
    body_q: np.ndarray | None
    """[S, E, T, B, 7] link transforms (px, py, pz, qx, qy, qz, qw) before each step, or None."""
    initial_obs: np.ndarray
    """[S, E, num_obs] observation at the start (for the SF network's psi^z(s_0))."""


def yaw_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Yaw (rad) of quaternions [..., 4] (x, y, z, w): atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotate_by_quat_xyzw(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v`` for quaternions [..., 4] (x, y, z, w) and vectors [..., 3] (broadcast):
    v + w t + u x t with u = (x, y, z), t = 2 u x v."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rollout_skills(
    env,
    act: Callable,
    scenario: EvalScenario,
    *,
    num_steps: int | None = None,
    record_bodies: bool = True,
) -> SkillRollouts:
    """Run one episode of every world of ``scenario`` with ``act`` and return it on the host.

    Args:
        env: a ``LocalNavEnv`` with exactly ``scenario.num_worlds`` worlds.
        act: ``act(obs [N, num_obs], skills [N] int64) -> actions [N, num_actions]`` (torch, env.device).
        scenario: where the worlds start.
        num_steps: steps to run (default: the episode length, ``env.max_episode_length``).
        record_bodies: also record every link's transform (for the 3D robot).
    """
    import torch

    n = scenario.num_worlds
    if env.num_envs != n:
        raise ValueError(f"env.num_envs must equal the scenario's S * E = {n}, got {env.num_envs}")
    steps = int(env.max_episode_length if num_steps is None else num_steps)
    if not 1 <= steps <= env.max_episode_length:
        raise ValueError(f"num_steps must be in [1, {env.max_episode_length}], got {num_steps}")
    dev = env.device

    def t(x):
        return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=dev)

    skills = torch.as_tensor(scenario.skills, dtype=torch.long, device=dev)
    obs = env.reset_to(t(scenario.start_pos_w), t(scenario.start_yaw), t(scenario.target_pos_w), t(scenario.target_yaw))
    initial_obs = obs.clone()
    # Device buffers [T, N, ...], filled by device-side copies only.
    pos = torch.zeros(steps, n, 3, device=dev)
    quat = torch.zeros(steps, n, 4, device=dev)
    dist = torch.zeros(steps, n, device=dev)
    rew = torch.zeros(steps, n, env.num_reward_groups, device=dev)
    feat = torch.zeros(steps, n, env.feature_dim, device=dev)
    done = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    body = torch.zeros(steps, *env.body_q.shape, device=dev) if record_bodies else None
    with torch.no_grad():
        for k in range(steps):
            pos[k].copy_(env.base_pos_w)
            quat[k].copy_(env.base_quat_w)
            if body is not None:
                body[k].copy_(env.body_q)
            obs, rewards, dones, info = env.step(act(obs, skills))
            rew[k].copy_(rewards)
            dist[k].copy_(info["target_distance"])
            feat[k].copy_(info["features"])
            done[k].copy_(dones)
    # The one device -> host transfer of the evaluation.
    host = {
        name: x.cpu().numpy()
        for name, x in dict(pos=pos, quat=quat, dist=dist, rew=rew, feat=feat, done=done, obs0=initial_obs).items()
    }
    body_np = body.cpu().numpy() if body is not None else None
    return assemble_rollouts(host, body_np, scenario, steps, float(env.step_dt))


def assemble_rollouts(
    host: dict, body: np.ndarray | None, scenario: EvalScenario, steps: int, dt: float
) -> SkillRollouts:
    """Host arrays [T, N, ...] -> :class:`SkillRollouts` [S, E, T, ...], frozen after the first done."""
    s, e = scenario.num_skills, scenario.num_seeds
    done = host["done"]  # [T, N]
    # First done index per world; a done at the last step is the regular time-out.
    first = np.where(done.any(axis=0), done.argmax(axis=0), steps - 1)
    terminated = first < steps - 1
    k = np.arange(steps)[:, None]
    valid = k <= first[None, :]  # [T, N] steps that belong to the first episode
    # State before step k is valid for k <= first; clamp the index so later samples repeat the last valid one.
    idx = np.minimum(k, first[None, :])  # [T, N]
    cols = np.arange(done.shape[1])[None, :]

    def freeze(x):  # x [T, N, ...]
        return x[idx, cols]

    pos = freeze(host["pos"])
    quat = freeze(host["quat"])
    dist = freeze(host["dist"])
    rew = host["rew"] * valid[..., None]
    feat = host["feat"] * valid[..., None]
    speed = np.zeros(pos.shape[:2])
    speed[1:] = np.linalg.norm(np.diff(pos, axis=0), axis=-1) / dt
    speed[0] = speed[1] if steps > 1 else 0.0
    final = host["dist"][first, np.arange(done.shape[1])]

    def se(x):  # [T, N, ...] -> [S, E, T, ...]
        x = np.moveaxis(x, 0, 1)
        return x.reshape(s, e, *x.shape[1:])

    body_se = None
    if body is not None:
        body_se = se(body[idx, cols])
    return SkillRollouts(
        dt=dt,
        xy=se(pos[..., :2]).astype(np.float64),
        z=se(pos[..., 2]).astype(np.float64),
        yaw=se(yaw_from_quat_xyzw(quat.astype(np.float64))),
        base_speed=se(speed),
        target_distance=se(dist).astype(np.float64),
        rewards=se(rew).astype(np.float64),
        features=se(feat).astype(np.float64),
        final_distance=final.reshape(s, e).astype(np.float64),
        terminated=terminated.reshape(s, e),
        episode_steps=(first + 1).reshape(s, e),
        start_xy=scenario.start_pos_w[:, :2].reshape(s, e, 2).astype(np.float64),
        target_xy=scenario.target_pos_w[:, :2].reshape(s, e, 2).astype(np.float64),
        body_q=body_se,
        initial_obs=host["obs0"].reshape(s, e, -1),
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


# ---------------------------------------------------------------------------------------------------------------------
# summaries (NumPy on the host arrays)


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


def format_outcomes(o: EpisodeOutcomes, *, radius: float) -> str:
    """One sentence over every episode: how many reached the target and when they first came within ``radius``,
    how many fell (over a box or elsewhere) and when, how many were short at the time-out and by how much."""

    def span(x: np.ndarray, unit: str, digits: int = 2) -> str:
        return f"{x.min():.{digits}f}-{x.max():.{digits}f} {unit}" if x.size else "-"

    n = o.reached.size
    parts = [f"{int(o.reached.sum())} of {n} reached the target"]
    if o.reached.any():
        arrived = o.arrival_s[o.reached & np.isfinite(o.arrival_s)]
        parts[0] += f" (first within {radius:g} m at {span(arrived, 's')}, median {np.median(arrived):.2f} s)"
    parts.append(
        f"{int(o.fell.sum())} fell ({int(o.fell_on_box.sum())} over a box) at {span(o.end_s[o.fell], 's')}"
        if o.fell.any()
        else "0 fell"
    )
    short = o.final_distance[o.short]
    verb = "was" if short.size == 1 else "were"
    parts.append(f"{short.size} {verb} short at the time-out" + (f", {span(short, 'm')} away" if short.size else ""))
    return "episodes: " + "; ".join(parts)


def fit_lines(text: str, width: int = 80, indent: str = "  ") -> str:
    """``text`` in lines of at most ``width`` characters, broken after a "; " or ", " and never inside a phrase (a
    phrase longer than a line keeps its own line); continuation lines start with ``indent``. Plain text that reads
    the same in a terminal, a file or a CI log, where a terminal's own wrapping would cut phrases."""
    lines: list[str] = []
    for para in text.split("\n"):
        line = ""
        for phrase in re.split(r"(?<=[;,]) ", para):
            room = line + (" " if line else "") + phrase
            if line and len(room) > width:
                lines.append(line)
                room = indent + phrase
            line = room
        lines.append(line)
    return "\n".join(lines)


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


def _fmt_value(v: float, pct: bool) -> str:
    """A value or percentage for the table; "-" for NaN / inf."""
    if not np.isfinite(v):
        return "-"
    return f"{v:.0f}%" if pct else f"{v:.2f}"


def format_summary(rows: list[SkillSummary], group_names: tuple[str, ...]) -> str:
    """The table of :func:`summarize_skills` rows as plain text (one line per skill and one for all): fixed-width
    columns under short headers, about 80 columns for three reward groups, so it reads the same in a terminal, a
    file or a CI log. Columns: ``success`` (share of seeds that ended within the reach radius), ``dist`` (mean final
    distance [m]), one column per reward group (the value in % of the expert's v*, or the value without v*), the
    episodes that passed the box ``over`` / ``left`` / ``right`` / ``none``, ``psi nn`` (distance from the skill's
    psi to the nearest other skill's)."""
    pct = bool(rows) and rows[0].value_pct is not None
    header = ["skill", "success", "dist", *group_names, *BOX_SIDES, "psi nn"]

    def cells(name: str, success_rate, dist, values, sides, psi) -> list[str]:
        return [
            name,
            f"{100 * success_rate:.0f}%",
            f"{dist:.2f}",
            *[_fmt_value(v, pct) for v in values],
            *[str(sides[s]) if sides is not None else "-" for s in BOX_SIDES],
            psi,
        ]

    lines = [
        cells(
            str(r.skill),
            r.success_rate,
            r.final_distance_mean,
            r.value_pct if pct else r.value,
            r.sides,
            "-" if r.psi_nearest is None else f"{r.psi_nearest:.3f}",
        )
        for r in rows
    ]
    if rows:
        nearest = [r.psi_nearest for r in rows if r.psi_nearest is not None]
        sides = {s: sum(r.sides[s] for r in rows) for s in BOX_SIDES} if rows[0].sides is not None else None
        lines.append(
            cells(
                "all",
                np.mean([r.success_rate for r in rows]),
                np.mean([r.final_distance_mean for r in rows]),
                np.mean([r.value_pct if pct else r.value for r in rows], axis=0),
                sides,
                f"{np.mean(nearest):.3f}" if nearest else "-",
            )
        )
    side_cols = range(3 + len(group_names), 3 + len(group_names) + len(BOX_SIDES))
    return text_table(header, lines[:-1], footer=lines[-1:], tight=side_cols)


def text_table(
    header: Sequence[str],
    rows: Sequence[Sequence[str]],
    *,
    footer: Sequence[Sequence[str]] = (),
    tight=(),
    labels: int = 1,
) -> str:
    """Rows of cells as plain text, nothing cut: the first ``labels`` columns left-aligned, the others right-aligned
    under their header, each as wide as its widest cell; two spaces between columns, one between neighbours both in
    ``tight`` (column indices); a rule of dashes, as wide as the header line, before the ``footer`` rows (if any)."""
    table = [header, *rows, *footer]
    if any(len(row) != len(header) for row in table):
        raise ValueError(f"every row must have the header's {len(header)} cells")
    widths = [max(len(row[k]) for row in table) for k in range(len(header))]

    def join(row: Sequence[str]) -> str:
        out = row[0].ljust(widths[0])
        for k in range(1, len(row)):
            cell = row[k].ljust(widths[k]) if k < labels else row[k].rjust(widths[k])
            out += (" " if k - 1 in tight and k in tight else "  ") + cell
        return out.rstrip()

    text = [join(header), *map(join, rows)]
    if footer:
        text += ["-" * len(join(header)), *map(join, footer)]
    return "\n".join(text)


# ---------------------------------------------------------------------------------------------------------------------
# the evaluator: one scene, every skill


@dataclass(kw_only=True)
class SkillEvaluation:
    """One evaluation of every skill on the host: what happened, and the scene it happened in (for the viewers)."""

    rollouts: SkillRollouts
    sides: list[list[str]] | None
    """[S][E] the side of the box each episode took (:func:`box_sides`), or None without a box."""
    outcomes: EpisodeOutcomes
    terrain: Terrain
    """The scene's terrain (mesh and boxes)."""
    urdf_path: Path
    """The robot's URDF (its link meshes for the 3D view)."""
    body_names: list[str]
    """Names of the links of ``rollouts.body_q``, in its order."""

    def scalars(self, gamma_sf: float) -> dict[str, float]:
        """The training view's numbers: ``success_rate`` and ``final_distance`` (mean over episodes), the share of
        episodes that passed the box ``over`` / ``left`` / ``right`` (none without a box) and, with two skills or
        more, ``diversity_mc_psi`` (:func:`psi_diversity` of :func:`monte_carlo_psi` with ``gamma_sf``)."""
        r = self.rollouts
        out = {"success_rate": float(self.outcomes.reached.mean()), "final_distance": float(r.final_distance.mean())}
        if self.sides is not None:
            for side in ("over", "left", "right"):
                out[side] = float(np.mean([s == side for row in self.sides for s in row]))
        if r.final_distance.shape[0] >= 2:
            out["diversity_mc_psi"] = psi_diversity(monte_carlo_psi(r, gamma_sf))[0]
        return out


class SkillEvaluator:
    """Every skill of a run, ``num_seeds`` episodes each, in one evaluation scene: the run's env configuration moved
    there (:func:`evaluation_env_cfg`), its ``LocalNavEnv`` and the start placements of its scenario, built once.
    Episode e of skill z (its start, noise and domain randomisation) is the same whatever ``num_seeds``: an
    evaluation of 8 seeds holds the 4 of one of 4 seeds.
    :meth:`evaluate` plays a policy there, as often as wanted (``reset_to`` restarts every episode at t = 0), also in
    another simulator behind the same interface (sim2sim's MuJoCo worlds).

    Args:
        run_env_cfg: the run's ``LocalNavEnvCfg`` (``TrainCfg.env``).
        num_skills: S (>= 1).
        num_seeds: E (>= 1).
        terrain: one of :data:`EVAL_TERRAINS`; it picks the scenario too.
        distance: start-to-target distance [m].
        seed: seeds the start offsets and the env's noise and domain randomisation; None: offsets from seed 0, the
            env the run's seed.
        pushes: keep the training pushes.
        device: torch / Warp device of the env.
        fields: further ``LocalNavEnvCfg`` fields of the scene (``evaluation_env_cfg``).

    Attributes:
        cfg: the evaluation env configuration.
        env: the ``LocalNavEnv`` of ``S * E`` worlds.
        scenario: the :class:`EvalScenario`.
    """

    def __init__(
        self,
        run_env_cfg,
        *,
        num_skills: int,
        num_seeds: int,
        terrain: str = "eval_box",
        distance: float = 3.5,
        seed: int | None = None,
        pushes: bool = False,
        device="cpu",
        **fields,
    ):
        from .env import LocalNavEnv

        _check_counts(num_skills, num_seeds)
        self.cfg = evaluation_env_cfg(
            run_env_cfg, num_skills * num_seeds, terrain=terrain, pushes=pushes, seed=seed, **fields
        )
        # World z E + e (skill z, seed e) draws from stream e S + z: episode e of skill z is the same whatever E.
        z, e = np.divmod(np.arange(num_skills * num_seeds), num_seeds)
        self.env = LocalNavEnv(self.cfg, device=device, streams=e * num_skills + z)
        make_scenario = eval_box_scenario if terrain == "eval_box" else random_tile_scenario
        self.scenario = make_scenario(
            self.env.terrain,
            num_skills=num_skills,
            num_seeds=num_seeds,
            distance=distance,
            spawn_height=self.cfg.robot.spawn_height,
            target_height=self.cfg.target_height,
            seed=0 if seed is None else seed,
        )

    def evaluate(
        self, act: Callable, *, env=None, num_steps: int | None = None, record_bodies: bool = True
    ) -> SkillEvaluation:
        """One episode of every world with ``act`` (:func:`rollout_skills`), its box sides and outcomes: a
        :class:`SkillEvaluation`. ``env``: another simulator of the same scene (default: :attr:`env`)."""
        env = self.env if env is None else env
        r = rollout_skills(env, act, self.scenario, num_steps=num_steps, record_bodies=record_bodies)
        return SkillEvaluation(
            rollouts=r,
            sides=box_sides(r, self.scenario),
            outcomes=episode_outcomes(r, self.env.terrain, radius=self.cfg.reach_radius),
            terrain=self.env.terrain,
            urdf_path=env.robot.urdf_path,
            body_names=list(env.body_names),
        )


class RunnerEvaluator:
    """``evaluate(runner) -> SkillEvaluation``: the runner's learner (its deterministic policy) on the evaluation
    box, every skill ``num_seeds`` times for ``num_steps`` steps (None: the whole episode), the links recorded for the
    3D view if ``record_bodies``. The :class:`SkillEvaluator` is built at the first call, from the runner's env
    configuration on its device; the training viewer calls this every K iterations."""

    def __init__(self, *, num_seeds: int = 1, num_steps: int | None = None, record_bodies: bool = True):
        if num_seeds < 1:
            raise ValueError(f"num_seeds must be >= 1, got {num_seeds}")
        if num_steps is not None and num_steps < 1:
            raise ValueError(f"num_steps must be >= 1 or None, got {num_steps}")
        self.num_seeds = num_seeds
        self.num_steps = num_steps
        self.record_bodies = record_bodies
        self.evaluator: SkillEvaluator | None = None

    def __call__(self, runner) -> SkillEvaluation:
        algo = runner.alg
        if self.evaluator is None:
            self.evaluator = SkillEvaluator(
                runner.env.cfg, num_skills=int(algo.num_skills), num_seeds=self.num_seeds, device=runner.env.device
            )
        return self.evaluator.evaluate(algo.act_inference, num_steps=self.num_steps, record_bodies=self.record_bodies)
