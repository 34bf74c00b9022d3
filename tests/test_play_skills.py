"""Skill evaluation on the real simulator (Warp CPU): rollouts on the evaluation box, the training logger, and
``examples/play_skills.py`` on a smoke checkpoint: in the env the run trained in, and with a readable table."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import tyro
import yaml
from example_scripts import example

from dominic_newton import evaluation as ev
from dominic_newton.checkpoint import load_learner
from dominic_newton.terrains.geometry import BOX_SIDES
from dominic_newton.viz.training import make_training_logger

ROOT = Path(__file__).resolve().parents[1]
NUM_SKILLS, NUM_SEEDS = 2, 1


@pytest.fixture(scope="module")
def eval_env():
    """2 worlds on the evaluation box, as the training logger builds them from a training config."""
    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg

    run = LocalNavEnvCfg(num_envs=64, terrain="flat", seed=5, sigma_torque=200.0, curriculum=True)
    return LocalNavEnv(ev.evaluation_env_cfg(run, NUM_SKILLS * NUM_SEEDS), device="cpu")


def _algo(env):
    from dominic_newton.algo.ppo import DominicPPO
    from dominic_newton.presets import smoke_cfg

    cfg = smoke_cfg()
    algo = DominicPPO.for_env(env, dominic=cfg.dominic, ppo=cfg.ppo, network=cfg.network, num_steps=1)
    return algo


def test_evaluation_env_cfg_moves_to_the_box(eval_env):
    cfg = eval_env.cfg
    assert cfg.terrain == "eval_box" and cfg.num_envs == 2 and not cfg.curriculum and not cfg.random_episode_start
    assert cfg.push_interval_s == 0.0 and cfg.seed == 5 and cfg.sigma_torque == 200.0  # the run's rewards are kept
    run = dataclasses.replace(cfg, push_interval_s=2.0)
    boxes = ev.evaluation_env_cfg(run, 3, terrain="boxes", pushes=True, seed=9)
    assert (boxes.terrain, boxes.terrain_rows, boxes.seed, boxes.push_interval_s) == ("boxes", 4, 9, 2.0)
    box = eval_env.terrain.boxes
    np.testing.assert_allclose(box, [[0, 0, 0.1, 1.4, 1.4, 0.2, 0]], atol=1e-6)


def test_rollout_on_eval_box_matches_the_env_state(eval_env):
    env = eval_env
    sc = ev.eval_box_scenario(
        env.terrain,
        num_skills=NUM_SKILLS,
        num_seeds=NUM_SEEDS,
        spawn_height=env.cfg.robot.spawn_height,
        target_height=env.cfg.target_height,
    )
    default_pose = lambda obs, skills: torch.zeros(obs.shape[0], env.num_actions)  # hold the default joint pose
    steps = 40
    r = ev.rollout_skills(env, default_pose, sc, num_steps=steps)
    assert r.xy.shape == (NUM_SKILLS, NUM_SEEDS, steps, 2)
    assert r.body_q.shape == (NUM_SKILLS, NUM_SEEDS, steps, len(env.body_names), 7)
    # The first sample is the placement; the base link's transform is the base pose.
    np.testing.assert_allclose(r.xy[:, 0, 0], sc.start_pos_w[:, :2], atol=1e-5)
    np.testing.assert_allclose(r.yaw[:, 0, 0], sc.start_yaw, atol=1e-5)
    base = env.body_names.index("base_link")
    np.testing.assert_allclose(r.body_q[..., base, :2], r.xy, atol=1e-6)
    np.testing.assert_allclose(r.body_q[..., base, 2], r.z, atol=1e-6)
    # Standing in place 3.5 m in front of the target: no fall, the distance stays about |start - target|.
    assert not r.terminated.any()
    assert np.all(np.abs(r.xy - r.xy[:, :, :1]) < 0.2)
    dist0 = np.linalg.norm(sc.start_pos_w[:, :2] - sc.target_pos_w[:, :2], axis=1)
    np.testing.assert_allclose(r.final_distance[:, 0], dist0, atol=0.25)
    # Outside the last second no task reward; the robot never crossed the box centre line.
    assert np.all(r.rewards[..., 0] == 0.0)
    assert ev.box_sides(r, sc) == [["none"], ["none"]]
    # The URDF visuals posed by the recorded transforms (x, y, z, w quaternions) stand on the ground like the physics:
    # the feet touch z = 0, nothing sinks below it.
    from dominic_newton.viz.recording import load_robot_visuals

    lowest = {}
    for lv in load_robot_visuals(env.robot.urdf_path, env.body_names):
        pose = r.body_q[0, 0, -1, lv.body_index].astype(np.float64)
        lowest[lv.name] = (ev.rotate_by_quat_xyzw(pose[3:], lv.vertices.astype(np.float64)) + pose[:3])[:, 2].min()
    feet = [lowest[f"{leg}_FOOT"] for leg in ("FL", "FR", "HL", "HR")]
    np.testing.assert_allclose(feet, 0.0, atol=0.015)
    assert min(lowest.values()) > -0.015
    # A second rollout starts from the same placement again (reset_to restarts every episode at t = 0).
    r2 = ev.rollout_skills(env, default_pose, sc, num_steps=steps, record_bodies=False)
    assert r2.body_q is None
    np.testing.assert_allclose(r2.xy[:, :, 0], r.xy[:, :, 0], atol=1e-6)


def test_skill_evaluator_builds_the_scene_of_its_terrain():
    """The one evaluator of play_skills, sim2sim and the training view: its terrain picks the env's scene and the
    scenario (random tiles of the box grid here), its seed both the start placements and the env, its fields land
    in the env configuration."""
    from dominic_newton.env import LocalNavEnvCfg

    run = LocalNavEnvCfg(num_envs=64, terrain="flat", seed=5)
    evaluator = ev.SkillEvaluator(run, num_skills=2, num_seeds=2, terrain="boxes", seed=9, min_base_height=0.05)
    cfg = evaluator.cfg
    assert (cfg.terrain, cfg.terrain_rows, cfg.num_envs, cfg.seed, cfg.min_base_height) == ("boxes", 4, 4, 9, 0.05)
    heights = dict(spawn_height=cfg.robot.spawn_height, target_height=cfg.target_height)
    tiles = ev.random_tile_scenario(evaluator.env.terrain, num_skills=2, num_seeds=2, seed=9, **heights)
    np.testing.assert_array_equal(evaluator.scenario.start_pos_w, tiles.start_pos_w)
    np.testing.assert_array_equal(evaluator.scenario.target_pos_w, tiles.target_pos_w)
    hold = lambda obs, skills: torch.zeros(obs.shape[0], evaluator.env.num_actions)  # the default joint pose
    e = evaluator.evaluate(hold, num_steps=5, record_bodies=False)
    assert e.rollouts.xy.shape == (2, 2, 5, 2) and e.rollouts.body_q is None
    assert e.sides is None and e.terrain is evaluator.env.terrain  # no single box on random tiles
    assert e.body_names == list(evaluator.env.body_names)
    assert set(e.scalars(gamma_sf=0.9)) == {"success_rate", "final_distance", "diversity_mc_psi"}
    with pytest.raises(ValueError, match="terrain"):
        ev.SkillEvaluator(run, num_skills=1, num_seeds=1, terrain="flat")


def test_training_logger_writes_curves_and_skill_rollouts(tmp_path, eval_env):
    from rerun.chunk import RrdReader

    # The evaluator builds its own evaluation env from the runner's; here the runner's env is the eval env itself.
    algo = _algo(eval_env)
    runner = SimpleNamespace(env=eval_env, alg=algo)
    evaluate = ev.RunnerEvaluator(num_seeds=NUM_SEEDS, num_steps=10)
    logger = make_training_logger(tmp_path, "save", every_k=2, evaluate=evaluate)
    for it in range(3):
        metrics = {"fps": 100.0 + it, "sigma_mu": torch.tensor([1.0, 1.0, 1.0]), "reward_terms": {"torque": 0.5}}
        logger(runner, it, metrics)
    logger.close()
    logger.close()  # idempotent
    path = tmp_path / "skills.rrd"
    res = subprocess.run([Path(sys.executable).with_name("rerun"), "rrd", "verify", path], capture_output=True)
    assert res.returncode == 0, res.stderr
    entities = {}
    for chunk in RrdReader(path).stream().to_chunks():
        rb = chunk.to_record_batch()
        entities.setdefault(chunk.entity_path, []).append(rb)
    assert "/training/fps" in entities and "/training/sigma_mu/task" in entities
    assert "/training/reward_terms/torque" in entities  # the per-term means of metrics.jsonl, a panel of their own
    for z in range(NUM_SKILLS):
        # Evaluations at iterations 0 and 2: two versions of each skill's path on the iteration timeline.
        paths = entities[f"/topdown/skills/skill_{z}/path"]
        iterations = sorted(i for rb in paths for i in rb.column("iteration").to_pylist())
        assert iterations == [0, 2]
        # ... also at time 0, so that the rollout's own timeline shows the latest paths beside the moving robots.
        assert all(t == 0 for rb in paths for t in rb.column("time").cast("int64").to_pylist())
        assert f"/world/robots/skill_{z}/base_link" in entities
    fps = [v for rb in entities["/training/fps"] for v in rb.column("Scalars:scalars").to_pylist()]
    assert fps == [[100.0], [101.0], [102.0]]
    assert "/training/eval/success_rate" in entities and "/world/terrain" in entities


@pytest.fixture(scope="module")
def smoke_run_with_env_flags(tmp_path_factory):
    """A smoke run trained with two env fields off their defaults (the issue's command line)."""
    train = ROOT / "examples" / "train_solo.py"
    if not train.exists():
        pytest.fail("examples/train_solo.py is missing: play_skills needs a smoke checkpoint from it")
    run_dir = tmp_path_factory.mktemp("play") / "run"
    args = ["--preset", "smoke", "--run-dir", str(run_dir), "--env.sigma-torque", "200", "--env.push-interval-s", "0"]
    res = subprocess.run([sys.executable, str(train), *args], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return run_dir


@pytest.mark.slow
def test_play_skills_on_a_smoke_checkpoint(smoke_run_with_env_flags, capsys):
    run_dir = smoke_run_with_env_flags
    # the flags are in the saved configuration, and play_skills evaluates with them (next test)
    from dominic_newton.checkpoint import Checkpoint

    saved = yaml.safe_load((run_dir / "config.yaml").read_text())["env"]
    assert (saved["sigma_torque"], saved["push_interval_s"]) == (200.0, 0.0)
    for name in ("latest.pt", "compact.pt", "expert.pt"):
        cfg = Checkpoint.open(run_dir / "checkpoints" / name).cfg.env
        assert (cfg.sigma_torque, cfg.push_interval_s) == (200.0, 0.0), name
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}  # piped, as in a CI log: no terminal width
    res = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "play_skills.py"), str(run_dir), "--seeds", "2", "--steps", "30"],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    out = res.stdout.splitlines()
    header = next(line for line in out if line.startswith("skill "))
    assert header.split() == ["skill", "success", "dist", "task", "regularizer", "style", *BOX_SIDES, "psi", "nn"]
    table = out[out.index(header) : out.index(header) + 2 + 2 + 1]  # header, 2 skills, the rule, "all"
    assert [line.split()[0] for line in table] == ["skill", "0", "1", "-" * len(header), "all"]
    assert max(len(line) for line in table) <= 80
    assert max(len(line) for line in out) <= 80, max(out, key=len)  # the legend and the notes too, none wrapped
    assert "2 skills at iteration 5 (diversity)" in res.stdout and "mean final distance [m];" in res.stdout
    assert "Could not find or load the NVIDIA CUDA driver" not in res.stderr
    assert any(line.startswith("episodes: ") and " of 4 reached the target" in line for line in out)
    eval_dir = run_dir / "eval" / "eval_box_seeds2_steps30"  # the scene and the settings that differ, by name
    for name in ("eval.rrd", "eval.png", "eval.json"):
        assert (eval_dir / name).stat().st_size > 0
    report = json.loads((eval_dir / "eval.json").read_text())
    for skill in report["skills"]:  # every episode's ending, two per skill
        assert [e["outcome"] in ("reached", "fell", "short") for e in skill["episodes"]] == [True, True]
        assert sum(e["outcome"] == "fell" for e in skill["episodes"]) == skill["terminated"]
    # the expert's evaluation in this process (one subprocess above is the command's check)
    play = example("play_skills")
    expert_args = [str(run_dir / "checkpoints" / "expert.pt"), "--seeds", "1", "--steps", "2", "--no-robot"]
    capsys.readouterr()
    play.main(tyro.cli(play.PlayArgs, args=[*expert_args, "--out-dir", str(run_dir / "eval_expert")]))
    title = " ".join(capsys.readouterr().out.split("\n\n")[0].split())  # an expert checkpoint is named the expert
    assert title.startswith(f"{run_dir / 'checkpoints' / 'expert.pt'}: the expert (iteration 2) under each"), title
    # bad input: exit 2 with one line naming the flag (the command once; the other flags' checks in this process)
    bad = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "play_skills.py"), str(run_dir), "--terrain-collision", "spheres"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "--terrain-collision" in bad.stderr, bad.stderr
    for flag, value in (("--min-base-height", "2"), ("--box-height", "0")):
        with pytest.raises(ValueError) as err:
            play.main(tyro.cli(play.PlayArgs, args=[str(run_dir), flag, value]))
        assert "\n" not in str(err.value) and flag in str(err.value), err.value
    verify = subprocess.run(
        [Path(sys.executable).with_name("rerun"), "rrd", "verify", eval_dir / "eval.rrd"], capture_output=True
    )
    assert verify.returncode == 0, verify.stderr


