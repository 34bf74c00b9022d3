"""A population of DOMiNiC runs (one shared env, one stacked learner) reproduces its members' single runs exactly, and
resumes exactly after a Ctrl-C or a stop signal (CPU, real sim).

Exact means bit for bit on the CPU with one torch thread (the smoke preset's): a member's slice of the stacked
learner does the same floating-point operations in the same order as its single run's learner."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
from pathlib import Path

import pytest
import torch

from dominic_newton.checkpoint import Checkpoint
from dominic_newton.population import Population, population_env_cfg
from dominic_newton.preemption import StopRequested, exit_status, stop_on_signals
from dominic_newton.presets import smoke_cfg
from dominic_newton.runner import Runner
from dominic_newton.train_cfg import DominicCfg, ScheduleCfg

TIMING = ("env_steps_per_s", "collection_s", "learn_s", "elapsed_s")
SPECS = [
    dict(seed=3, alpha=(0.9, 0.8, 0.7), l0=1.0),
    dict(seed=4, alpha=(0.5, 0.7, 0.9), l0=0.5, mu_clamp=2.0, group_weights=(1.0, 1.0, 1.0), intrinsic_weight=1.0),
]


def records(run_dir: Path) -> list[dict]:
    recs = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in recs]


def member_cfg(run_dir: Path, *, seed: int, **dominic):
    """The smoke preset with the VdW reward and ``dominic``'s member fields (alpha, l0, ...)."""
    cfg = smoke_cfg()
    cfg.run_dir = str(run_dir)
    cfg.seed = seed
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=8, expert_iterations=1, warm_start_iterations=1, diversity_iterations=2, save_interval=2
    )
    cfg.dominic = dataclasses.replace(cfg.dominic, intrinsic="vdw", **dominic)
    return cfg


def population(tmp: Path, specs: list[dict], expert: Path, **kw) -> Population:
    pop = Population([member_cfg(tmp / f"member{k}", **spec) for k, spec in enumerate(specs)], log=False, **kw)
    pop.start_from(Checkpoint.open(expert))
    return pop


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


@pytest.fixture(scope="module")
def singles(expert, tmp_path_factory):
    """The metrics records of SPECS' single runs from the expert."""
    out = []
    for k, spec in enumerate(SPECS):
        runner = Runner(member_cfg(tmp_path_factory.mktemp(f"single{k}"), **spec), display=False)
        runner.start_from(Checkpoint.open(expert))
        runner.learn()
        out.append(records(runner.run_dir))
    assert out[0] != out[1]  # the members differ, so a swap or a coupling would show
    return out


def test_population_of_two_repeats_the_two_single_runs(expert, singles, tmp_path):
    pop = population(tmp_path, SPECS, expert)
    assert pop.env.num_envs == 2 * pop.members[0].num_envs
    assert pop.alg.members == (2,)  # one stacked learner, not one per member
    pop.learn()
    for k in range(2):
        assert records(tmp_path / f"member{k}") == singles[k], f"member {k}"
    assert pop.env_steps_per_s > 0
    # a member's compact checkpoint is a single run's (what play_skills.py and --resume load)
    compact = tmp_path / "member1" / "checkpoints" / "compact.pt"
    cfg = Checkpoint.open(compact).cfg
    cfg.run_dir = str(tmp_path / "single_from_member1")
    runner = Runner(cfg, display=False)
    runner.load(Checkpoint.open(compact))
    assert runner.iteration == 4
    own, member = runner.alg.state_dict(initial_states=False), pop.alg.state_dict(member=1, initial_states=False)
    for name, value in member["nets"].items():
        assert torch.equal(own["nets"][name], value), name
    for name in ("mu", "vbar", "psi", "v_star", "generator"):
        assert torch.equal(own[name], member[name]), name


def test_a_member_is_its_single_run_whatever_the_others(expert, singles, tmp_path):
    """Member 0 alone (P = 1), or beside a member of another seed, alpha and l0, is member 0's single run."""
    alone = population(tmp_path / "alone", SPECS[:1], expert)
    alone.learn()
    assert records(tmp_path / "alone" / "member0") == singles[0]
    other = dict(seed=9, alpha=(0.6, 0.6, 0.6), l0=3.0)
    pair = population(tmp_path / "pair", [SPECS[0], other], expert)
    pair.learn()
    assert records(tmp_path / "pair" / "member0") == singles[0]
    assert records(tmp_path / "pair" / "member1") != singles[1]


