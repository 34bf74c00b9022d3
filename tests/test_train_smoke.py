"""The user-visible command: ``python examples/train_solo.py --preset smoke`` on the real environment (CPU)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from dominic_newton.checkpoint import Checkpoint
from dominic_newton.metrics import ProgressDisplay
from dominic_newton.presets import smoke_cfg
from dominic_newton.runner import Runner

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "train_solo.py"


def train(*args, timeout=600):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env
    )


def records(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def smoke_training(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("smoke") / "run"
    proc = train("--preset", "smoke", "--run-dir", str(run_dir))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return run_dir, proc


def test_smoke_runs_all_three_phases_and_writes_the_run_dir(smoke_training):
    run_dir, proc = smoke_training
    cfg = smoke_cfg()
    recs = records(run_dir)
    s = cfg.schedule
    expected = ["expert"] * s.expert_iterations + ["warm_start"] * s.warm_start_iterations
    expected += ["diversity"] * s.diversity_iterations
    assert [r["phase"] for r in recs] == expected
    assert [r["iteration"] for r in recs] == list(range(len(expected)))
    for r in recs:
        assert r["env_steps_per_s"] > 0
        assert set(r["sigma_mu"]) == {"task", "regularizer", "style"}
        assert all(v == v for v in r["losses"].values())  # finite, not NaN
    assert recs[0]["constraint"] is None and recs[-1]["constraint"] is not None
    assert all(v == 1.0 for v in recs[s.expert_iterations]["sigma_mu"].values())  # warm start: forced to 1
    assert recs[-1]["diversity"] is not None and recs[-1]["v_star"] is not None
    assert (run_dir / "config.yaml").is_file()
    assert "diversity" in proc.stdout  # the progress display
    assert "Could not find or load the NVIDIA CUDA driver" not in proc.stderr  # Warp's line on GPU-less machines


def test_the_log_says_how_the_skills_are_doing_and_what_to_run_next(smoke_training):
    """Redirected to a file, the output has one line per iteration (phase, iteration of the total, time left,
    success, final distance, the groups by name), one at each phase end (the expert's with v*), and a closing
    summary: the constraints met per group, the run directory and the commands that show, plot and export it."""
    import re

    from dominic_newton.algo.dominic import constraint_ratio

    run_dir, proc = smoke_training
    cfg, lines = smoke_cfg(), proc.stdout.splitlines()
    total = cfg.schedule.total_iterations
    recs = records(run_dir)
    progress = [
        line for line in lines if re.match(r"(expert|warm_start|diversity) +it \d+/\d+ eta (\d+:\d\d:\d\d|-) ", line)
    ]
    assert [line.split()[0] for line in progress] == [r["phase"] for r in recs]
    assert [line.split()[4] == "-" for line in progress] == [True] + [False] * (total - 1)  # no pace before the 2nd
    assert [line.split()[2] for line in progress] == [f"{k}/{total}" for k in range(1, total + 1)]
    for line, r in zip(progress, recs, strict=True):
        assert " | success " in line and " dist " in line and f"({r['episodes']} episodes)" in line
        groups = (
            "v/(a v*) task "
            if r["constraint"] is not None
            else "return task "
            if r["episodes"]
            else "reward/step task "
        )
        assert groups in line and " regularizer " in line and " style " in line, line
    v_star = Checkpoint.open(run_dir / "checkpoints" / "expert.pt").state["alg"]["v_star"].tolist()
    ends = [line for line in lines if " ends at iteration " in line]
    assert ends[0].startswith(f"expert ends at iteration {cfg.schedule.expert_iterations} (")
    assert ends[0].endswith("v* " + " ".join(f"{g} {v:.3f}" for g, v in zip(recs[-1]["v_star"], v_star, strict=True)))
    assert ends[1].startswith(f"warm_start ends at iteration {cfg.schedule.expert_iterations + 1} |")
    summary = lines[lines.index(next(line for line in lines if line.startswith("train_solo.py: done"))) :]
    assert summary[0] == f"train_solo.py: done, {total} iterations, run dir {run_dir}"
    assert f"diversity of psi {sum(r['diversity'] for r in recs[-2:]) / 2:.2f}" in summary[2]
    last = Checkpoint.open(run_dir / "checkpoints" / "latest.pt").state["alg"]
    ratio = constraint_ratio(last["vbar"], last["v_star"], cfg.dominic.alpha)  # [m, n]
    met = ", ".join(f"{g} {int((ratio[j] >= 1).sum())}" for j, g in enumerate(recs[-1]["v_star"]))
    assert summary[3] == f"  skills meeting vbar >= alpha v* at iteration {total}, of 2: {met}"
    for script in ("play_skills.py", "plot_run.py", "export_skills.py"):
        assert any(
            line.split()[-2:] == [f"examples/{script}", str(run_dir)] or f"examples/{script} {run_dir} " in line
            for line in summary
        ), script


def test_the_time_left_is_paced_by_the_iterations_after_the_first(smoke_training, capsys):
    """A process's first iteration also pays the kernel compiles and the warm-up (a minute on a fresh GPU host,
    against a quarter of a second for each after it): the time left comes from the iterations after the first."""
    run_dir, _ = smoke_training
    rec = records(run_dir)[0]
    display = ProgressDisplay(run=SimpleNamespace(total_iterations=1000))
    display.start(1000, 0)
    for it, elapsed in enumerate([60.0, 60.5, 61.0]):
        display.update(dict(rec, iteration=it, elapsed_s=elapsed))
    etas = [line.split()[4] for line in capsys.readouterr().out.splitlines() if " eta " in line]
    assert etas == ["-", "0:08:19", "0:08:18"]  # 998 and 997 iterations left at 0.5 s each


def test_config_yaml_holds_the_resolved_run_dir_device_and_preset(smoke_training):
    import yaml

    run_dir, _ = smoke_training
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert (saved["run_dir"], saved["device"], saved["preset"]) == (str(run_dir), "cpu", "smoke")
    assert Checkpoint.open(run_dir / "checkpoints" / "latest.pt").cfg.device == "cpu"


def test_checkpoint_loads_with_everything(smoke_training):
    run_dir, _ = smoke_training
    ckpt_dir = run_dir / "checkpoints"
    assert not list(ckpt_dir.glob("*.tmp"))
    total = smoke_cfg().schedule.total_iterations
    latest = Checkpoint.open(ckpt_dir / "latest.pt").state
    assert latest["iteration"] == total and latest["phase"] == "done"
    alg = latest["alg"]
    for key in ("nets", "normalizer", "optimizer", "sf_optimizer", "mu", "mu_update", "vbar", "psi", "v_star"):
        assert key in alg, key
    assert alg["v_star_set"] and alg["phase"] == "diversity"
    assert any(k.endswith("mask_0") for k in alg["nets"])
    assert set(latest["rng"]) >= {"torch", "numpy", "python"}
    expert = Checkpoint.open(ckpt_dir / "expert.pt").state
    assert expert["iteration"] == smoke_cfg().schedule.expert_iterations and expert["alg"]["v_star_set"]
    assert torch.equal(expert["alg"]["v_star"], latest["alg"]["v_star"])  # v* fixed after the expert


def test_resume_continues_from_the_checkpoint_iteration(smoke_training):
    run_dir, _ = smoke_training
    first = records(run_dir)
    ckpt = run_dir / "checkpoints" / "model_000003.pt"
    assert Checkpoint.open(ckpt).state["iteration"] == 3
    proc = train("--resume", str(ckpt))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    total = smoke_cfg().schedule.total_iterations
    # the records from iteration 3 on are written again in their place: still one record per iteration
    after = records(run_dir)
    assert [r["iteration"] for r in after] == list(range(total))
    assert after[:3] == first[:3]
    new = after[3:]
    assert all(r["phase"] == "diversity" for r in new)
    assert Checkpoint.open(run_dir / "checkpoints" / "latest.pt").state["iteration"] == total
    # Simulation, rollout, learner and RNG states all come back: the resumed iterations repeat the first run's.
    for r in new:
        for key in ("losses", "mean_reward", "vbar", "sigma_mu", "psi", "diversity", "episodes"):
            assert r[key] == first[r["iteration"]][key], (r["iteration"], key)


def test_start_from_saved_expert_skips_phase_one(smoke_training, tmp_path, run_main):
    run_dir, _ = smoke_training
    out = tmp_path / "from_expert"
    proc = train("--preset", "smoke", "--run-dir", str(out), "--expert", str(run_dir / "checkpoints" / "expert.pt"))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    recs = records(out)
    assert recs[0]["iteration"] == smoke_cfg().schedule.expert_iterations and recs[0]["phase"] == "warm_start"
    expert_v = Checkpoint.open(run_dir / "checkpoints" / "expert.pt").state["alg"]["v_star"]
    assert torch.allclose(Checkpoint.open(out / "checkpoints" / "latest.pt").state["alg"]["v_star"], expert_v)
    # a run started from an expert resumes like any other (its config names the expert it started from)
    total = smoke_cfg().schedule.total_iterations
    mid = min(out.glob("checkpoints/model_*.pt"))
    assert Checkpoint.open(mid).state["iteration"] < total
    proc = run_main("train_solo", "--resume", str(mid))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert [r["iteration"] for r in records(out)] == list(range(smoke_cfg().schedule.expert_iterations, total))


def test_a_new_run_into_a_finished_runs_dir_is_refused_and_leaves_it_as_it_was(run_main, smoke_training):
    run_dir, _ = smoke_training
    files = {p: p.read_bytes() for p in [run_dir / "metrics.jsonl", *sorted((run_dir / "checkpoints").iterdir())]}
    for extra in ([], ["--expert", str(run_dir / "checkpoints" / "expert.pt")]):
        proc = run_main("train_solo", "--preset", "smoke", "--run-dir", str(run_dir), *extra)
        assert proc.returncode == 2, proc.stdout[-2000:]
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "--run-dir" in lines[0] and f"--resume {run_dir}" in lines[0], proc.stderr
    assert {p: p.read_bytes() for p in files} == files


@pytest.mark.parametrize(
    "args,flag",
    [
        (["--dominic.alpha", "0.9", "0.0", "0.7"], "--dominic.alpha"),
        (["--dominic.alpha", "0.9", "1.5", "0.7"], "--dominic.alpha"),
        (["--dominic.l0", "0"], "--dominic.l0"),
        (["--dominic.num-skills", "1"], "--dominic.num-skills"),
        (["--env.num-envs", "0"], "--env.num-envs"),
        (["--env.sigma-torque", "-1"], "--env.sigma-torque"),
        (["--env.robot.kp", "0"], "--env.robot.kp"),
        (["--env.sim.contact-gap", "0.5"], "--env.sim.contact-gap"),
        (["--env.sim.terrain-collision", "boxes", "--env.sim.box-pair-columns", "1"], "--env.sim.box-pair-columns"),
        (["--env.decimation", "3"], "--env.decimation"),
        (["--device", "tpu"], "--device"),
        (["--schedule.keep-checkpoints", "-1"], "--schedule.keep-checkpoints"),
    ],
)
def test_invalid_values_exit_2_with_one_line_before_building(run_main, args, flag):
    t0 = time.perf_counter()
    proc = run_main("train_solo", "--preset", "smoke", *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "allowed" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert time.perf_counter() - t0 < 60  # nothing was built


def test_ctrl_c_saves_a_checkpoint(tmp_path):
    cfg = smoke_cfg()
    cfg.run_dir = str(tmp_path / "interrupted")
    seen = []

    def hook(runner, iteration, metrics):
        seen.append((iteration, metrics["phase"]))
        if iteration == 1:
            raise KeyboardInterrupt

    runner = Runner(cfg, on_iteration=hook, display=False)
    with pytest.raises(KeyboardInterrupt):
        runner.learn()
    assert seen == [(0, "expert"), (1, "expert")]
    assert Checkpoint.open(Path(cfg.run_dir) / "checkpoints" / "latest.pt").state["iteration"] == 2


def test_paper_preset_is_spec_and_configs_round_trip():
    from dominic_newton.presets import PRESETS, paper_cfg
    from dominic_newton.train_cfg import cfg_from_dict, cfg_to_dict

    c = paper_cfg()
    s, p, d = c.schedule, c.ppo, c.dominic
    assert (c.env.num_envs, c.env.terrain, s.num_steps_per_env, s.warm_start_iterations) == (4096, "dominic", 48, 800)
    assert s.warm_start_iterations + s.diversity_iterations == 2000
    assert (p.num_epochs, p.num_minibatches, p.clip_coef, p.entropy_coef, p.learning_rate) == (5, 4, 0.2, 0.03, 1e-3)
    assert (p.gamma, p.gae_lambda, p.max_grad_norm, p.use_clipped_value_loss) == (0.99, 0.95, 1.0, True)
    assert (d.num_skills, d.alpha, d.intrinsic, d.mask_keep_prob) == (8, (0.9, 0.8, 0.7), "repulsive", 0.9)
    assert (d.lagrange_update, s.expert_stop) == ("adam", "plateau")
    assert (d.lagrange_lr, d.mu_clamp, d.mu_init, d.value_avg_decay, d.gamma_sf, d.sf_lr) == (
        5e-3,
        3.0,
        0,
        0.99,
        0.95,
        1e-3,
    )
    assert c.network.hidden == (256, 128) and c.network.init_log_std == 0.0
    for make in PRESETS.values():
        cfg = make()
        cfg.validate()
        assert cfg_from_dict(cfg_to_dict(cfg)) == cfg
    saved = cfg_to_dict(c)
    with pytest.raises(ValueError, match="unknown field env.sigma_torq "):
        cfg_from_dict({**saved, "env": {**saved["env"], "sigma_torq": 1.0}})
    assert c.env.action_rate_of == "joint_targets"  # the action rate is of the joint targets


def test_configs_of_an_older_layout_are_refused_in_one_line_naming_the_commit_that_reads_them():
    """A config without one of LAYOUT_FIELDS (saved before the field existed or moved, as docs/runs' of 2026-12-14
    and 2026-12-15) is refused in one line naming the fields and the commit; every config the repository ships of
    today's layout reads as it was saved."""
    import yaml

    from dominic_newton.presets import paper_cfg
    from dominic_newton.train_cfg import LAST_READER_NO_LAYOUT_FIELDS, LAYOUT_FIELDS, cfg_from_dict, cfg_to_dict

    for path in LAYOUT_FIELDS:
        saved = cfg_to_dict(paper_cfg())
        *parents, key = path.split(".")
        section = saved
        for name in parents:
            section = section[name]
        del section[key]
        with pytest.raises(ValueError) as err:
            cfg_from_dict(saved)
        line = str(err.value)
        assert "\n" not in line and f"without {path} " in line and LAST_READER_NO_LAYOUT_FIELDS in line, line
    root = Path(__file__).resolve().parents[1]
    shipped = sorted(root.glob("docs/runs/*/config.yaml")) + sorted(root.glob("pretrained/*/config.yaml"))
    old = [p for p in shipped if "sim" not in yaml.safe_load(p.read_text())["env"]]
    assert len(old) == 3  # the runs of 2026-12-14 and 2026-12-15
    for path in shipped:
        data = yaml.safe_load(path.read_text())
        if path in old:
            refusal = f"^config: of a layout without env.sim, .*{LAST_READER_NO_LAYOUT_FIELDS}$"
            with pytest.raises(ValueError, match=refusal):
                cfg_from_dict(data)
        else:  # every saved entry reads back as saved (fields added since take their defaults)
            assert _within(data, cfg_to_dict(cfg_from_dict(data))), path