@pytest.mark.slow
def test_an_old_run_is_evaluated_in_its_own_env_after_a_default_changes(
    smoke_run_with_env_flags, tmp_path, monkeypatch
):
    """play_skills builds the env from the checkpoint's saved config: the run's sigma_torque (200) whatever the
    default says, and a default changed since does not move its numbers. A checkpoint whose config says otherwise
    does (the config is really what the evaluation reads)."""
    from dominic_newton.checkpoint import Checkpoint
    from dominic_newton.env_cfg import LocalNavEnvCfg

    play = example("play_skills")
    ckpt_path = smoke_run_with_env_flags / "checkpoints" / "latest.pt"

    def evaluate(path, name):
        args = play.PlayArgs(checkpoint=str(path), seeds=1, steps=40, robot=False, out_dir=str(tmp_path / name))
        report = play.main(args)
        return np.array([s["value"] for s in report["skills"]]), [s["final_distance"] for s in report["skills"]]

    values, dist = evaluate(ckpt_path, "before")
    monkeypatch.setitem(LocalNavEnvCfg.__init__.__kwdefaults__, "sigma_torque", 1.0)
    monkeypatch.setitem(LocalNavEnvCfg.__init__.__kwdefaults__, "reach_radius", 2.0)
    assert LocalNavEnvCfg().sigma_torque == 1.0  # the default did change
    again, dist_again = evaluate(ckpt_path, "after")
    np.testing.assert_array_equal(again, values)
    assert dist_again == dist

    ckpt = Checkpoint.open(ckpt_path).state
    ckpt["cfg"]["env"]["sigma_torque"] = 300.0
    torch.save(ckpt, tmp_path / "sigma300.pt")
    other, dist_other = evaluate(tmp_path / "sigma300.pt", "sigma300")
    assert dist_other == dist  # same physics
    assert (other[:, 1] > values[:, 1]).all()  # a wider sigma: a larger regulariser value (its torque term)
    np.testing.assert_array_equal(other[:, [0, 2]], values[:, [0, 2]])


