"""Data-parallel training and the study over ranks (``dominic_newton.distributed``): two processes under torchrun on
the CPU (gloo), the real simulation where a run trains."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from dp_worker import LEARNER_WORLDS, drive_learner, make_learner

from dominic_newton.algo.ppo import DominicPPO
from dominic_newton.checkpoint import Checkpoint
from dominic_newton.distributed import Ranks
from dominic_newton.presets import smoke_cfg
from dominic_newton.runner import Runner
from dominic_newton.train_cfg import DominicCfg, NetworkCfg, PPOCfg, ScheduleCfg, cfg_to_dict

ROOT = Path(__file__).resolve().parents[1]
TIMINGS = ("env_steps_per_s", "collection_s", "learn_s", "elapsed_s")
WORLDS = 8  # the run's; 4 per rank


def torchrun(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", *map(str, args)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


def records(run_dir: Path) -> list[dict]:
    recs = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in recs]


def run_cfg(run_dir: Path, iterations: tuple[int, int, int] = (1, 1, 2)):
    """The smoke preset on 8 worlds with one minibatch per epoch (the run's minibatch is then every sample, on one
    rank as on two): ``iterations`` of expert, warm start and diversity."""
    cfg = smoke_cfg()
    cfg.run_dir = str(run_dir)
    cfg.env = dataclasses.replace(cfg.env, num_envs=WORLDS)
    cfg.ppo = dataclasses.replace(cfg.ppo, num_minibatches=1)
    expert, warm, div = iterations
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=8, expert_iterations=expert, warm_start_iterations=warm, diversity_iterations=div
    )
    return cfg


def shared_state(state: dict) -> dict:
    """A learner's state without what is each rank's own: the initial-state buffer (its worlds' s_0)."""
    return {k: v for k, v in state.items() if k != "initial_states"}


def assert_same(a, b, path=""):
    """Bit for bit: tensors by torch.equal, containers entry by entry, plain values by ==."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    else:
        assert a == b, path


@pytest.fixture(scope="module")
def dp_training(tmp_path_factory):
    """A 2-rank smoke run of 8 worlds (4 iterations: every phase); each rank's learner after each iteration."""
    tmp = tmp_path_factory.mktemp("dp")
    cfg_path = tmp / "cfg.json"
    cfg_path.write_text(json.dumps(cfg_to_dict(run_cfg(tmp / "run"))))
    proc = torchrun(ROOT / "tests" / "dp_worker.py", "train", cfg_path, tmp)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    states = {(r, it): torch.load(tmp / f"rank{r}_it{it}.pt", weights_only=True) for r in (0, 1) for it in range(4)}
    return tmp / "run", states


@pytest.fixture(scope="module")
def one_rank(tmp_path_factory):
    """The same run's first iteration in one process over all 8 worlds: the runner and its learner after it."""
    after = {}
    cfg = run_cfg(tmp_path_factory.mktemp("one") / "run", iterations=(1, 0, 0))
    runner = Runner(cfg, display=False, on_iteration=lambda r, it, m: after.update(copy.deepcopy(r.alg.state_dict())))
    before = copy.deepcopy(runner.alg.nets.state_dict())
    runner.learn()
    return runner, before, after


def test_ranks_hold_the_same_learner_after_every_update(dp_training):
    run_dir, states = dp_training
    for it in range(4):
        assert_same(shared_state(states[0, it]), shared_state(states[1, it]))  # nets, normaliser, mu, vbar, psi, ...
        # ... from different data: each rank's initial states are its own worlds'
        assert not torch.equal(states[0, it]["initial_states"]["obs"], states[1, it]["initial_states"]["obs"])
    first, last = states[0, 0], states[0, 3]
    assert last["phase"] == "diversity" and last["v_star_set"]
    assert not torch.equal(first["mu"], last["mu"]) and last["psi"].abs().sum() > 0  # mu and psi did change
    recs = records(run_dir)  # rank 0 alone wrote the run's records: every world's steps
    assert [r["iteration"] for r in recs] == [0, 1, 2, 3]
    assert [r["env_steps"] for r in recs] == [8 * WORLDS * (it + 1) for it in range(4)]
    assert (run_dir / "config.yaml").is_file() and (run_dir / "checkpoints" / "latest.pt").is_file()


def test_first_update_of_two_ranks_equals_one_rank_over_the_same_worlds(dp_training, one_rank):
    """Rank r simulates the run's worlds [4 r, 4 r + 4) with their single-run random streams, and draws its rows of
    the run's action noise: the first rollout is the single run's, and the update of its halves is the update of
    all of it, up to the order of float sums. (Later rollouts drift apart: contacts amplify those differences.)"""
    (run_dir, states), (runner, before, after) = dp_training, one_rank
    two = states[0, 0]
    rec_one, rec_two = records(runner.run_dir)[0], records(run_dir)[0]
    assert rec_two["mean_reward"] == pytest.approx(rec_one["mean_reward"], rel=1e-5)
    assert rec_two["reward_terms"] == pytest.approx(rec_one["reward_terms"], rel=1e-5, abs=1e-9)
    for key in ("mean", "var"):
        torch.testing.assert_close(two["normalizer"][key], after["normalizer"][key], rtol=1e-5, atol=1e-6)
    assert two["normalizer"]["count"] == after["normalizer"]["count"] == 8 * WORLDS
    torch.testing.assert_close(two["vbar"], after["vbar"], rtol=1e-5, atol=1e-6)
    # Adam's first steps are lr g / (|g| + eps): where a gradient is near zero (|g| ~ eps = 1e-8) its round-off
    # moves the weight by a fraction of lr = 1e-3 (2e-4 seen for one critic weight of these rollouts). So: every
    # weight within half a step, 5e-4, all but a few within 1e-6, against steps of 2e-3 (two epochs); a rank updating
    # on its own half would be off by about a step almost everywhere.
    for key, w in after["nets"].items():
        err = (w - two["nets"][key]).abs()
        assert err.max() < 5e-4 and (err > 1e-6).float().mean() < 1e-3, key
    moved = max((after["nets"][k] - before[k]).abs().max() for k in before)
    assert moved > 1e-3


def test_a_learner_over_two_ranks_equals_one_over_their_worlds_in_every_phase(tmp_path):
    """Identical rollouts (synthetic, independent of the actions), split over the ranks: expert, warm start and
    diversity updates (policy, critics, SFs, normaliser, advantages, vbar, psi, mu, v*) equal the single learner's."""
    proc = torchrun(ROOT / "tests" / "dp_worker.py", "learner", tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    assert_same(shared_state(ranks[0]), shared_state(ranks[1]))
    single = make_learner(LEARNER_WORLDS)
    initial = copy.deepcopy(single.nets.state_dict())
    drive_learner(single, slice(0, LEARNER_WORLDS))
    ref = single.state_dict()
    assert ref["phase"] == "diversity" and ref["mu"].abs().max() > 1e-3 and ref["psi"].abs().max() > 1e-2
    for key in ("mu", "vbar", "psi", "v_star"):
        torch.testing.assert_close(ranks[0][key], ref[key], rtol=1e-5, atol=1e-6)
    for key in ("mean", "var", "count"):
        torch.testing.assert_close(ranks[0]["normalizer"][key], ref["normalizer"][key], rtol=1e-5, atol=1e-6)
    for key, w in ref["nets"].items():
        torch.testing.assert_close(ranks[0]["nets"][key], w, rtol=1e-5, atol=1e-6, msg=key)
        if "mask" not in key:
            assert (w - initial[key]).abs().max() > 1e-3, key  # every network trained


def test_a_two_rank_checkpoint_resumes(dp_training, one_rank, tmp_path):
    """Full form: the same command under torchrun repeats the uninterrupted run's iterations exactly; with another
    number of ranks it is a one-line error. Compact form: any number of ranks (here one process)."""
    run_dir, states = dp_training
    copy_dir = tmp_path / "run"
    shutil.copytree(run_dir / "checkpoints", copy_dir / "checkpoints")
    ckpt = Checkpoint.open(copy_dir / "checkpoints" / "model_000002.pt").state
    assert len(ckpt["ranks"]) == 2 and "env" not in ckpt and "initial_states" not in ckpt["alg"]
    proc = torchrun("examples/train_solo.py", "--resume", copy_dir / "checkpoints" / "model_000002.pt")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert records(copy_dir) == records(run_dir)[2:]

    runner = one_rank[0]
    with pytest.raises(ValueError, match=r"model_000002\.pt: checkpoint of 2 data-parallel rank\(s\), this run has 1"):
        runner.load(Checkpoint.open(copy_dir / "checkpoints" / "model_000002.pt"))
    compact = Checkpoint.open(run_dir / "checkpoints" / "compact.pt").state
    assert compact["curriculum_rows"].shape == (WORLDS,)  # the run's worlds, in the run's order
    runner.load(Checkpoint.open(run_dir / "checkpoints" / "compact.pt"))
    assert runner.iteration == 4
    assert_same(runner.alg.normalizer.state_dict(), states[0, 3]["normalizer"])


def test_a_stacked_population_is_not_data_parallel():
    """Ranks own whole members (the study): a learner with a member axis refuses ranks, in one line."""
    ranks = Ranks(rank=0, size=2, device=torch.device("cpu"))
    with pytest.raises(ValueError, match=r"^DominicPPO: 2 members on 2 ranks \(data parallel is for one run\)$"):
        DominicPPO(
            num_obs=10, num_actions=3, num_groups=3, feature_dim=3, num_envs=4, num_steps=6,
            dominic=[DominicCfg(num_skills=2)] * 2, seed=[0, 1], ppo=PPOCfg(), network=NetworkCfg(hidden=(32, 32)),
            device="cpu", ranks=ranks,
        )  # fmt: skip


def test_num_envs_that_the_ranks_cannot_split_is_one_line():
    proc = torchrun("examples/train_solo.py", "--preset", "smoke", "--env.num-envs", "5", timeout=120)
    assert proc.returncode != 0
    errors = [line for line in proc.stderr.splitlines() if "train_solo.py: error:" in line]
    assert errors == [
        "train_solo.py: error: --env.num-envs: got 5, allowed: a multiple of the 2 ranks of torchrun --nproc-per-node "
        "(2, 4, 6, ...)"
    ]


def test_study_spreads_its_members_over_the_ranks(smoke_run, tmp_path):
    out = tmp_path / "study"
    args = ["examples/study.py", "--from", smoke_run / "checkpoints" / "expert.pt", "--out", out]
    args += ["--panel", "alpha_t", "--l0", "1", "--preset", "smoke", "--device", "cpu"]
    proc = torchrun(*args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    # members 0 and 2 on rank 0, member 1 on rank 1, each rank's as one population on its own simulation
    assert "rank 0: 2 members from" in proc.stdout and "rank 1: 1 members from" in proc.stdout
    study = json.loads((out / "study.json").read_text())
    assert len(study["members"]) == 3 and study["env_steps_per_s"] > 0
    for m in study["members"]:
        assert m["result"]["iteration"] == smoke_cfg().schedule.total_iterations - 1, m["name"]
        assert (out / m["name"] / "checkpoints" / "compact.pt").is_file()
    names = [m["name"] for m in study["members"]]  # each rank's population, one stacked learner: its population.pt
    pops = {k: torch.load(out / names[k] / "checkpoints" / "population.pt", weights_only=True) for k in (0, 1)}
    assert {k: p["members"] for k, p in pops.items()} == {0: [names[0], names[2]], 1: [names[1]]}
    again = torchrun(*args)  # all done: nothing reruns
    assert again.returncode == 0 and "members from" not in again.stdout
    assert json.loads((out / "study.json").read_text())["members"] == study["members"]
