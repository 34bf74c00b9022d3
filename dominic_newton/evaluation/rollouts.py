"""Rollouts: one episode of every world of a scenario (:func:`rollout_skills`), copied to the host once and
reshaped to [S, E, T, ...] (:class:`SkillRollouts`), and the quaternion helpers for those host arrays. Torch is
imported inside :func:`rollout_skills`, the one function that steps an env.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .scenarios import EvalScenario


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
