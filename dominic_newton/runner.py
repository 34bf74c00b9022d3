"""The training runner: owns the loop over iterations and phases, the logs and the checkpoints (rsl_rl style).

One iteration: ``num_steps_per_env`` env steps in every env (``act`` / ``env.step`` / ``process_env_step``), then
``compute_returns`` and ``update``. Statistics stay on the device and are read once per iteration.

Run directory:
  - ``config.yaml``: the resolved ``TrainCfg``.
  - ``metrics.jsonl``: one JSON object per iteration (see ``Runner.learn``).
  - ``checkpoints/``: ``model_<iteration>.pt`` every ``save_interval`` iterations and at each phase end,
    ``latest.pt`` always the newest (full form: learner and simulation), ``compact.pt`` the newest in compact form
    (no simulation: a few MB, resumable on any machine) and ``expert.pt`` the expert in compact form. Each is written
    to a temporary file and renamed (atomic); ``dominic_newton.checkpoint`` describes both forms. A checkpoint's
    ``iteration`` is the number of completed iterations, i.e. the next one to run.

Data parallel (``ranks``, under ``torchrun``; ``dominic_newton.distributed``): every rank runs this loop on its share
of the worlds with the same learner; the metrics are the run's (reduced over the ranks) and rank 0 alone writes the
run directory and shows the progress. Checkpoints are collectives (every rank calls ``save``): the full form holds
each rank's simulation, rollout in flight and initial-state buffer (``ranks``, one entry per rank: it resumes with
the same number of ranks), the compact form the curriculum rows of all the run's worlds in the run's order (it
resumes with any number of ranks, or in one process).
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as _dt
import json
import math
import os
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import yaml

from .algo.dominic import constraint_ratio
from .algo.ppo import DominicPPO, Phase
from .checkpoint import (
    CHECKPOINT_VERSION,
    atomic_save,
    atomic_write,
    check_checkpoint_sizes,
    get_rng_state,
    load_checkpoint,
    remove_stale_tmp,
    resolve_checkpoint,
    set_rng_state,
)
from .config import resolve_device
from .preemption import check_stop, stop_reason
from .train_cfg import TrainCfg, cfg_to_dict

if TYPE_CHECKING:
    from .distributed import Ranks

__all__ = ["Runner", "ProgressDisplay", "make_env"]

OnIteration = Callable[["Runner", int, dict], None]


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_env(cfg: TrainCfg, device: str, ranks: Ranks | None = None):
    """Build the LocalNavEnv of a training config, ``cfg.env`` (imported here: the learner never needs Newton); with
    ``ranks``, this rank's share of its worlds (``cfg.env.num_envs / ranks.size`` of them)."""
    from .env import LocalNavEnv

    if ranks is None:
        return LocalNavEnv(cfg.env, device=device)
    share = dataclasses.replace(cfg.env, num_envs=cfg.env.num_envs // ranks.size)
    return LocalNavEnv(share, device=device, shard=(ranks.rank, ranks.size))


class Runner:
    """Trains DOMiNiC through its three phases on one environment.

    Args:
        cfg: the resolved training configuration (``cfg.validate()`` is called).
        env: an already built environment with the LocalNavEnv interface; built from ``cfg`` if None.
        alg: the learner to drive (a population member's view of a stacked one, ``dominic_newton.population``);
            built from ``cfg`` if None.
        device: overrides ``cfg.device``; default cuda:0 when available, else cpu.
        on_iteration: optional callback ``on_iteration(runner, iteration, metrics)`` after each iteration (the viewer's
            hook); ``iteration`` is the index of the iteration just finished, ``metrics`` its metrics.jsonl record.
        display: show the rich progress display.
        ranks: train data parallel as this rank (see the module docstring; ``Ranks.start``): the env is built as the
            rank's share of ``cfg.env``'s worlds on ``ranks.device``; ``cfg.env.num_envs`` stays the run's.
    """

    def __init__(
        self,
        cfg: TrainCfg,
        *,
        env: Any = None,
        alg: Any = None,
        device: str | None = None,
        on_iteration: OnIteration | None = None,
        display: bool = True,
        ranks: Ranks | None = None,
    ):
        cfg.validate()
        self.cfg = cfg
        self.ranks = ranks
        self.is_main = ranks is None or ranks.is_main  # the process that writes the run directory
        device = str(ranks.device) if ranks is not None else resolve_device(device or cfg.device)
        self.device = torch.device(device)
        if cfg.torch_threads is not None:
            torch.set_num_threads(cfg.torch_threads)
        seed_everything(cfg.seed)
        self.env = env if env is not None else make_env(cfg, device, ranks)
        e = self.env
        self.run_envs = e.num_envs * (1 if ranks is None else ranks.size)  # the run's worlds, every rank's
        self.group_names = tuple(e.reward_group_names)
        self.term_names = tuple(getattr(e, "reward_term_names", ()))
        self.alg = alg or DominicPPO.for_env(
            e,
            dominic=cfg.dominic,
            ppo=cfg.ppo,
            network=cfg.network,
            num_steps=cfg.schedule.num_steps_per_env,
            seed=cfg.seed,
            device=self.device,
            ranks=ranks,
        )
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(cfg.run_dir) if cfg.run_dir else Path("runs") / stamp
        self.checkpoint_dir = self.run_dir / "checkpoints"
        self.metrics_path = self.run_dir / "metrics.jsonl"
        if self.is_main:
            self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
            remove_stale_tmp(self.checkpoint_dir)
            atomic_write(self.run_dir / "config.yaml", yaml.safe_dump(cfg_to_dict(cfg), sort_keys=False).encode())
            _repair_jsonl(self.metrics_path)
        self.iteration = 0
        self.on_iteration = on_iteration
        self.display = ProgressDisplay(self) if display and self.is_main else None
        self.last_metrics: dict | None = None
        # The iteration the expert phase ended at (None while it runs; ScheduleCfg.expert_stop) and, for the plateau
        # rule, the last two windows' (success rate, finished share) of the expert's iterations.
        self.expert_end: int | None = None
        self.expert_history: list[tuple[float, float]] = []
        self._ep_return: torch.Tensor | None = None  # running undiscounted return of each env's episode [N, m]
        self._resume_state: tuple[dict, dict | None] | None = None  # (env state, rollout state) to continue from

    # -- schedule ------------------------------------------------------------------------------------------------
    @property
    def total_iterations(self) -> int:
        """The run's iterations: the expert's (its most until it has ended), the warm start's and the diversity's."""
        return self.phase_end("diversity")

    def phase_at(self, iteration: int) -> Phase:
        """The phase of iteration ``iteration`` (0-based): expert, then warm start, then diversity."""
        if iteration < self.phase_end("expert"):
            return "expert"
        if iteration < self.phase_end("warm_start"):
            return "warm_start"
        return "diversity"

    def phase_end(self, phase: Phase) -> int:
        """Number of completed iterations at the end of ``phase`` (the expert's most while it runs)."""
        s = self.cfg.schedule
        expert = s.expert_iterations if self.expert_end is None else self.expert_end
        ends = dict(
            expert=expert,
            warm_start=expert + s.warm_start_iterations,
            diversity=expert + s.warm_start_iterations + s.diversity_iterations,
        )
        return ends[phase]

    def expert_done(self, metrics: dict) -> bool:
        """Whether the expert phase ends with the iteration of ``metrics`` (its metrics.jsonl record), by
        ``ScheduleCfg.expert_stop``: at ``expert_iterations``, or once the success rate and the finished share have
        plateaued (the mean over the last ``expert_plateau_window`` iterations gained less than
        ``expert_plateau_gain`` over the window before it). Host values only: the record was read once already."""
        s = self.cfg.schedule
        done = self.iteration >= s.expert_iterations
        if s.expert_stop == "fixed":
            return done
        w = s.expert_plateau_window
        self.expert_history = [*self.expert_history, (metrics["success_rate"] or 0.0, metrics["terrain_finished"])]
        self.expert_history = self.expert_history[-2 * w :]
        if done or self.iteration < s.expert_min_iterations or len(self.expert_history) < 2 * w:
            return done
        before, last = np.mean(self.expert_history[:w], axis=0), np.mean(self.expert_history[w:], axis=0)
        return bool(np.all(last - before < s.expert_plateau_gain))

    def _enter_phase(self, phase: Phase) -> None:
        alg = self.alg
        if phase != "expert":
            if not alg.v_star_set:
                alg.finish_expert()
            if self.cfg.schedule.reinit_after_expert and not alg.reinit_done:
                alg.reinitialize_networks()
        alg.phase = phase

    # -- checkpoints ------------------------------------------------------------------------------------------------
    def state_dict(self, *, compact: bool = False) -> dict:
        """The checkpoint: full (learner, simulation and the rollout in flight) or ``compact`` (the learner without
        its initial-state buffer, and each world's curriculum row; see ``dominic_newton.checkpoint``).

        Data parallel: a collective. The full form's simulation, rollout and initial-state buffer are each rank's,
        in ``ranks`` (a list in rank order, on rank 0 only); the compact form's rows are the run's worlds'."""
        ranks = self.ranks
        state = dict(
            version=CHECKPOINT_VERSION,
            iteration=self.iteration,
            phase=self.phase_at(self.iteration) if self.iteration < self.total_iterations else "done",
            cfg=cfg_to_dict(self.cfg),
            alg=self.alg.state_dict(initial_states=not compact and ranks is None),
            rng=get_rng_state(),
            group_names=list(self.group_names),
            expert_end=self.expert_end,
            expert_history=[list(h) for h in self.expert_history],
        )
        if compact:
            for key, name in CURRICULUM_STATE.items():
                x = getattr(self.env, name)
                x = x if ranks is None else ranks.all_gather(x.to(torch.int32)).to(x.dtype)
                state[key] = x.detach().cpu().clone()
        elif hasattr(self.env, "state_dict") and self._ep_return is not None:
            # The simulation and the rollout in flight, so that a resumed run continues where this one stood.
            flight = dict(
                env=self.env.state_dict(),
                rollout=rollout_state(self.alg, self._ep_return),
            )
            if ranks is None:
                state.update(flight)
            else:
                flight["initial_states"] = self.alg.initial_states.state_dict()
                state["ranks"] = ranks.gather_objects(flight)
        return state

    def save(self, name: str | None = None) -> Path:
        """Write ``checkpoints/<name>`` (default ``model_<iteration>.pt``) and ``latest.pt`` in full form and
        ``compact.pt`` in compact form, each atomically; returns the path of ``<name>``. Data parallel: every rank
        calls it, rank 0 writes."""
        path = self.checkpoint_dir / (name or f"model_{self.iteration:06d}.pt")
        state = self.state_dict()
        if self.is_main:
            atomic_save(state, path, self.checkpoint_dir / "latest.pt")
        self.save_compact("compact.pt")
        return path

    def save_compact(self, name: str) -> Path:
        """Write ``checkpoints/<name>`` in compact form (atomically; data parallel: every rank calls it, rank 0
        writes)."""
        path = self.checkpoint_dir / name
        state = self.state_dict(compact=True)
        if self.is_main:
            atomic_save(state, path)
        return path

    def load(self, path: str | os.PathLike) -> None:
        """Resume: networks, masks, optimisers, mu, vbar, psi, v*, normaliser, RNG states, iteration and phase, and
        from a full checkpoint the simulation state and the rollout in flight (a run resumed from one written at an
        iteration's end repeats the uninterrupted run's iterations exactly on the CPU). From a compact checkpoint the
        simulation starts afresh on the saved curriculum rows (``dominic_newton.checkpoint``).

        ValueError (one line, naming the file) for an unreadable checkpoint or one of another run shape (observation
        size, skills, features, networks, num_envs, data-parallel ranks of a full checkpoint); nothing is changed
        then. Data parallel: every rank loads the same file and takes its share."""
        p = resolve_checkpoint(path)
        ckpt = self._own_share(load_checkpoint(path, map_location=self.device), p)
        check_checkpoint_sizes(ckpt, p, self.alg, self.env.num_envs)
        curriculum = {name: ckpt[key] for key, name in CURRICULUM_STATE.items() if key in ckpt}
        rows = curriculum.get("terrain_row")
        if rows is not None and tuple(rows.shape) != (self.run_envs,):
            raise ValueError(
                f"{p}: checkpoint does not match this run: --env.num-envs {rows.shape[0]}, this run "
                f"{self.run_envs} (the curriculum rows belong to that many worlds)"
            )
        self._resume_state = None
        env_state = ckpt.get("env")
        if env_state is not None and hasattr(self.env, "load_state_dict"):
            self._resume_state = (env_state, ckpt.get("rollout"))
        else:  # compact: each world's curriculum row (and column and finished flag, where saved)
            self._take_curriculum(curriculum)
        self.alg.load_state_dict(ckpt["alg"])
        self.iteration = int(ckpt["iteration"])
        self.expert_end, self.expert_history = _expert_end(ckpt), [tuple(h) for h in ckpt.get("expert_history", [])]
        set_rng_state(ckpt["rng"])
        if self.iteration < self.total_iterations:
            self.alg.phase = self.phase_at(self.iteration)
        if self.is_main:
            truncate_metrics(self.metrics_path, self.iteration)

    def _own_share(self, ckpt: dict, path: Path) -> dict:
        """The checkpoint as this rank resumes it: a full one of a data-parallel run with this rank's simulation,
        rollout and initial-state buffer where a single run's has them. ValueError when a full checkpoint was
        written by another number of ranks (its simulation is split into that many shares)."""
        size = 1 if self.ranks is None else self.ranks.size
        if "ranks" not in ckpt and "env" not in ckpt:
            return ckpt  # compact: the learner and the run's curriculum rows, for any number of ranks
        saved = len(ckpt["ranks"]) if "ranks" in ckpt else 1
        if saved != size:
            raise ValueError(
                f"{path}: checkpoint of {saved} data-parallel rank(s), this run has {size} (resume it with torchrun "
                f"--nproc-per-node {saved}, or from the compact form, compact.pt)"
            )
        if self.ranks is None:
            return ckpt
        share = ckpt["ranks"][self.ranks.rank]
        alg = {**ckpt["alg"], "initial_states": share["initial_states"]}
        return {**ckpt, "alg": alg, "env": share["env"], "rollout": share["rollout"]}

    def _take_curriculum(self, curriculum: dict[str, torch.Tensor]) -> None:
        """Each world's curriculum state from a checkpoint's, ``{env tensor name: [saved worlds]}`` in the saved run's
        world order: the run's world w takes saved world w mod the saved count's (the same world where the counts
        agree; this rank's share of the run's worlds, data parallel)."""
        worlds = torch.arange(self.run_envs)
        if self.ranks is not None:
            worlds = worlds[self.ranks.shard(self.env.num_envs)]
        for name, x in curriculum.items():
            dst = getattr(self.env, name)
            dst.copy_(x[worlds % x.shape[0]].to(dst.device))

    def start_from(self, path: str | os.PathLike) -> None:
        """Start from a saved learner: an expert (``expert.pt``, so that phase 1 is skipped) or any compact checkpoint
        (a warm start that a sweep's members share, say). It takes the learner whole (networks, optimisers, mu,
        vbar, psi, v*, normaliser; v* from its moving averages if its expert phase had not ended), its iteration and
        where its expert ended, and each world's curriculum state (world w that of saved world w mod the saved
        count); the simulation starts afresh. Any num_envs; ValueError as in ``load`` for other sizes."""
        ckpt = load_checkpoint(path, map_location=self.device)
        check_checkpoint_sizes(ckpt, resolve_checkpoint(path), self.alg, None)
        self.alg.load_state_dict(ckpt["alg"])
        if not self.alg.v_star_set:
            self.alg.finish_expert()
        self.iteration = int(ckpt["iteration"])
        self.expert_end = _expert_end(ckpt) or self.iteration
        self._take_curriculum({name: ckpt[key] for key, name in CURRICULUM_STATE.items() if key in ckpt})

    # -- the loop -----------------------------------------------------------------------------------------------
    def learn(self) -> None:
        """Run the remaining iterations of all phases. Ctrl-C saves a checkpoint and re-raises KeyboardInterrupt; so
        does SIGTERM / SIGUSR1 under ``preemption.stop_on_signals``, between two iterations (``StopRequested``).

        Each iteration appends one record to metrics.jsonl (per-group values are dicts keyed by
        ``env.reward_group_names``; ``None`` where undefined, e.g. no episode ended or no v* yet):
        ``iteration`` (0-based), ``phase``, ``env_steps``, ``env_steps_per_s`` (whole iteration), ``collection_s``,
        ``learn_s``, ``elapsed_s``, ``episodes`` (ended this iteration), ``mean_return`` (undiscounted, per ended
        episode), ``mean_reward`` (per env step), ``reward_terms`` (mean of each reward term per env step, keyed by
        ``env.reward_term_names``), ``terrain_level`` (mean curriculum row of the worlds), ``terrain_finished``
        (share of the worlds the curriculum has finished with), ``success_rate`` (final distance below the env's reach
        radius) and ``final_distance`` [m] of ended episodes,
        ``nonfinite_resets`` (worlds reset after a physics blow-up this iteration, ``info["nonfinite"]``; such a reset
        ends no episode in these statistics), ``nonfinite_inputs`` (worlds whose observation, rewards or features
        were still non-finite after ``env.step``: zeroed before the learner and treated as a termination; 0 unless
        the env misses a blow-up), ``constraint`` = mean over skills of vbar / (alpha v*) (>= 1: met;
        ``None`` for a group whose alpha v* <= 0), ``constraint_min`` (worst skill),
        ``sigma_mu`` (mean over skills), ``vbar``, ``sigma_mu_per_skill`` and ``vbar_per_skill`` ({group: [n]}),
        ``v_star``, ``diversity`` (mean nearest-other distance of psi), ``intrinsic_reward`` (mean r_i per step),
        ``psi`` [n][d], ``action_std`` and ``losses`` (surrogate, entropy, value_<group>, value_intrinsic, sf,
        lagrange; means over the minibatches). A resumed run drops the records from the checkpoint's iteration on
        and appends from there. A Ctrl-C checkpoint holds the completed iterations and the simulation as it
        stood; the interrupted iteration's samples are dropped. Data parallel: the records are the run's (every
        rank's episodes, the ranks' mean losses), written by rank 0; Ctrl-C saves nothing (the last periodic
        checkpoint is the one to resume from).
        """
        env, alg = self.env, self.alg
        n, m = env.num_envs, alg.num_groups
        dev = self.device
        obs, ep_return = start_rollout(env, alg, self._resume_state, (n, m), dev)
        self._resume_state = None
        self._ep_return = ep_return
        start_time = time.perf_counter()
        if self.display is not None:
            self.display.start()
        try:
            while self.iteration < self.total_iterations:
                check_stop()  # SIGTERM / SIGUSR1 under preemption.stop_on_signals: stop between iterations
                it = self.iteration
                phase = self.phase_at(it)
                self._enter_phase(phase)
                t0 = time.perf_counter()
                episodes = EpisodeStats(m, len(self.term_names), reach_radius=self._reach_radius(), device=dev)
                for _ in range(self.cfg.schedule.num_steps_per_env):
                    actions = alg.act(obs)
                    obs, rewards, dones, leak, info = guard_step(*env.step(actions))
                    alg.process_env_step(rewards, dones, info)
                    episodes.add(ep_return, rewards, dones, leak, info)
                t1 = time.perf_counter()
                alg.compute_returns(obs)
                stats = alg.update()
                self.iteration = it + 1
                metrics = self._metrics(it, phase, stats, episodes, t0, t1, start_time)
                if self.is_main:
                    with open(self.metrics_path, "a") as f:
                        f.write(json.dumps(metrics) + "\n")
                self.last_metrics = metrics
                if self.display is not None and (
                    it % self.cfg.log_interval == 0 or self.iteration == self.total_iterations
                ):
                    self.display.update(metrics)
                if self.on_iteration is not None:
                    self.on_iteration(self, it, metrics)
                if phase == "expert" and self.expert_done(metrics):
                    self.expert_end = self.iteration
                    alg.finish_expert()  # v*_j from the expert's moving averages
                    self.save_compact("expert.pt")
                if self.iteration % self.cfg.schedule.save_interval == 0 or self.iteration == self.phase_end(phase):
                    self.save()
        except KeyboardInterrupt as e:
            if self.display is not None:
                self.display.stop()
            if self.ranks is None:  # data parallel: the ranks stop at different points, where no collective can run
                path = self.save()
                print(f"{stop_reason(e)}: saved {path} (iteration {self.iteration})", file=sys.stderr)
            raise
        if self.display is not None:
            self.display.stop()

    def _metrics(
        self, it: int, phase: Phase, stats: dict, episodes: EpisodeStats, t0: float, t1: float, start_time: float
    ) -> dict:
        """One host read of every statistic; returns the metrics.jsonl record."""
        alg = self.alg
        steps = self.cfg.schedule.num_steps_per_env
        terrain_level = self.env.terrain_row.float().mean()
        terrain_finished = self.env.terrain_finished.float().mean()
        if self.ranks is not None:  # the run's: every rank's episodes, the mean row of all worlds
            episodes.reduce(self.ranks)
            self.ranks.mean_(terrain_level, terrain_finished)
        flat = {
            **episodes.tensors(),
            "terrain_level": terrain_level,
            "terrain_finished": terrain_finished,
            "psi": alg.psi,
            "v_star": alg.v_star,
            "vbar_zs": alg.vbar,  # [m, n]
            "sigma_mu_zs": alg.sigma_mu(),  # [m, n]
            **stats,
        }
        names, sizes, parts = [], [], []
        for k, v in flat.items():
            v = v.detach().float().reshape(-1)
            names.append(k)
            sizes.append(v.numel())
            parts.append(v)
        values = torch.cat(parts).tolist()  # the one host sync of the iteration
        host, i = {}, 0
        for k, size in zip(names, sizes, strict=True):
            host[k] = values[i : i + size]
            i += size
        t2 = time.perf_counter()
        g = self.group_names
        count = host["ep_count"][0]

        def per_group(xs):
            return {name: _finite(x) for name, x in zip(g, xs, strict=True)}

        def per_skill(xs):  # [m * n] group-major -> {group: [n]}
            n = alg.num_skills
            return {name: [_finite(x) for x in xs[j * n : (j + 1) * n]] for j, name in enumerate(g)}

        value_losses = host["value"]
        constraint, constraint_min = self._constraint(host["vbar_zs"], host["v_star"])
        return {
            "iteration": it,
            "phase": phase,
            "env_steps": (it + 1) * steps * self.run_envs,
            "env_steps_per_s": steps * self.run_envs / max(t2 - t0, 1e-9),
            "collection_s": t1 - t0,
            "learn_s": t2 - t1,
            "elapsed_s": t2 - start_time,
            "episodes": int(count),
            "mean_return": per_group([s / count for s in host["ep_sum"]]) if count > 0 else None,
            "mean_reward": per_group([s / steps for s in host["reward_sum"]]),
            "reward_terms": {name: host["term_sum"][k] / steps for k, name in enumerate(self.term_names)},
            "terrain_level": host["terrain_level"][0],
            "terrain_finished": host["terrain_finished"][0],
            "success_rate": host["successes"][0] / count if count > 0 else None,
            "final_distance": host["final_dist"][0] / count if count > 0 else None,
            "nonfinite_resets": int(host["nonfinite"][0]),
            "nonfinite_inputs": int(host["leaked"][0]),
            "constraint": constraint,
            "constraint_min": constraint_min,
            "sigma_mu": per_group(host["sigma_mu"]),
            "sigma_mu_per_skill": per_skill(host["sigma_mu_zs"]),
            "vbar_per_skill": per_skill(host["vbar_zs"]),
            "vbar": per_group(host["vbar"]),
            "v_star": per_group(host["v_star"]) if alg.v_star_set else None,
            "diversity": host["diversity"][0] if phase != "expert" else None,
            "intrinsic_reward": host["intrinsic_reward"][0],
            "psi": [host["psi"][z * alg.feature_dim : (z + 1) * alg.feature_dim] for z in range(alg.num_skills)],
            "action_std": host["action_std"][0],
            "losses": {
                "surrogate": host["surrogate"][0],
                "entropy": host["entropy"][0],
                **{f"value_{name}": value_losses[j] for j, name in enumerate(g)},
                "value_intrinsic": value_losses[len(g)],
                "sf": host["sf"][0],
                "lagrange": host["lagrange"][0],
            },
        }

    def _reach_radius(self) -> float:
        """The distance [m] under which an episode's end counts as a success: the env's reach radius."""
        return float(self.env.cfg.reach_radius)

    def _constraint(self, vbar: list[float], v_star: list[float]) -> tuple[dict | None, dict | None]:
        """Constraint satisfaction per group, mean and worst over skills of ``constraint_ratio`` (>= 1: met), on the
        host; None before v* exists, and None for a group whose ratio is undefined or not finite for some skill."""
        if not self.alg.v_star_set:
            return None, None
        n, g = self.alg.num_skills, self.group_names
        mean, worst = {}, {}
        for j, name in enumerate(g):
            ratios = [constraint_ratio(v, v_star[j], self.cfg.dominic.alpha[j]) for v in vbar[j * n : (j + 1) * n]]
            ok = all(r is not None and math.isfinite(r) for r in ratios)
            mean[name] = sum(ratios) / n if ok else None
            worst[name] = min(ratios) if ok else None
        return mean, worst


CURRICULUM_STATE = {
    "curriculum_rows": "terrain_row",
    "curriculum_cols": "terrain_col",
    "curriculum_finished": "terrain_finished",
}
"""What a compact checkpoint keeps of the simulation: each world's curriculum row, column and finished flag (checkpoint
key -> the env's tensor [N]), in the run's world order. A checkpoint written before columns moved has rows only."""


def _expert_end(ckpt: dict) -> int | None:
    """The iteration a checkpoint's expert phase ended at: saved, or for a checkpoint of a fixed-length expert that
    did not save it, its config's expert_iterations once the checkpoint is past it; None while the expert runs."""
    if "expert_end" in ckpt:
        return ckpt["expert_end"]
    fixed = int(ckpt["cfg"]["schedule"]["expert_iterations"])
    return fixed if int(ckpt["iteration"]) >= fixed else None


def rollout_state(alg, ep_return: torch.Tensor) -> dict:
    """The rollout in flight, as a full checkpoint keeps it: each world's skill, initial-state flag and running
    episode return."""
    return dict(skills=alg.skills.clone(), initial=alg.initial.clone(), ep_return=ep_return.clone())


def start_rollout(env, alg, resume: tuple[dict, dict] | None, ep_return_shape: tuple[int, ...], device):
    """(obs, running episode returns) to start ``learn`` from: the simulation and rollout a full checkpoint saved
    (``resume`` = (env state, ``rollout_state``)), or a reset env, fresh skills and zero returns."""
    if resume is None:
        obs = env.reset()
        alg.reset_skills()
        return obs, torch.zeros(ep_return_shape, device=device)
    env_state, rollout = resume
    obs = env.load_state_dict(env_state)
    alg.skills.copy_(rollout["skills"])
    alg.initial.copy_(rollout["initial"])
    return obs, rollout["ep_return"].to(device).clone()


def guard_step(obs: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor, info: dict):
    """Last line of defence after ``env.step``: a non-finite value the env did not catch never reaches a learner (the
    normaliser would keep it for the rest of the run). Such worlds are zeroed, their transition cut (done) and
    flagged in ``leak [N]``. Returns ``(obs, rewards, dones, leak, info)``, ``info["features"]`` cleaned in place."""
    leak = ~(
        torch.isfinite(obs).all(dim=1)
        & torch.isfinite(rewards).all(dim=1)
        & torch.isfinite(info["features"]).all(dim=1)
    )
    clean = lambda x: torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)  # noqa: E731
    info["features"] = clean(info["features"])
    return clean(obs), clean(rewards), dones | leak, leak, info


