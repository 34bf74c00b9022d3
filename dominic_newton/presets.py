"""The named presets: functions that edit ``TrainCfg``'s defaults (the defaults are the paper's values), what
``--preset`` picks (``PRESETS``) and the other flags edit.

``paper_cfg()`` is docs/method.md's schedule, ``cpu_cfg()`` the shipped expert's warm start and diversity phase on 2
CPU cores in about 15 minutes, ``smoke_cfg()`` a few iterations of each phase for tests.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from .checkpoint import Checkpoint
from .env_cfg import LocalNavEnvCfg
from .sim_cfg import SimCfg
from .train_cfg import DominicCfg, NetworkCfg, PPOCfg, ScheduleCfg, TrainCfg

__all__ = ["PRESETS", "SHIPPED_EXPERT", "cpu_cfg", "paper_cfg", "smoke_cfg"]


def paper_cfg() -> TrainCfg:
    """docs/method.md's run: 4096 envs on the authors' terrain, 48 steps per iteration, an expert until its success
    rate plateaus (at most 3000 iterations; the paper trains its expert separately and does not say for how long),
    then 800 warm-start and 1200 diversity iterations. The terrain collides as its box primitives, which trained 27 %
    faster than its trimesh in less memory (docs/performance.md, Terrain collision paths)."""
    env = LocalNavEnvCfg(num_envs=4096, terrain="dominic", sim=SimCfg(terrain_collision="boxes"))
    return TrainCfg(preset="paper", env=env)


SHIPPED_EXPERT = Path(__file__).resolve().parents[1] / "pretrained" / "paper" / "checkpoints" / "expert.pt"
"""The expert that ships with a checkout of the repository (pretrained/paper); the cpu preset starts from it."""


def cpu_cfg() -> TrainCfg:
    """Skills that reach the target and spread apart on 2 CPU cores in about 15 minutes: the shipped expert's networks,
    normaliser and v* (``SHIPPED_EXPERT``, where the repository is checked out), then 40 warm-start and 360 diversity
    iterations of its 8 skills on 64 worlds of the environment it trained in (its saved env, so that v* and the
    constraints mean what they meant), 24 steps per iteration. ``--expert None`` trains an expert of its own first,
    240 iterations on the authors' terrain, which on 2 cores reach no target: the navigation task itself needs the
    GPU schedule. The preset departs from the paper twice (docs/method.md, Departures): no value clipping, since the
    intrinsic critic starts untrained and a clip of 0.2 lets it move 0.2 per iteration, too slow for a few hundred
    iterations; and a learning rate of 3e-5, since at the paper's 1e-3 the updates on 1,536 samples per iteration
    undo the expert's gait within a hundred iterations."""
    env = LocalNavEnvCfg(num_envs=64, terrain="dominic")
    expert = None
    if SHIPPED_EXPERT.is_file():
        expert = str(SHIPPED_EXPERT)
        env = dataclasses.replace(Checkpoint.open(expert).cfg.env, num_envs=64, member_worlds=None)
    cfg = TrainCfg(preset="cpu", env=env, torch_threads=1, expert=expert)
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=24,
        expert_iterations=240,
        expert_stop="fixed",
        warm_start_iterations=40,
        diversity_iterations=360,
        save_interval=40,
    )
    cfg.dominic = DominicCfg(initial_state_buffer=2048)
    cfg.ppo = PPOCfg(use_clipped_value_loss=False, learning_rate=3e-5)
    return cfg


def smoke_cfg() -> TrainCfg:
    """A couple of iterations of each phase with a handful of envs: for tests (seconds after Warp's kernel cache)."""
    cfg = TrainCfg(preset="smoke", env=LocalNavEnvCfg(num_envs=4, terrain="flat"), torch_threads=1)
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=8, expert_iterations=2, warm_start_iterations=1, diversity_iterations=2, save_interval=2
    )
    cfg.dominic = DominicCfg(num_skills=2, initial_state_buffer=64)
    cfg.network = NetworkCfg(hidden=(32, 32))
    cfg.ppo = PPOCfg(num_epochs=2, num_minibatches=2)
    return cfg


PRESETS = {"paper": paper_cfg, "cpu": cpu_cfg, "smoke": smoke_cfg}