def test_ctrl_c_saves_every_member_and_the_population_resumes_exactly(expert, singles, tmp_path):
    """A KeyboardInterrupt after the first diversity iteration (not a save point) saves every member's compact.pt
    and population.pt at that iteration; the population resumed from them repeats the uninterrupted runs exactly.
    Without population.pt it resumes from the compact checkpoints on a fresh simulation (another trajectory)."""

    def interrupt(pop, iteration):
        if iteration == 2:
            raise KeyboardInterrupt

    for run in ("exact", "fresh"):
        pop = population(tmp_path / run, SPECS, expert, on_iteration=interrupt)
        with pytest.raises(KeyboardInterrupt):
            pop.learn()
        full = tmp_path / run / "member0" / "checkpoints" / "population.pt"
        for k in range(2):
            compact = torch.load(tmp_path / run / f"member{k}" / "checkpoints" / "compact.pt", weights_only=True)
            assert compact["iteration"] == 3
        assert torch.load(full, weights_only=True)["iteration"] == 3
        if run == "fresh":
            full.unlink()
        resumed = Population(
            [member_cfg(tmp_path / run / f"member{k}", **spec) for k, spec in enumerate(SPECS)], log=False
        )
        resumed.load()
        assert resumed.iteration == 3
        resumed.learn()
        for k in range(2):
            got = records(tmp_path / run / f"member{k}")
            assert [r["iteration"] for r in got] == [1, 2, 3]
            if run == "exact":
                assert got == singles[k], f"member {k}"
            else:
                assert got[:2] == singles[k][:2] and got[2] != singles[k][2]


def test_a_ctrl_c_while_the_members_record_an_iteration_leaves_them_all_at_one_iteration(expert, singles, tmp_path):
    """Ctrl-C (SIGINT) lands after member 0 has recorded iteration 2 and before member 1 has: the population finishes
    the iteration's bookkeeping for every member, then saves and raises, so that its members stand at one iteration
    and resume."""
    pop = population(tmp_path, SPECS, expert)
    first, real_record = pop.members[0], pop.members[0].record

    def record(metrics):
        real_record(metrics)
        if metrics["iteration"] == 2:  # the second of the population's three (1-3, after the expert's 0)
            os.kill(os.getpid(), signal.SIGINT)

    first.record = record
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as a command has it (a test worker may not)
    try:
        with pytest.raises(KeyboardInterrupt):
            pop.learn()
    finally:
        signal.signal(signal.SIGINT, previous)
    for k in range(2):
        assert torch.load(tmp_path / f"member{k}" / "checkpoints" / "compact.pt", weights_only=True)["iteration"] == 3
        assert [r["iteration"] for r in records(tmp_path / f"member{k}")] == [1, 2]
    resumed = Population([member_cfg(tmp_path / f"member{k}", **spec) for k, spec in enumerate(SPECS)], log=False)
    resumed.load()
    resumed.learn()
    for k in range(2):
        assert records(tmp_path / f"member{k}") == singles[k], f"member {k}"


def test_members_must_share_env_schedule_and_learner_settings(tmp_path):
    a = member_cfg(tmp_path / "a", **SPECS[0])
    b = member_cfg(tmp_path / "b", **SPECS[1])
    env_cfg = population_env_cfg([a, b])
    assert (env_cfg.num_envs, env_cfg.member_worlds) == (2 * a.env.num_envs, a.env.num_envs)
    b.schedule = dataclasses.replace(b.schedule, diversity_iterations=5)
    with pytest.raises(ValueError, match="member 1 has another --schedule"):
        population_env_cfg([a, b])
    c = member_cfg(tmp_path / "c", **SPECS[1])
    c.dominic = dataclasses.replace(c.dominic, num_skills=3)
    with pytest.raises(ValueError, match="member 1 has another --dominic.num-skills"):
        population_env_cfg([a, c])