class EpisodeStats:
    """One iteration's statistics, accumulated on the device and read once (``tensors()``) at its end.

    Returns of the episodes that ended (termination or time-out), their final distance to the target and success
    (final distance < ``reach_radius``), the mean reward per env step of each group and of each reward term, and the
    counts of worlds reset after a physics blow-up (``info["nonfinite"]``: such a reset ends no episode here) and of
    non-finite values the env let through (``leak``). With ``members`` (a population) every input has the leading
    member axis ([P, N, ...]) and every statistic is per member; ``member(k)`` is member k's.
    """

    def __init__(
        self,
        num_groups: int,
        num_terms: int,
        *,
        reach_radius: float,
        device: torch.device,
        members: tuple[int, ...] = (),
    ):
        z = lambda *shape: torch.zeros((*members, *shape), device=device)  # noqa: E731
        self.reach_radius = reach_radius
        self.ep_sum, self.ep_count, self.final_dist, self.successes = z(num_groups), z(), z(), z()
        self.reward_sum, self.term_sum, self.nonfinite, self.leaked = z(num_groups), z(num_terms), z(), z()

    def add(
        self, ep_return: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor, leak: torch.Tensor, info: dict
    ) -> None:
        """One env step: ``ep_return [..., N, m]`` (the running return of each world's episode) is advanced in place
        and cleared where the episode ended."""
        ep_return += rewards
        blown = leak
        if info.get("nonfinite") is not None:
            self.nonfinite += info["nonfinite"].sum(dim=-1)
            blown = info["nonfinite"] | leak
        self.leaked += leak.sum(dim=-1)
        done_f = (dones & ~blown).float()
        self.ep_sum += (ep_return * done_f[..., None]).sum(dim=-2)
        self.ep_count += done_f.sum(dim=-1)
        dist = info["target_distance"]
        self.final_dist += (dist * done_f).sum(dim=-1)
        self.successes += ((dist < self.reach_radius).float() * done_f).sum(dim=-1)
        self.reward_sum += rewards.mean(dim=-2)
        terms = info.get("reward_terms")
        if terms:
            self.term_sum += torch.stack(list(terms.values()), dim=-1).mean(dim=-2)
        ep_return *= 1.0 - dones.float()[..., None]

    _FIELDS = ("ep_sum", "ep_count", "final_dist", "successes", "reward_sum", "term_sum", "nonfinite", "leaked")

    def reduce(self, ranks: Ranks) -> None:
        """The run's statistics from every data-parallel rank's, in place: counts and sums over worlds add up, the
        means over worlds per step (same number of worlds on each rank) average."""
        ranks.sum_(*self.tensors().values())
        self.reward_sum /= ranks.size
        self.term_sum /= ranks.size

    def tensors(self) -> dict[str, torch.Tensor]:
        return {name: getattr(self, name) for name in self._FIELDS}

    def member(self, k: int) -> EpisodeStats:
        """Member k's statistics (views), as a single run's."""
        out = copy.copy(self)
        for name in self._FIELDS:
            setattr(out, name, getattr(self, name)[k])
        return out


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def truncate_metrics(path: Path, iteration: int) -> None:
    """Keep the metrics.jsonl records of the iterations before ``iteration``: a run resumed from a checkpoint of that
    iteration writes the later ones again (a compact checkpoint is saved every save_interval iterations, the
    records every iteration)."""
    if not path.is_file():
        return
    lines = path.read_text().splitlines(keepends=True)
    keep = [line for line in lines if line.strip() and json.loads(line)["iteration"] < iteration]
    if len(keep) != len(lines):
        atomic_write(path, "".join(keep).encode())
        print(f"{path}: dropped {len(lines) - len(keep)} records from iteration {iteration} on", file=sys.stderr)


