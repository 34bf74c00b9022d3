"""A population of P independent DOMiNiC runs in one process: one shared simulation, one stacked learner.

The members share one Newton model of ``P x N`` worlds: member k owns the contiguous worlds ``[k N, (k + 1) N)``, and
``LocalNavEnvCfg.member_worlds = N`` gives world ``w`` the random stream of world ``w % N`` (resets, noise, pushes,
domain randomisation, tile column). They share one learner too: ``DominicPPO`` built with one config and seed per
member, every network, optimiser state, multiplier, moving average, psi, alpha, l0, normaliser and generator stacked
along a leading member axis, so that a rollout step is one forward pass and an update step one backward pass for all
members (on the GPU the update is launch-bound: P runs cost about one run's launches). Nothing couples two members:
each acts, samples its minibatches and normalises its advantages on its own worlds' data, its gradients and their
clipped norms are its own, and nearest skills are taken within its own psi. So member k repeats, on the CPU and bit
for bit, the single run of its configuration on ``N`` worlds (``tests/test_population.py``).

Each member keeps a run directory of a single run: ``config.yaml``, ``metrics.jsonl`` and ``checkpoints/compact.pt``
(with ``expert.pt`` if the expert phase ends inside the population), kept by a ``runner.Run`` of the member's slice of
the stacked learner and its worlds. Every iteration is ``runner.train_iteration``, a single run's, and each member's
record ``metrics.metrics_record`` of its own values. Member 0's ``checkpoints/population.pt`` holds what an exact
resume needs on top (``Population.save``): the shared simulation, the rollout in flight and every member's full
learner state.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import torch

from .algo.ppo import DominicPPO, check_member_cfgs
from .checkpoint import CHECKPOINT_VERSION, Checkpoint, atomic_save, get_rng_state, set_rng_state
from .config import resolve_device
from .metrics import metrics_record
from .preemption import check_stop, interrupts_deferred, stop_reason
from .runner import Rollout, Run, train_iteration
from .train_cfg import TrainCfg

__all__ = ["Population", "population_env_cfg"]

POPULATION_CHECKPOINT = "population.pt"
"""Member 0's checkpoints/ file of the population's shared state (``Population.save``)."""


def population_env_cfg(cfgs: list[TrainCfg]):
    """The shared env's configuration: the members' common env with ``P x N`` worlds, ``N`` per member.

    ValueError (one line) unless every member has the same env, schedule, device, PPO and network settings and
    DOMiNiC settings that differ only where the stacked learner allows (``algo.ppo.MEMBER_FIELDS``): they run in
    lockstep in one learner."""
    first = cfgs[0]
    for k, cfg in enumerate(cfgs[1:], start=1):
        for what in ("env", "schedule", "device", "ppo", "network"):
            if getattr(cfg, what) != getattr(first, what):
                raise ValueError(f"population: member {k} has another --{what} than member 0 (members share them)")
    check_member_cfgs([c.dominic for c in cfgs])
    return dataclasses.replace(first.env, num_envs=len(cfgs) * first.env.num_envs, member_worlds=first.env.num_envs)


OnPopulationIteration = Callable[["Population", int], None]


class Population:
    """P DOMiNiC runs on one shared env and one stacked learner (see the module docstring).

    Args:
        cfgs: one resolved ``TrainCfg`` per member, each with its own ``run_dir``; the same env (``env.num_envs``
            is the member's N), schedule, device, PPO and network settings (``population_env_cfg``).
        env: an already built shared env of ``population_env_cfg(cfgs)``; built if None.
        device: overrides the members' device.
        log: print one progress line per ``log_interval`` iterations.
        on_iteration: optional ``on_iteration(population, iteration)`` after each iteration (its records written,
            its checkpoints saved); ``iteration`` is the index of the iteration just finished.
    """

    def __init__(
        self,
        cfgs: list[TrainCfg],
        *,
        env: Any = None,
        device: str | None = None,
        log: bool = True,
        on_iteration: OnPopulationIteration | None = None,
    ):
        if not cfgs:
            raise ValueError("population: no members")
        for cfg in cfgs:
            cfg.validate()
        env_cfg = population_env_cfg(cfgs)
        first = cfgs[0]
        device = resolve_device(device or first.device)
        if first.torch_threads is not None:
            torch.set_num_threads(first.torch_threads)
        if env is None:
            from .env import LocalNavEnv

            env = LocalNavEnv(env_cfg, device=device)
        self.env = env
        self.alg = DominicPPO(
            num_obs=env.num_obs,
            num_actions=env.num_actions,
            num_groups=env.num_reward_groups,
            feature_dim=env.feature_dim,
            num_envs=first.env.num_envs,
            num_steps=first.schedule.num_steps_per_env,
            dominic=[c.dominic for c in cfgs],
            ppo=first.ppo,
            network=first.network,
            device=device,
            seed=[c.seed for c in cfgs],
        )
        self.members = [Run(cfg, env=env, alg=self.alg, member=k) for k, cfg in enumerate(cfgs)]
        self.checkpoint_path = self.members[0].checkpoint_dir / POPULATION_CHECKPOINT
        self.log = log
        self.on_iteration = on_iteration
        self.env_steps_per_s: float | None = None  # of the whole population, last iteration (rollout and update)
        self.rollout: Rollout | None = None  # None until the simulation starts (learn) or population.pt loads

    @property
    def iteration(self) -> int:
        return self.members[0].iteration

    def _names(self) -> list[str]:
        return [m.run_dir.name for m in self.members]

    def start_from(self, ckpt: Checkpoint) -> None:
        """Every member starts from the same saved learner: an expert or a shared warm start (``Run.start_from``)."""
        for member in self.members:
            member.start_from(ckpt)

    def load(self) -> None:
        """Resume every member from its ``checkpoints/compact.pt`` and drop its metrics records past the checkpoint.
        Where member 0's ``population.pt`` holds these members at that iteration, the simulation, the rollout in
        flight and the full learners come from it (the uninterrupted run's iterations repeat exactly on the CPU);
        otherwise the simulation starts afresh on the saved curriculum rows (as ``Run.load`` from a compact
        checkpoint). ValueError (one line) when the members stand at different iterations."""
        for member in self.members:
            member.load(Checkpoint.open(member.checkpoint_dir / "compact.pt"))
        its = {m.iteration for m in self.members}
        if len(its) > 1:
            raise ValueError(f"population: members' checkpoints stand at different iterations {sorted(its)}")
        full = self._read_full_checkpoint()
        if full is not None:
            for k, state in enumerate(full["learners"]):
                self.alg.load_state_dict(state, member=k)
            set_rng_state(full["rng"])
            self.rollout = Rollout.start(self.env, self.alg, full)

    def _read_full_checkpoint(self) -> dict | None:
        """``population.pt`` when it belongs to these members at their iteration, else None (with a note why)."""
        path = self.checkpoint_path
        if not path.is_file():
            return None
        try:
            ckpt = torch.load(path, map_location=self.alg.device, weights_only=True)
            found = (ckpt["version"], ckpt["members"], ckpt["iteration"])
        except Exception as e:  # unreadable or foreign: the compact checkpoints still resume
            found = f"unreadable ({type(e).__name__})"
        if found == (CHECKPOINT_VERSION, self._names(), self.iteration):
            return ckpt
        print(f"{path}: not these members at iteration {self.iteration} ({found}); a fresh simulation", file=sys.stderr)
        return None

    def save(self) -> None:
        """Every member's ``compact.pt``, then ``population.pt`` (each atomically): the shared simulation, the rollout
        in flight (skills, initial flags, running returns), every member's full learner and the RNG states."""
        for m in self.members:
            m.save_compact("compact.pt")
        if self.rollout is None:  # nothing simulated yet
            return
        alg = self.alg
        state = dict(
            version=CHECKPOINT_VERSION,
            iteration=self.iteration,
            members=self._names(),
            env=self.env.state_dict(),
            rollout=self.rollout.state(alg),
            learners=[alg.state_dict(member=k) for k in range(len(self.members))],
            rng=get_rng_state(),
        )
        atomic_save(state, self.checkpoint_path)

    def learn(self, *, until: int | None = None) -> None:
        """Run the remaining iterations (up to ``until`` completed ones, if given) of every member in lockstep: the
        shared rollout (each member acting on its own worlds), the stacked update, then each member's metrics.jsonl
        record (``dominic_newton.metrics``) and checkpoints (``save`` every ``save_interval`` iterations, at each
        phase end and at the stop). The members share one schedule: the expert phase runs its ``expert_iterations``
        (``ScheduleCfg.expert_stop`` is a single run's). Ctrl-C saves (``save``) and re-raises KeyboardInterrupt; as
        for a single run, the interrupted iteration's samples are dropped. So does SIGTERM / SIGUSR1 under
        ``preemption.stop_on_signals``, between two iterations (``StopRequested``)."""
        env, alg, members = self.env, self.alg, self.members
        first = members[0]
        p, steps = len(members), first.cfg.schedule.num_steps_per_env
        stop = first.total_iterations if until is None else min(until, first.total_iterations)
        if self.rollout is None:
            self.rollout = Rollout.start(env, alg)
        run_start = time.perf_counter()
        try:
            while first.iteration < stop:
                check_stop()  # SIGTERM / SIGUSR1 under preemption.stop_on_signals: stop between iterations
                it = first.iteration
                phase = first.phase_at(it)
                values, times = train_iteration(env, alg, self.rollout, phase, first.cfg.schedule, run_start=run_start)
                self.env_steps_per_s = steps * env.num_envs / max(time.perf_counter() - times.start, 1e-9)
                with interrupts_deferred():  # every member's counter, record and checkpoints, or none
                    records = [
                        metrics_record(r.layout, it, phase, v, v_star_set=alg.v_star_set, times=times)
                        for r, v in zip(members, values, strict=True)
                    ]
                    for r, record in zip(members, records, strict=True):
                        r.iteration = it + 1
                        r.record(record)
                    if phase == "expert" and first.iteration == first.phase_end("expert"):
                        alg.finish_expert()
                        for r in members:
                            r.expert_end = first.iteration
                            r.save_compact("expert.pt")
                    done = first.iteration
                    if done % first.cfg.schedule.save_interval == 0 or done in (first.phase_end(phase), stop):
                        self.save()
                if self.log and (it % first.cfg.log_interval == 0 or done == stop):
                    div = " ".join("-" if r["diversity"] is None else f"{r['diversity']:.2f}" for r in records)
                    print(
                        f"it {it:5d} {phase:<10} {p} members {self.env_steps_per_s:9.0f} steps/s | diversity {div}",
                        flush=True,
                    )
                if self.on_iteration is not None:
                    self.on_iteration(self, it)
        except KeyboardInterrupt as e:
            self.save()
            print(
                f"{stop_reason(e)}: saved {p} members and {self.checkpoint_path} (iteration {self.iteration})",
                file=sys.stderr,
            )
            raise