def _within(saved, read) -> bool:
    """Whether every entry of the nested mapping ``saved`` is in ``read`` with the same value."""
    if isinstance(saved, dict):
        return isinstance(read, dict) and all(k in read and _within(v, read[k]) for k, v in saved.items())
    return saved == read


def test_compact_checkpoint_is_small_and_resumes_on_a_fresh_simulation(smoke_training, tmp_path):
    """compact.pt / expert.pt carry the learner without the simulation; --resume from one starts the env afresh and
    continues the schedule from the saved iteration with the saved v*, multipliers and normaliser."""
    import shutil

    run_dir, _ = smoke_training
    ckpts = run_dir / "checkpoints"
    total = smoke_cfg().schedule.total_iterations
    compact = Checkpoint.open(ckpts / "compact.pt").state
    full = Checkpoint.open(ckpts / "latest.pt").state
    assert compact["iteration"] == full["iteration"] == total
    assert "env" not in compact and "rollout" not in compact and "initial_states" not in compact["alg"]
    assert "env" in full and "initial_states" in full["alg"]
    assert compact["curriculum_rows"].shape == (smoke_cfg().env.num_envs,)
    for key in ("mu", "vbar", "psi", "v_star"):
        assert torch.equal(compact["alg"][key], full["alg"][key]), key
    assert (ckpts / "compact.pt").stat().st_size < (ckpts / "latest.pt").stat().st_size

    # the expert (compact) resumed in a copy of the run: warm start and diversity follow on a fresh simulation
    copy = tmp_path / "run"
    copy.mkdir()
    shutil.copytree(ckpts, copy / "checkpoints")
    shutil.copy(run_dir / "config.yaml", copy / "config.yaml")
    shutil.copy(run_dir / "metrics.jsonl", copy / "metrics.jsonl")  # every iteration's record, past the expert's too
    expert = Checkpoint.open(copy / "checkpoints" / "expert.pt").state
    assert "env" not in expert and expert["alg"]["v_star_set"]
    proc = train("--resume", str(copy / "checkpoints" / "expert.pt"))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    s = smoke_cfg().schedule
    recs = records(copy)
    # the records from the checkpoint's iteration on are written again, once: one record per iteration
    assert [r["iteration"] for r in recs] == list(range(total))
    assert recs[: s.expert_iterations] == records(run_dir)[: s.expert_iterations]
    recs = recs[s.expert_iterations :]
    assert recs[0]["phase"] == "warm_start"
    assert recs[0]["v_star"] == pytest.approx(
        dict(zip(("task", "regularizer", "style"), expert["alg"]["v_star"].tolist(), strict=True))
    )
    assert Checkpoint.open(copy / "checkpoints" / "latest.pt").state["iteration"] == total


