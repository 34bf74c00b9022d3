"""Evaluation rollouts of every skill: place the worlds (``env.reset_to``), run one episode, copy it to the host once.

The per-step buffers stay on the env's device while the episode runs (device-to-device copies only); the single
transfer to the host happens in :func:`rollout_skills` after the last step. Torch is imported lazily so that the
rest of ``dominic_newton.viz`` stays NumPy-only.

World layout of a scenario: world ``w = z * E + e`` runs skill ``z`` from seed ``e`` (``S`` skills, ``E`` seeds).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .evaluation import as_boxes

SPAWN_HEIGHT_M: float = 0.4
"""Base height above the terrain at the start of an evaluation episode (SPEC.md's spawn height)."""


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
    lateral_jitter: float = 0.1,
    yaw_jitter: float = 0.1,
    target_height: float = 0.25,
    seed: int = 0,
) -> EvalScenario:
    """The paper's test: start in front of the evaluation box, target behind it, facing it.

    The box is the terrain's obstacle nearest the origin (the ``eval_box`` terrain has one, centred at the origin).
    Travel is along +x: start ``(cx - distance / 2, cy + dy)``, target ``(cx + distance / 2, cy)``, target yaw 0.
    Seed 0 of every skill starts exactly on the axis facing the target; other seeds add ``dy ~ U(+-lateral_jitter)``
    and a yaw offset ``U(+-yaw_jitter)`` drawn from ``seed`` (the same offsets for every skill).

    Args:
        terrain: a ``dominic_newton.terrains.Terrain`` (``boxes``, ``height_at``).
        num_skills: S.
        num_seeds: E.
        distance: start-to-target distance (m); must clear the box (> its side length).
        lateral_jitter: half-range of the lateral start offset (m, >= 0).
        yaw_jitter: half-range of the start yaw offset (rad, >= 0).
        target_height: target height above the terrain (m; the env's ``target_height``).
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
    rng = np.random.default_rng(seed)
    dy = rng.uniform(-lateral_jitter, lateral_jitter, num_seeds)
    dyaw = rng.uniform(-yaw_jitter, yaw_jitter, num_seeds)
    dy[0], dyaw[0] = 0.0, 0.0
    n = num_skills * num_seeds
    start = np.zeros((n, 3))
    start[:, 0] = box[0] - 0.5 * distance
    start[:, 1] = box[1] + np.tile(dy, num_skills)
    target = np.zeros((n, 3))
    target[:, 0] = box[0] + 0.5 * distance
    target[:, 1] = box[1]
    yaw = np.tile(dyaw, num_skills)
    return _finish(terrain, num_skills, num_seeds, start, yaw, target, np.zeros(n), target_height, boxes=box)


def random_tile_scenario(
    terrain,
    *,
    num_skills: int,
    num_seeds: int,
    distance: float = 3.5,
    target_height: float = 0.25,
    seed: int = 0,
) -> EvalScenario:
    """Start at random tile centres, target ``distance`` away in a random direction, facing the target.

    Seed ``e`` uses the same tile, direction and target for every skill, so skills are compared on equal terms.
    ``target_height`` is the target's height above the terrain (m; the env's ``target_height``).
    """
    _check_counts(num_skills, num_seeds)
    if not distance > 0:
        raise ValueError(f"distance must be > 0, got {distance}")
    rng = np.random.default_rng(seed)
    origins = np.asarray(terrain.tile_origins, dtype=np.float64).reshape(-1, 3)
    tiles = rng.integers(0, len(origins), num_seeds)
    heading = rng.uniform(-np.pi, np.pi, num_seeds)
    start_e = origins[tiles] - 0.5 * distance * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
    target_e = start_e + distance * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
    start = np.tile(start_e, (num_skills, 1))
    target = np.tile(target_e, (num_skills, 1))
    yaw = np.tile(heading, num_skills)
    return _finish(terrain, num_skills, num_seeds, start, yaw, target, yaw.copy(), target_height, boxes=None)


def _finish(
    terrain, num_skills, num_seeds, start, start_yaw, target, target_yaw, target_height, *, boxes
) -> EvalScenario:
    start = start.copy()
    target = target.copy()
    start[:, 2] = terrain.height_at(start[:, :2]) + SPAWN_HEIGHT_M
    target[:, 2] = terrain.height_at(target[:, :2]) + target_height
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
        start_xy=scenario.start_pos_w[:, :2].reshape(s, e, 2).astype(np.float64),
        target_xy=scenario.target_pos_w[:, :2].reshape(s, e, 2).astype(np.float64),
        body_q=body_se,
        initial_obs=host["obs0"].reshape(s, e, -1),
    )


def box_sides(rollouts: SkillRollouts, scenario: EvalScenario) -> list[list[str]] | None:
    """:func:`~dominic_newton.viz.evaluation.classify_box_side` of every episode, [S][E]; None without a box."""
    from .evaluation import classify_box_side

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
