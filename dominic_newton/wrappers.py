"""``LocalNavEnv`` behind other RL libraries' environment contracts.

``RslRlVecEnv`` is the ``VecEnv`` of rsl-rl-lib >= 5 (``pip install -e ".[rsl_rl]"``)::

    env = RslRlVecEnv(LocalNavEnv(LocalNavEnvCfg(num_envs=4096), device="cuda:0"))
    runner = OnPolicyRunner(env, train_cfg, log_dir="runs/rsl_rl", device="cuda:0")
    runner.learn(num_learning_iterations=1500, init_at_random_ep_len=True)

What it adds to the env (each of which a user had to write as glue):
  - a valid observation from the start: the constructor resets every world, and ``get_observations()`` returns the
    latest observation as ``TensorDict(policy=[N, 171])``;
  - ``episode_length_buf``: a view of the env's episode clock ``[N]`` (int32, policy steps). Assigning to it (rsl_rl
    does for random episode starts) moves every world's clock and the remaining-time entry of the observation;
  - one reward per world, r = sum_j w_j r_j over the (task, regulariser, style) groups, ``group_weights``;
  - terminations and truncations apart: ``extras["terminated"]`` (fell, or a physics blow-up) and
    ``extras["truncated"]`` (the 6 s time limit). This env's time-outs are true terminals, as in the paper: the
    remaining time is part of the observation, so a finite-horizon value needs no bootstrap there. rsl_rl
    bootstraps ``extras["time_outs"]``; it is passed only with ``bootstrap_time_outs=True``;
  - per-episode statistics in ``extras["log"]`` (rsl_rl averages every key over the episodes that ended in an
    iteration): ``Episode/return`` (weighted) and ``Episode/return_<group>``, ``Episode/length`` [steps],
    ``Episode/success`` (final distance below the env's reach radius), ``Episode/final_distance`` [m] and
    ``Episode/terminated`` (fraction that fell). Selecting the ended episodes is the one host synchronisation of
    ``step`` (rsl_rl's own logger selects them the same way on every step).

rsl_rl's ``PPO`` sees one policy, without DOMiNiC's skills; the masks, the constraints and the diversity are
``dominic_newton.algo``'s.
"""

from __future__ import annotations

import torch

from dominic_newton.kernels.observations import OBS_SLICES

__all__ = ["RslRlVecEnv"]

_REMAINING_TIME = OBS_SLICES["remaining_time"][0]


class RslRlVecEnv:
    """rsl-rl-lib's ``VecEnv`` contract over a ``LocalNavEnv`` (see the module docstring).

    Args:
        env: the environment (any ``LocalNavEnv``); every world is reset here.
        group_weights: w_j of the scalar reward r = sum_j w_j r_j, one finite number per reward group.
        bootstrap_time_outs: also pass the time-outs as ``extras["time_outs"]``, which rsl_rl bootstraps with
            gamma V(s). Off by default: this env's 6 s limit is part of the task (see the module docstring).
    """

    def __init__(self, env, *, group_weights: tuple[float, ...] = (1.0, 1.0, 1.0), bootstrap_time_outs: bool = False):
        weights = tuple(group_weights)
        names = tuple(env.reward_group_names)
        if len(weights) != len(names) or not all(
            isinstance(w, (int, float)) and not isinstance(w, bool) and abs(w) < float("inf") for w in weights
        ):
            raise ValueError(
                f"group_weights={group_weights!r}: allowed {len(names)} finite numbers, one per group {names}"
            )
        if not isinstance(bootstrap_time_outs, bool):
            raise ValueError(f"bootstrap_time_outs={bootstrap_time_outs!r}: allowed True or False")
        self.env = env
        self.cfg = env.cfg
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.num_obs = env.num_obs
        self.max_episode_length = env.max_episode_length
        self.device = env.device
        self.group_names = names
        self.group_weights = torch.tensor(weights, dtype=torch.float32, device=self.device)
        self.bootstrap_time_outs = bootstrap_time_outs
        self._reach_radius = float(env.cfg.reach_radius)
        self.reset()

    # -- the VecEnv contract ----------------------------------------------------------------------------------
    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Each world's episode clock [N] (int32, policy steps since its episode started): the env's own buffer."""
        return self.env.episode_step

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        value = torch.as_tensor(value, device=self.device)
        if tuple(value.shape) != (self.num_envs,):
            raise ValueError(f"episode_length_buf: shape {tuple(value.shape)}, allowed ({self.num_envs},)")
        lo, hi = int(value.min()), int(value.max())  # once per assignment, not per step
        if lo < 0 or hi >= self.max_episode_length:
            raise ValueError(
                f"episode_length_buf: values in [{lo}, {hi}], allowed integers in [0, {self.max_episode_length - 1}]"
            )
        self.env.episode_step.copy_(value)
        # the observation's remaining time (T - t) / T follows the clock (the env writes it at every step)
        T = float(self.max_episode_length)
        self._obs[:, _REMAINING_TIME] = (T - self.env.episode_step.float()) / T

    def get_observations(self):
        """The latest observation as ``TensorDict(policy=[N, num_obs])`` (valid from construction on)."""
        from tensordict import TensorDict

        return TensorDict({"policy": self._obs}, batch_size=[self.num_envs], device=self.device)

    def reset(self):
        """Reset every world (and the episode statistics); returns ``(observations, extras)``."""
        self._obs = self.env.reset()
        self._ep_return = torch.zeros(self.num_envs, len(self.group_names), device=self.device)
        self._ep_length = torch.zeros(self.num_envs, dtype=torch.int32, device=self.device)
        return self.get_observations(), {}

    def step(self, actions: torch.Tensor):
        """``(observations, rewards [N], dones [N], extras)``: see the module docstring for ``extras``."""
        obs, groups, dones, info = self.env.step(actions)
        self._obs = obs
        rewards = groups @ self.group_weights  # r = sum_j w_j r_j
        truncated = info["time_outs"]
        terminated = dones & ~truncated
        self._ep_return += groups
        self._ep_length += 1
        extras = {"terminated": terminated, "truncated": truncated, "log": self._episode_log(dones, terminated, info)}
        if self.bootstrap_time_outs:
            extras["time_outs"] = truncated
        # the next episode of a world that is done starts now
        self._ep_return *= (~dones)[:, None]
        self._ep_length *= ~dones
        return self.get_observations(), rewards, dones, extras

    def _episode_log(self, dones: torch.Tensor, terminated: torch.Tensor, info: dict) -> dict[str, torch.Tensor]:
        """Statistics of the episodes that ended this step, one entry per episode (a physics blow-up ends none)."""
        ended = dones & ~info["nonfinite"]
        ret = self._ep_return[ended]
        log = {"Episode/return": ret @ self.group_weights}
        for j, name in enumerate(self.group_names):
            log[f"Episode/return_{name}"] = ret[:, j]
        dist = info["target_distance"][ended]
        log["Episode/length"] = self._ep_length[ended].float()
        log["Episode/success"] = (dist < self._reach_radius).float()
        log["Episode/final_distance"] = dist
        log["Episode/terminated"] = terminated[ended].float()
        return log