def test_a_checkpoint_of_the_old_config_layout_is_refused_in_one_line(smoke_training, tmp_path, legacy_layout):
    """A checkpoint written before the env joined the config tree (checkpoint version 2) does not resume: one line
    naming the file, the layout and the commit that still reads it; nothing is written."""
    import shutil

    from dominic_newton.train_cfg import LAST_READER_NO_ENV

    run_dir, _ = smoke_training
    copy = tmp_path / "run"
    shutil.copytree(run_dir / "checkpoints", copy / "checkpoints")
    ckpt = Checkpoint.open(copy / "checkpoints" / "expert.pt").state
    ckpt["cfg"] = legacy_layout(ckpt["cfg"])
    assert "env" not in ckpt["cfg"] and "features" in ckpt["cfg"]["dominic"]
    torch.save(ckpt, copy / "checkpoints" / "expert.pt")
    proc = train("--resume", str(copy / "checkpoints" / "expert.pt"))
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr[-3000:]
    assert "expert.pt" in proc.stderr and "checkpoint version 2" in proc.stderr and LAST_READER_NO_ENV in proc.stderr
    assert not (copy / "config.yaml").exists() and not (copy / "metrics.jsonl").exists()


def test_compact_resume_restores_the_curriculum_rows(tmp_path):
    cfg = smoke_cfg()
    cfg.env, cfg.run_dir = dataclasses.replace(cfg.env, terrain="boxes"), str(tmp_path / "a")
    runner = Runner(cfg, display=False)
    rows = torch.arange(cfg.env.num_envs, dtype=torch.int32) % runner.env.terrain.rows
    runner.env.terrain_row.copy_(rows)
    runner.save_compact("compact.pt")
    again = Runner(dataclasses.replace(cfg, run_dir=str(tmp_path / "b")), display=False)
    assert not torch.equal(again.env.terrain_row.cpu(), rows)
    again.load(Checkpoint.open(Path(cfg.run_dir) / "checkpoints" / "compact.pt"))
    assert torch.equal(again.env.terrain_row.cpu(), rows)


