"""The skills that ship in ``pretrained/``: today's paper preset's best sweep member (``paper``, with its expert) and
the member whose skills detour (``detours``). Their compact checkpoints load on a laptop's CPU and
``python examples/play_skills.py pretrained/paper`` plays the skills in front of the evaluation box."""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
from pathlib import Path

import pytest
import torch
from example_scripts import example

from dominic_newton.checkpoint import Checkpoint
from dominic_newton.presets import paper_cfg

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "pretrained" / "paper"


@pytest.mark.parametrize(
    ("run", "member"), [("paper", dict(intrinsic="vdw", l0=1.0)), ("detours", dict())], ids=["paper", "detours"]
)
def test_pretrained_runs_are_the_paper_preset_in_compact_form(run, member):
    """Each shipped run is today's paper preset (its expert to the plateau, its warm start, 1200 diversity iterations
    on 1024 worlds a sweep member) but for its member flags, and its skills carry the shipped expert's v*."""
    opened = Checkpoint.open(ROOT / "pretrained" / run)
    ckpt_path, ckpt, cfg = opened.path, opened.state, opened.cfg
    assert ckpt_path == ROOT / "pretrained" / run / "checkpoints" / "compact.pt"
    assert ckpt_path.stat().st_size < 10e6  # the bound for a checkpoint in the repository
    assert "env" not in ckpt and "rollout" not in ckpt  # the learner alone
    paper = paper_cfg()
    assert cfg.network == paper.network and cfg.ppo == paper.ppo
    assert cfg.dominic == dataclasses.replace(paper.dominic, **member)
    assert cfg.schedule == dataclasses.replace(paper.schedule, diversity_iterations=1200, save_interval=50)
    assert cfg.env == dataclasses.replace(paper.env, num_envs=1024)  # the authors' terrain, box collision
    expert = Checkpoint.open(PRETRAINED / "checkpoints" / "expert.pt")
    assert (ckpt["iteration"], ckpt["phase"], expert.iteration) == (2904, "done", 904)  # the plateau's end + 2000
    alg = ckpt["alg"]
    assert alg["v_star_set"] and alg["v_star"].tolist() == expert.state["alg"]["v_star"].tolist()
    records = [json.loads(line) for line in gzip.open(ROOT / "pretrained" / run / "metrics.jsonl.gz", "rt")]
    assert [r["iteration"] for r in records] == list(range(2904))  # the whole schedule, one record an iteration


def test_the_gpu_runs_learner_resumes_whole_on_the_cpu():
    """expert.pt was written on a GPU. Its learner, optimisers included, loads into a CPU learner and steps there; only
    the sampling generator, whose CUDA state a CPU generator cannot take, goes on from this learner's own seed."""
    from dominic_newton.algo.ppo import DominicPPO

    opened = Checkpoint.open(PRETRAINED / "checkpoints" / "expert.pt")
    ckpt, cfg = opened.state, opened.cfg
    saved = ckpt["alg"]
    assert saved["generator"].numel() == 16  # a CUDA generator's state (a CPU one's is 5056 bytes)
    sizes = dict(num_obs=171, num_actions=12, num_groups=3, feature_dim=3)  # docs/method.md's observation and groups
    algo = DominicPPO(
        **sizes, num_envs=8, num_steps=1, device="cpu", dominic=cfg.dominic, ppo=cfg.ppo, network=cfg.network
    )
    fresh = algo.generators[0].get_state()
    algo.load_state_dict(saved)
    assert algo.phase == "expert" and algo.v_star_set
    for key in ("mu", "vbar", "psi", "v_star"):
        assert torch.equal(getattr(algo, key), saved[key]), key
    adam = algo.optimizer.state_dict()["state"]
    assert adam and all(
        torch.equal(entry["exp_avg"], saved["optimizer"]["state"][i]["exp_avg"]) for i, entry in adam.items()
    )
    assert torch.equal(algo.generators[0].get_state(), fresh)
    # the GPU's fused, capturable Adam state steps here as a CPU optimiser's
    for opt in (algo.optimizer, algo.sf_optimizer):
        assert not any(group.get("capturable") or group.get("fused") for group in opt.param_groups)
        for group in opt.param_groups:
            for p in group["params"]:
                p.grad = torch.ones_like(p)
        opt.step()


def test_pretrained_skills_play_on_the_cpu_and_head_for_the_target(tmp_path):
    """One on-axis episode per skill, the whole 6 s: the command a user runs straight after the install
    (``play_skills.py pretrained/paper --seeds 1``, its main in this process: the command itself is
    tests/test_play_skills.py's)."""
    import tyro

    play = example("play_skills")
    play.main(tyro.cli(play.PlayArgs, args=[str(PRETRAINED), "--seeds", "1", "--out-dir", str(tmp_path), "--no-robot"]))
    report = json.loads((tmp_path / "eval.json").read_text())
    skills = report["skills"]
    assert [s["skill"] for s in skills] == list(range(paper_cfg().dominic.num_skills))
    assert all(math.isfinite(v) for s in skills for v in s["value"])
    # every skill starts 3.5 m from the target with the box in between; trained skills end far closer, an untrained
    # policy where it started (play_skills' default distance)
    mean_final = sum(s["final_distance"] for s in skills) / len(skills)
    assert mean_final < 1.75, [round(s["final_distance"], 2) for s in skills]


def test_the_cpu_preset_trains_the_shipped_experts_skills_in_its_environment(run_main, tmp_path):
    """A laptop's first run: the shipped expert's networks and v*, its saved environment on 64 worlds, then the warm
    start and the diversity phase (here one iteration of each on 4 worlds)."""
    from dominic_newton.presets import SHIPPED_EXPERT, cpu_cfg

    cfg = cpu_cfg()
    expert = Checkpoint.open(SHIPPED_EXPERT)
    assert cfg.expert == str(PRETRAINED / "checkpoints" / "expert.pt")
    assert cfg.env == dataclasses.replace(expert.cfg.env, num_envs=64)  # the terrain v* was measured on
    assert (cfg.schedule.warm_start_iterations, cfg.schedule.diversity_iterations, cfg.dominic.num_skills) == (
        40,
        360,
        8,
    )
    args = ("--preset", "cpu", "--run-dir", str(tmp_path / "run"), "--env.num-envs", "4")
    res = run_main("train_solo", *args, "--schedule.warm-start-iterations", "1", "--schedule.diversity-iterations", "1")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [(r["iteration"], r["phase"]) for r in records] == [(904, "warm_start"), (905, "diversity")]
    v_star = expert.state["alg"]["v_star"].tolist()
    assert all(math.isclose(a, b, rel_tol=1e-6) for a, b in zip(records[-1]["v_star"].values(), v_star, strict=True))
