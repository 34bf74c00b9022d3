"""The skills that ship in ``pretrained/paper``: the paper run's compact checkpoint loads on a laptop's CPU and
``python examples/play_skills.py pretrained/paper`` plays its skills in front of the evaluation box."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import torch

from dominic_newton.checkpoint import Checkpoint
from dominic_newton.presets import paper_cfg

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "pretrained" / "paper"


def test_pretrained_run_is_the_paper_preset_in_compact_form():
    """The paper preset as it stood when the run trained: a fixed 1000-iteration expert, Van der Waals with l0 = 2,
    the mixed terrain and its curriculum (the authors' terrain, repulsive reward and plateau rule came after it)."""
    opened = Checkpoint.open(PRETRAINED)
    ckpt_path, ckpt, cfg = opened.path, opened.state, opened.cfg
    assert ckpt_path == PRETRAINED / "checkpoints" / "compact.pt"
    assert ckpt_path.stat().st_size < 10e6  # the bound for a checkpoint in the repository
    assert "env" not in ckpt and "rollout" not in ckpt  # the learner alone
    alg = ckpt["alg"]
    assert alg["v_star_set"] and all(v > 0 for v in alg["v_star"].tolist())  # the expert's v*, every group
    paper = paper_cfg()
    assert cfg.network == paper.network and cfg.ppo == paper.ppo
    assert cfg.dominic == dataclasses.replace(paper.dominic, intrinsic="vdw", l0=2.0)
    then = dataclasses.replace(paper.schedule, expert_iterations=1000, expert_stop="fixed")
    assert dataclasses.replace(cfg.schedule, save_interval=then.save_interval) == then  # but for how often it saved
    assert (cfg.env.num_envs, cfg.env.terrain, cfg.env.curriculum_finish) == (paper.env.num_envs, "mixed", "clamp")
    assert (ckpt["iteration"], ckpt["phase"]) == (then.total_iterations, "done")  # the whole schedule
    expert = Checkpoint.open(PRETRAINED / "checkpoints" / "expert.pt").state
    assert expert["iteration"] == then.expert_iterations
    assert expert["alg"]["v_star"].tolist() == alg["v_star"].tolist()  # v* is the expert's, carried on


def test_the_gpu_runs_learner_resumes_whole_on_the_cpu():
    """expert.pt was written on a GPU (the run's last 25 iterations, and so compact.pt, ran on a CPU). Its learner,
    optimisers included, loads into a CPU learner and steps there; only the sampling generator, whose CUDA state a
    CPU generator cannot take, goes on from this learner's own seed."""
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
    """One on-axis episode per skill, the whole 6 s: the command a user runs straight after the install."""
    cmd = [sys.executable, str(ROOT / "examples" / "play_skills.py"), str(PRETRAINED), "--seeds", "1"]
    res = subprocess.run([*cmd, "--out-dir", str(tmp_path), "--no-robot"], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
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
    assert cfg.env == dataclasses.replace(expert.cfg.env, num_envs=64)  # the mixed terrain v* was measured on
    assert (cfg.schedule.warm_start_iterations, cfg.schedule.diversity_iterations, cfg.dominic.num_skills) == (
        40,
        360,
        8,
    )
    args = ("--preset", "cpu", "--run-dir", str(tmp_path / "run"), "--env.num-envs", "4")
    res = run_main("train_solo", *args, "--schedule.warm-start-iterations", "1", "--schedule.diversity-iterations", "1")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [(r["iteration"], r["phase"]) for r in records] == [(1000, "warm_start"), (1001, "diversity")]
    v_star = expert.state["alg"]["v_star"].tolist()
    assert all(math.isclose(a, b, rel_tol=1e-6) for a, b in zip(records[-1]["v_star"].values(), v_star, strict=True))
