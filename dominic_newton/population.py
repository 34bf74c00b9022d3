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
the stacked learner and its worlds. A population is a ``runner.Trainer``, as a single run is: one loop
(``Trainer.learn``) walks the members through their one schedule, every iteration a single run's
(``runner.train_iteration``) and each member's record ``metrics.metrics_record`` of its own values; the expert phase
ends once every member's plateau rule holds (``ScheduleCfg.expert_stop``, docs/method.md). Member 0's
``checkpoints/population.pt`` holds what an exact resume needs on top (``Population.save``): the shared simulation,
the rollout in flight and every member's full learner state.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from typing import Any

import torch

from .algo.members import check_member_cfgs
from .algo.ppo import DominicPPO, Phase
from .checkpoint import CHECKPOINT_VERSION, Checkpoint, atomic_save, get_rng_state, set_rng_state
from .config import resolve_device
from .runner import Rollout, Run, Trainer
from .train_cfg import TrainCfg

__all__ = ["Population", "population_env_cfg"]

POPULATION_CHECKPOINT = "population.pt"
"""Member 0's checkpoints/ file of the population's shared state (``Population.save``)."""


def population_env_cfg(cfgs: list[TrainCfg]):
    """The shared env's configuration: the members' common env with ``P x N`` worlds, ``N`` per member.

    ValueError (one line) unless every member has the same env, schedule, device, PPO and network settings and
    DOMiNiC settings that differ only where the stacked learner allows (``algo.members.MEMBER_FIELDS``): they run in
    lockstep in one learner."""
    first = cfgs[0]
    for k, cfg in enumerate(cfgs[1:], start=1):
        for what in ("env", "schedule", "device", "ppo", "network"):
            if getattr(cfg, what) != getattr(first, what):
                raise ValueError(f"population: member {k} has another --{what} than member 0 (members share them)")
    check_member_cfgs([c.dominic for c in cfgs])
    return dataclasses.replace(first.env, num_envs=len(cfgs) * first.env.num_envs, member_worlds=first.env.num_envs)


OnPopulationIteration = Callable[["Population", int], None]


class Population(Trainer):
    """P DOMiNiC runs on one shared env and one stacked learner (see the module docstring), trained by
    ``Trainer.learn``: every ``save_interval`` iterations, at each phase end, at ``until`` and on a stop it ``save``s.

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

    # -- the loop's parts (``runner.Trainer.learn``) --------------------------------------------------------------
    @property
    def runs(self) -> list[Run]:
        return self.members

    def _save_on_stop(self) -> str:
        self.save()
        return f"{len(self.members)} members and {self.checkpoint_path}"

    def _after_iteration(self, it: int, phase: Phase, records: list[dict], *, show: bool) -> None:
        if self.log and show:
            div = " ".join("-" if r["diversity"] is None else f"{r['diversity']:.2f}" for r in records)
            print(
                f"it {it:5d} {phase:<10} {len(records)} members {self.env_steps_per_s:9.0f} steps/s | diversity {div}",
                flush=True,
            )
        if self.on_iteration is not None:
            self.on_iteration(self, it)