def test_a_stop_signal_ends_the_iteration_in_flight_saves_every_member_and_the_population_resumes_exactly(
    expert, singles, tmp_path, capsys
):
    """SIGTERM under stop_on_signals (as examples/study.py runs a population), arriving in the middle of iteration
    2's rollout: the iteration runs to its end and writes its records, then the population stops with StopRequested
    (exit status 143), every member's compact.pt and population.pt at iteration 3 and a one-line message; resumed, it
    repeats the uninterrupted runs exactly."""
    pop = population(tmp_path, SPECS, expert)
    real_step, steps = pop.env.step, [0]
    mid_iteration_2 = pop.members[0].cfg.schedule.num_steps_per_env + 3  # iteration 1's steps came first

    def step(actions):
        steps[0] += 1
        if steps[0] == mid_iteration_2:
            os.kill(os.getpid(), signal.SIGTERM)
        return real_step(actions)

    pop.env.step = step
    capsys.readouterr()
    with stop_on_signals(), pytest.raises(StopRequested) as stopped:
        pop.learn()
    assert exit_status(stopped.value) == 143
    full = tmp_path / "member0" / "checkpoints" / "population.pt"
    assert capsys.readouterr().err.splitlines() == [f"stopped by SIGTERM: saved 2 members and {full} (iteration 3)"]
    assert torch.load(full, weights_only=True)["iteration"] == 3
    for k in range(2):
        compact = torch.load(tmp_path / f"member{k}" / "checkpoints" / "compact.pt", weights_only=True)
        assert compact["iteration"] == 3
        assert records(tmp_path / f"member{k}") == singles[k][:2]  # iterations 1 and 2: the one in flight ended
    resumed = Population([member_cfg(tmp_path / f"member{k}", **spec) for k, spec in enumerate(SPECS)], log=False)
    resumed.load()
    resumed.learn()
    for k in range(2):
        assert records(tmp_path / f"member{k}") == singles[k], f"member {k}"


def plateau_iterations(recs: list[dict], *, window: int, gain: float, min_iterations: int) -> list[int]:
    """The iterations (completed ones) at whose end a run's records say its expert has plateaued (docs/method.md,
    Schedule): at least ``min_iterations`` done, and the mean success rate (none: 0) and finished share of the last
    ``window`` expert iterations each within ``gain`` of the window's before."""
    history = [(r["success_rate"] or 0.0, r["terrain_finished"]) for r in recs if r["phase"] == "expert"]
    out = []
    for done in range(max(min_iterations, 2 * window), len(history) + 1):
        last = [sum(x) / window for x in zip(*history[done - window : done], strict=True)]
        before = [sum(x) / window for x in zip(*history[done - 2 * window : done - window], strict=True)]
        if all(a - b < gain for a, b in zip(last, before, strict=True)):
            out.append(done)
    return out


def test_a_population_ends_its_expert_once_every_member_has_plateaued(tmp_path):
    """Two members train their own experts (seeds 3 and 4, targets close to the spawn so that some episodes succeed)
    under expert_stop="plateau": the expert phase ends, for both, at the first iteration at which each member's
    records show a plateau, before expert_iterations; member 0's own plateau came earlier (a population that
    followed member 0, or any member, would have stopped there)."""
    window, gain, least, most = 1, 0.05, 8, 16
    cfgs = []
    for k, seed in enumerate((3, 4)):
        cfg = smoke_cfg()
        cfg.run_dir, cfg.seed = str(tmp_path / f"member{k}"), seed
        cfg.env = dataclasses.replace(cfg.env, num_envs=16, target_radius=(0.2, 0.3))
        cfg.schedule = ScheduleCfg(
            num_steps_per_env=16,
            expert_iterations=most,
            expert_stop="plateau",
            expert_min_iterations=least,
            expert_plateau_window=window,
            expert_plateau_gain=gain,
            warm_start_iterations=1,
            diversity_iterations=0,
        )
        cfgs.append(cfg)
    pop = Population(cfgs, log=False)
    pop.learn()
    recs = [records(tmp_path / f"member{k}") for k in range(2)]
    plateaus = [plateau_iterations(r, window=window, gain=gain, min_iterations=least) for r in recs]
    common = sorted(set(plateaus[0]) & set(plateaus[1]))
    assert common and common[0] < most, plateaus
    end = common[0]
    assert plateaus[0][0] < end, plateaus  # the scenario tells "every member" from "member 0" (or "any member")
    for k, member in enumerate(pop.members):
        assert member.expert_end == end
        assert [r["phase"] for r in recs[k]] == ["expert"] * end + ["warm_start"]
        assert torch.load(member.checkpoint_dir / "expert.pt", weights_only=True)["expert_end"] == end
    assert pop.alg.v_star_set
