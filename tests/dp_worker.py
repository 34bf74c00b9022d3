"""Data-parallel processes for ``tests/test_distributed.py``, started under torchrun on the CPU (gloo):

torchrun --standalone --nproc-per-node 2 tests/dp_worker.py train CFG.json OUT_DIR
    a training run (``Runner(ranks=...)``); every rank writes its learner's state after each iteration to
    ``OUT_DIR/rank<r>_it<i>.pt``, so the test can compare the ranks.
torchrun --standalone --nproc-per-node 2 tests/dp_worker.py learner OUT_DIR
    ``drive_learner`` on this rank's share of ``LEARNER_WORLDS`` synthetic worlds; writes ``OUT_DIR/rank<r>.pt``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from dominic_newton.algo.ppo import PHASES, DominicPPO
from dominic_newton.distributed import Ranks
from dominic_newton.runner import Runner
from dominic_newton.train_cfg import DominicCfg, NetworkCfg, PPOCfg, cfg_from_dict

LEARNER_WORLDS = 8


def make_learner(num_envs: int, ranks: Ranks | None = None) -> DominicPPO:
    """A small learner (10 observations, 3 actions, 2 skills drawn anew at each reset), one minibatch per epoch."""
    return DominicPPO(
        num_obs=10, num_actions=3, num_groups=3, feature_dim=3, num_envs=num_envs, num_steps=6,
        dominic=DominicCfg(num_skills=2, initial_state_buffer=64, skill_assignment="resample"),
        ppo=PPOCfg(num_epochs=2, num_minibatches=1), network=NetworkCfg(hidden=(32, 32)), device="cpu", ranks=ranks,
    )  # fmt: skip


def drive_learner(alg: DominicPPO, rows: slice) -> None:
    """One iteration of each phase on rollouts of ``LEARNER_WORLDS`` worlds drawn from one seed (the same in every
    process; they do not depend on the actions), of which ``alg`` sees ``rows``.

    Each iteration starts from the same state of the learner's generator: its minibatch permutation draws as many
    numbers as the learner has samples (a rank T N, the single run T G N), and so would shift the next iteration's
    action noise between a rank and the single run."""
    gen = torch.Generator().manual_seed(7)
    t, n = alg.num_steps, LEARNER_WORLDS
    for it, phase in enumerate(PHASES):
        if phase != "expert" and not alg.v_star_set:
            alg.finish_expert()
        alg.phase = phase
        alg.generators[0].manual_seed(100 + it)
        obs = torch.randn(t + 1, n, alg.num_obs, generator=gen)
        rewards = torch.rand(t, n, alg.num_groups, generator=gen)
        dones = torch.rand(t, n, generator=gen) < 0.25
        features = torch.randn(t, n, alg.feature_dim, generator=gen)
        for k in range(t):
            alg.act(obs[k, rows])
            alg.process_env_step(rewards[k, rows], dones[k, rows], {"features": features[k, rows]})
        alg.compute_returns(obs[t, rows])
        alg.update()


def train(cfg_path: str, out: str) -> None:
    cfg = cfg_from_dict(json.loads(Path(cfg_path).read_text()))
    ranks = Ranks.start("cpu")

    def dump(runner: Runner, it: int, metrics: dict) -> None:
        torch.save(runner.alg.state_dict(), Path(out) / f"rank{ranks.rank}_it{it}.pt")

    Runner(cfg, ranks=ranks, display=False, on_iteration=dump).learn()
    ranks.stop()


def learner(out: str) -> None:
    ranks = Ranks.start("cpu")
    alg = make_learner(LEARNER_WORLDS // ranks.size, ranks)
    drive_learner(alg, ranks.shard(alg.num_envs))
    torch.save(alg.state_dict(), Path(out) / f"rank{ranks.rank}.pt")
    ranks.stop()


if __name__ == "__main__":
    {"train": train, "learner": learner}[sys.argv[1]](*sys.argv[2:])