class _RunsCodeOnLoad:
    """An object whose unpickling would create a file: a stand-in for a malicious checkpoint's payload."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_checkpoint_holding_a_pickled_object_is_refused_without_running_it(run_main, smoke_training, tmp_path):
    run_dir, _ = smoke_training
    ckpt = Checkpoint.open(run_dir / "checkpoints" / "compact.pt").state
    marker = tmp_path / "code_ran"
    ckpt["payload"] = _RunsCodeOnLoad(marker)
    planted = tmp_path / "planted.pt"
    torch.save(ckpt, planted)
    with pytest.raises(ValueError, match="planted.pt: not a readable checkpoint") as err:
        Checkpoint.open(planted)
    assert "\n" not in str(err.value)
    assert not marker.exists()
    proc = run_main("train_solo", "--resume", str(planted))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "--resume" in proc.stderr
    assert not marker.exists()


def test_plot_run_draws_every_training_figure_of_a_run(smoke_training, tmp_path):
    import matplotlib.image as mpimg

    run_dir, _ = smoke_training
    out = tmp_path / "plots"
    script = ROOT / "examples" / "plot_run.py"
    proc = subprocess.run(
        [sys.executable, str(script), str(run_dir), "--out", str(out), "--smooth", "2"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    names = {"success.png", "returns.png", "constraints.png", "sigma_mu.png", "diversity.png", "reward_terms.png"}
    assert {p.name for p in out.iterdir()} == names
    for name in names:
        img = mpimg.imread(out / name)
        assert img.shape[0] > 200 and img.std() > 0.01, name  # a drawn figure, not a blank canvas
    bad = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "metrics.jsonl" in bad.stderr


def test_plot_run_compares_runs_and_their_worst_constraint(smoke_training, tmp_path):
    import shutil

    import matplotlib.image as mpimg
    import numpy as np
    import yaml

    from dominic_newton.viz.curves import constraint_ratios

    run_dir, _ = smoke_training
    recs = records(run_dir)
    alpha = yaml.safe_load((run_dir / "config.yaml").read_text())["dominic"]["alpha"]
    ratios = constraint_ratios(recs, alpha)
    for t, r in enumerate(recs):  # vbar^{j,z} / (alpha^j v*_j), NaN before v* is set
        for j, g in enumerate(["task", "regularizer", "style"]):
            if r.get("vbar_per_skill") and r.get("v_star"):
                want = np.asarray(r["vbar_per_skill"][g]) / (alpha[j] * r["v_star"][g])
                np.testing.assert_allclose(ratios[t, j], want, rtol=1e-12)
            else:
                assert np.isnan(ratios[t, j]).all()
    assert np.isfinite(ratios[-1]).all()  # the diversity phase's records have them

    other = tmp_path / "b" / run_dir.name  # the same name in another folder: labelled by its path
    other.parent.mkdir()
    shutil.copytree(run_dir, other, ignore=shutil.ignore_patterns("checkpoints"))
    out = tmp_path / "compare"
    script = ROOT / "examples" / "plot_run.py"
    cmd = [sys.executable, str(script), str(run_dir), str(other), "--out", str(out), "--smooth", "2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert f"2 runs ({run_dir}, {other})" in proc.stdout
    names = {"compare_navigation.png", "compare_returns.png", "compare_policy.png", "compare_constraints.png"}
    assert {p.name for p in out.iterdir()} == names
    for name in names:
        img = mpimg.imread(out / name)
        assert img.shape[0] > 200 and img.std() > 0.01, name
    bad = subprocess.run(
        [sys.executable, str(script), str(run_dir), str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "metrics.jsonl" in bad.stderr