def _repair_jsonl(path: Path) -> None:
    """Drop a partial last line of metrics.jsonl (a run killed mid-write), so appended records stay one per line."""
    if not path.is_file():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        keep = data.rfind(b"\n") + 1
        with open(path, "r+b") as f:
            f.truncate(keep)
        print(f"{path}: dropped a partial last record ({len(data) - keep} bytes)", file=sys.stderr)


class ProgressDisplay:
    """Rich progress: a bar over all iterations and a table of the latest metrics (a plain line per update when the
    output is not a terminal, e.g. in CI logs)."""

    def __init__(self, runner: Runner):
        from rich.console import Console

        self.runner = runner
        self.console = Console(stderr=False)
        self.live = None

    def start(self) -> None:
        if not self.console.is_terminal:
            return
        from rich.live import Live
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        )
        self.task = self.progress.add_task(
            "training", total=self.runner.total_iterations, completed=self.runner.iteration
        )
        self.live = Live(self.progress, console=self.console, refresh_per_second=4)
        self.live.start()

    def stop(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None

    @staticmethod
    def _fmt(d: dict | None, digits: int = 2) -> str:
        if d is None:
            return "-"
        return " ".join("-" if v is None else f"{v:.{digits}f}" for v in d.values())

    def update(self, m: dict) -> None:
        div = "-" if m["diversity"] is None else f"{m['diversity']:.3f}"
        if self.live is None:
            self.console.print(
                f"it {m['iteration']:5d} {m['phase']:<10} {m['env_steps_per_s']:9.0f} steps/s | return "
                f"{self._fmt(m['mean_return'])} | v/(a v*) {self._fmt(m['constraint'])} | sigma(mu) "
                f"{self._fmt(m['sigma_mu'])} | diversity {div}"
                + (f" | blow-ups {m['nonfinite_resets']}" if m.get("nonfinite_resets") else ""),
                highlight=False,
                soft_wrap=True,
            )
            return
        from rich.console import Group
        from rich.table import Table

        table = Table(show_header=True, header_style="bold", box=None)
        for col in ("iteration", "phase", "steps/s", "group", "return", "reward/step", "v/(a v*)", "sigma(mu)"):
            table.add_column(col, justify="right")
        groups = list(m["sigma_mu"].keys())
        for j, g in enumerate(groups):
            row0 = (str(m["iteration"]), m["phase"], f"{m['env_steps_per_s']:.0f}") if j == 0 else ("", "", "")

            def get(key, g=g):
                d = m[key]
                return "-" if d is None or d[g] is None else f"{d[g]:.3f}"

            table.add_row(*row0, g, get("mean_return"), get("mean_reward"), get("constraint"), get("sigma_mu"))
        success = "-" if m["success_rate"] is None else f"{m['success_rate']:.2f}"
        extra = (
            f"diversity {div}   episodes {m['episodes']}   success {success}   "
            f"entropy {m['losses']['entropy']:.2f}   sf loss {m['losses']['sf']:.4f}"
            + (f"   blow-ups {m['nonfinite_resets']}" if m.get("nonfinite_resets") else "")
        )
        self.progress.update(self.task, completed=m["iteration"] + 1)
        self.live.update(Group(self.progress, table, extra))
