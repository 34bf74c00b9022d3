"""A population of DOMiNiC runs on one shared env reproduces its members' single runs exactly (CPU, real sim)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from dominic_newton.population import Population, population_env_cfg
from dominic_newton.runner import Runner
from dominic_newton.train_cfg import DominicCfg, ScheduleCfg, smoke_cfg

TIMING = ("env_steps_per_s", "collection_s", "learn_s", "elapsed_s")


def records(run_dir: Path) -> list[dict]:
    recs = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in recs]


def member_cfg(run_dir: Path, *, seed: int, alpha: tuple[float, float, float]):
    cfg = smoke_cfg()
    cfg.run_dir = str(run_dir)
    cfg.seed = seed
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=8, expert_iterations=1, warm_start_iterations=1, diversity_iterations=2, save_interval=2
    )
    cfg.dominic = dataclasses.replace(cfg.dominic, alpha=alpha, intrinsic="vdw", l0=1.0)
    return cfg


@pytest.fixture(scope="module")
def expert(tmp_path_factory):
    """A one-iteration smoke expert (compact form)."""
    cfg = smoke_cfg()
    cfg.run_dir = str(tmp_path_factory.mktemp("expert"))
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=8, expert_iterations=1, warm_start_iterations=0, diversity_iterations=0
    )
    cfg.dominic = DominicCfg(num_skills=2, initial_state_buffer=64)
    runner = Runner(cfg, display=False)
    runner.learn()
    return runner.checkpoint_dir / "expert.pt"


def test_population_of_two_repeats_the_two_single_runs(expert, tmp_path):
    specs = [dict(seed=3, alpha=(0.9, 0.8, 0.7)), dict(seed=4, alpha=(0.5, 0.7, 0.9))]
    singles = []
    for k, spec in enumerate(specs):
        runner = Runner(member_cfg(tmp_path / f"single{k}", **spec), display=False)
        runner.load_expert(expert)
        runner.learn()
        singles.append(records(runner.run_dir))
    assert singles[0] != singles[1]  # the members differ, so a swap or a coupling would show

    cfgs = [member_cfg(tmp_path / f"member{k}", **spec) for k, spec in enumerate(specs)]
    pop = Population(cfgs, log=False)
    assert pop.env.num_envs == 2 * cfgs[0].env.num_envs
    pop.load_expert(expert)
    pop.learn()
    for k in range(2):
        assert records(tmp_path / f"member{k}") == singles[k], f"member {k}"
        assert (tmp_path / f"member{k}" / "checkpoints" / "compact.pt").is_file()
    assert pop.env_steps_per_s > 0


def test_members_must_share_env_and_schedule(tmp_path):
    a = member_cfg(tmp_path / "a", seed=0, alpha=(0.9, 0.8, 0.7))
    b = member_cfg(tmp_path / "b", seed=0, alpha=(0.9, 0.8, 0.7))
    b.schedule = dataclasses.replace(b.schedule, diversity_iterations=5)
    with pytest.raises(ValueError, match="member 1 has another --schedule"):
        population_env_cfg([a, b])
    env_cfg = population_env_cfg([a, a])
    assert (env_cfg.num_envs, env_cfg.member_worlds) == (2 * a.env.num_envs, a.env.num_envs)
