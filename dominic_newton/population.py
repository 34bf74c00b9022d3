"""A population of P independent DOMiNiC runs in one process, on one shared simulation.

The members share one Newton model of ``P x N`` worlds: member k owns the contiguous worlds ``[k N, (k + 1) N)``, and
``LocalNavEnvCfg.member_worlds = N`` gives world ``w`` the random stream of world ``w % N`` (resets, noise, pushes,
domain randomisation, tile column). Each member is a ``Runner`` over its slice of the env with its own learner
(networks, optimisers, mu, vbar, psi, alpha, l0, normaliser, generator) and run directory. Nothing couples two
members: the learners keep no shared state (action noise, minibatches and skill draws come from each learner's own
generator), and nearest skills are taken within a member's psi. So member k repeats exactly, on the CPU, the single
run of its configuration on ``N`` worlds (``tests/test_population.py``).

The members are a Python list of learners, each running its own update after the shared rollout; stacking their
networks along a population axis (one batched update for all) is the next step for the GPU, where the update is
launch-bound.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch

from .config import resolve_device
from .runner import EpisodeStats, Runner, guard_step
from .train_cfg import TrainCfg

__all__ = ["EnvSlice", "Population", "population_env_cfg"]


class EnvSlice:
    """Member ``index``'s view of the shared env: its ``num_envs`` worlds, what ``Runner`` and ``DominicPPO`` read
    (sizes, reward names, the member's own env config, its curriculum rows as a view of the shared ones)."""

    def __init__(self, env: Any, index: int, cfg: TrainCfg):
        n = cfg.env.num_envs
        self.worlds = slice(index * n, (index + 1) * n)
        self.num_envs = n
        self.cfg = cfg.env
        self.device = env.device
        self.num_obs, self.num_actions = env.num_obs, env.num_actions
        self.num_reward_groups, self.feature_dim = env.num_reward_groups, env.feature_dim
        self.reward_group_names, self.reward_term_names = env.reward_group_names, env.reward_term_names
        self.terrain_row = env.terrain_row[self.worlds]


def population_env_cfg(cfgs: list[TrainCfg]):
    """The shared env's configuration: the members' common env with ``P x N`` worlds, ``N`` per member.

    ValueError (one line) unless every member has the same env, schedule and device (they run in lockstep)."""
    first = cfgs[0]
    for k, cfg in enumerate(cfgs[1:], start=1):
        for what in ("env", "schedule", "device"):
            if getattr(cfg, what) != getattr(first, what):
                raise ValueError(f"population: member {k} has another --{what} than member 0 (members share them)")
    return dataclasses.replace(first.env, num_envs=len(cfgs) * first.env.num_envs, member_worlds=first.env.num_envs)


def _slice_info(info: dict, worlds: slice) -> dict:
    """The entries of ``env.step``'s info for a slice of worlds (per-world tensors sliced, dicts of them too)."""
    out = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _slice_info(value, worlds)
        elif isinstance(value, torch.Tensor) and value.ndim >= 1:
            out[key] = value[worlds]
        else:
            out[key] = value
    return out


class Population:
    """P DOMiNiC runs on one shared env (see the module docstring).

    Args:
        cfgs: one resolved ``TrainCfg`` per member, each with its own ``run_dir``; the same env (``env.num_envs``
            is the member's N), schedule and device.
        env: an already built shared env of ``population_env_cfg(cfgs)``; built if None.
        device: overrides the members' device.
        log: print one progress line per ``log_interval`` iterations of member 0.
    """

    def __init__(self, cfgs: list[TrainCfg], *, env: Any = None, device: str | None = None, log: bool = True):
        if not cfgs:
            raise ValueError("population: no members")
        env_cfg = population_env_cfg(cfgs)
        device = resolve_device(device or cfgs[0].device)
        if env is None:
            from .env import LocalNavEnv

            env = LocalNavEnv(env_cfg, device=device)
        self.env = env
        self.members = [
            Runner(cfg, env=EnvSlice(env, k, cfg), device=device, display=False) for k, cfg in enumerate(cfgs)
        ]
        self.log = log
        self.env_steps_per_s: float | None = None  # of the whole population, last iteration

    @property
    def iteration(self) -> int:
        return self.members[0].iteration

    def load_expert(self, path: str | os.PathLike) -> None:
        """Every member starts from the same expert (its networks, normaliser and v*; ``Runner.load_expert``)."""
        for member in self.members:
            member.load_expert(path)

    def load(self) -> None:
        """Resume every member from ``<run_dir>/checkpoints/compact.pt`` (a fresh simulation on the saved curriculum
        rows, as ``Runner.load`` from a compact checkpoint) and drop its metrics records past the checkpoint.
        ValueError (one line) when the members stand at different iterations."""
        for member in self.members:
            member.load(member.checkpoint_dir / "compact.pt")
            _truncate_metrics(member.metrics_path, member.iteration)
        its = {m.iteration for m in self.members}
        if len(its) > 1:
            raise ValueError(f"population: members' checkpoints stand at different iterations {sorted(its)}")

    def learn(self) -> None:
        """Run the remaining iterations of every member in lockstep: one shared rollout (each member acts on its own
        worlds), then each member's returns, update, metrics.jsonl record and checkpoints, as ``Runner.learn``."""
        env, members = self.env, self.members
        first = members[0]
        steps = first.cfg.schedule.num_steps_per_env
        obs = env.reset()
        ep_returns = []
        for m in members:
            m.alg.reset_skills()
            ep_returns.append(torch.zeros(m.env.num_envs, m.alg.num_groups, device=m.device))
        start_time = time.perf_counter()
        while first.iteration < first.total_iterations:
            it = first.iteration
            phase = first.phase_at(it)
            for m in members:
                m._enter_phase(phase)
            t0 = time.perf_counter()
            episodes = [
                EpisodeStats(m.alg.num_groups, len(m.term_names), reach_radius=m._reach_radius(), device=m.device)
                for m in members
            ]
            for _ in range(steps):
                actions = torch.cat([m.alg.act(obs[m.env.worlds]) for m in members])
                obs, rewards, dones, leak, info = guard_step(*env.step(actions))
                for m, stats, ep_return in zip(members, episodes, ep_returns, strict=True):
                    w = m.env.worlds
                    info_m = _slice_info(info, w)
                    m.alg.process_env_step(rewards[w], dones[w], info_m)
                    stats.add(ep_return, rewards[w], dones[w], leak[w], info_m)
            t1 = time.perf_counter()
            for m, stats in zip(members, episodes, strict=True):
                m.alg.compute_returns(obs[m.env.worlds])
                metrics = m._metrics(it, phase, m.alg.update(), stats, t0, t1, start_time)
                m.iteration = it + 1
                with open(m.metrics_path, "a") as f:
                    f.write(json.dumps(metrics) + "\n")
                m.last_metrics = metrics
                if phase == "expert" and m.iteration == m.phase_end("expert"):
                    m.alg.finish_expert()
                    m.save_compact("expert.pt")
                if m.iteration % m.cfg.schedule.save_interval == 0 or m.iteration == m.phase_end(phase):
                    m.save_compact("compact.pt")
            self.env_steps_per_s = steps * env.num_envs / max(time.perf_counter() - t0, 1e-9)
            if self.log and (it % first.cfg.log_interval == 0 or first.iteration == first.total_iterations):
                div = [m.last_metrics["diversity"] for m in members]
                div_text = " ".join("-" if d is None else f"{d:.2f}" for d in div)
                print(
                    f"it {it:5d} {phase:<10} {len(members)} members {self.env_steps_per_s:9.0f} steps/s | "
                    f"diversity {div_text}",
                    flush=True,
                )


def _truncate_metrics(path: Path, iteration: int) -> None:
    """Keep the metrics.jsonl records of the iterations before ``iteration`` (those after the checkpoint rerun)."""
    if not path.is_file():
        return
    lines = path.read_text().splitlines(keepends=True)
    keep = [line for line in lines if line.strip() and json.loads(line)["iteration"] < iteration]
    if len(keep) != len(lines):
        path.write_text("".join(keep))
        print(f"{path}: dropped {len(lines) - len(keep)} records past iteration {iteration}", file=sys.stderr)