def test_a_checkpoint_of_the_old_layout_is_refused_in_one_line(smoke_run_with_env_flags, tmp_path, legacy_layout):
    """A checkpoint written before the env joined the config tree (top-level num_envs / terrain / seed,
    dominic.features, no env entry) is not evaluated in today's defaults: one line saying which commit reads it."""
    ckpt = torch.load(smoke_run_with_env_flags / "checkpoints" / "compact.pt", weights_only=True)
    ckpt["cfg"] = legacy_layout(ckpt["cfg"])
    torch.save(ckpt, tmp_path / "old.pt")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "play_skills.py"), str(tmp_path / "old.pt"), "--seeds", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr[-3000:]
    assert "old.pt" in proc.stderr and "checkpoint version 2" in proc.stderr


def test_more_seeds_add_episodes_and_keep_the_ones_before():
    """Episode e of skill z is the same whatever the number of seeds: the pretrained skills evaluated with 3 seeds
    start their first 2 episodes per skill as an evaluation with 2 seeds does (start, target, the observation with
    its noise, exactly) and follow the same paths, on the evaluation box and on random box tiles, with the run's
    noise and domain randomisation (real simulation, 30 policy steps). The paths agree to the simulator's rounding,
    not bit for bit: MuJoCo Warp's batched solve rounds a world's contacts differently with the number of worlds."""
    pretrained = ROOT / "pretrained" / "paper"
    ckpt, algo = load_learner(pretrained, device="cpu")
    cfg = ckpt.cfg
    for terrain in ("eval_box", "boxes"):
        runs = {}
        for seeds in (2, 3):
            evaluator = ev.SkillEvaluator(cfg.env, num_skills=cfg.dominic.num_skills, num_seeds=seeds, terrain=terrain)
            runs[seeds] = evaluator.evaluate(algo.act_inference, num_steps=30, record_bodies=False).rollouts
        small, big = runs[2], runs[3]
        for name in ("start_xy", "target_xy", "initial_obs"):
            np.testing.assert_array_equal(getattr(big, name)[:, :2], getattr(small, name), err_msg=f"{terrain} {name}")
        np.testing.assert_allclose(big.xy[:, :2], small.xy, atol=1e-4, err_msg=terrain)  # 0.1 mm in 0.6 s
        np.testing.assert_allclose(big.yaw[:, :2], small.yaw, atol=1e-3, err_msg=terrain)
        assert not np.array_equal(big.initial_obs[:, 2], big.initial_obs[:, 1])  # the third seed: an episode of its own
        assert np.abs(big.xy[:, :, -1] - big.xy[:, :, 0]).max() > 0.1  # and the robots walked
