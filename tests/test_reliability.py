"""Reliability of training runs on the real environment (CPU): bad command lines, physics blow-ups, a kill during a
checkpoint save, truncated and mismatched checkpoints, determinism, and memory over many iterations."""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dominic_newton.checkpoint import Checkpoint
from dominic_newton.metrics import constraint_summary
from dominic_newton.presets import smoke_cfg
from dominic_newton.runner import Runner, make_env

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "train_solo.py"
TIMINGS = {"env_steps_per_s", "collection_s", "learn_s", "elapsed_s"}


def train(*args, timeout=300):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env
    )


def records(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def without_timings(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k not in TIMINGS}


def assert_one_line_error(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def shared_env():
    """The smoke preset's environment (4 worlds, flat), built once, and its state as built: each run restores it, so
    every run here starts where a freshly built environment would."""
    env = make_env(smoke_cfg(), "cpu")
    return env, env.state_dict()


def run_in_process(shared_env, cfg, run_dir: Path, on_iteration=None) -> tuple[Runner, list[dict]]:
    env, initial = shared_env
    env.load_state_dict(initial)
    cfg.run_dir = str(run_dir)
    runner = Runner(cfg, env=env, display=False, on_iteration=on_iteration)
    runner.learn()
    return runner, records(run_dir)


@pytest.fixture(scope="module")
def reference(shared_env, tmp_path_factory):
    """An uninterrupted smoke run (in this process): the records every other smoke run here must repeat."""
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    _, recs = run_in_process(shared_env, smoke_cfg(), run_dir)
    return run_dir, recs


# -- 1. command-line validation ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args,flag,value",
    [
        (["--dominic.intrinsic", "foo"], "--dominic.intrinsic", "foo"),  # tyro's choice check, as one line
        (["--env.num-envs", "abc"], "--env.num-envs", "abc"),  # tyro's parse error, as one line
        (["--env.num-env", "4"], "--env.num-env", "perhaps you meant --env.num-envs"),  # tyro's unknown flag
        (["--ppo.gamma", "1.0"], "--ppo.gamma", "1.0"),
        (["--ppo.num-minibatches", "33"], "--ppo.num-minibatches", "33"),  # > 4 envs x 8 steps
        (["--network.hidden", "32", "0"], "--network.hidden", "[32, 0]"),
        (["--run-dir", "pyproject.toml"], "--run-dir", "pyproject.toml"),  # a file in the way
        (["--expert", "no_such_expert.pt"], "--expert", "no_such_expert.pt"),
        (["--seed", "-1"], "--seed", "-1"),
    ],
)
def test_invalid_flags_exit_2_with_one_line(run_main, args, flag, value):
    t0 = time.perf_counter()
    proc = run_main("train_solo", "--preset", "smoke", *args)
    assert_one_line_error(proc, flag, value)
    assert time.perf_counter() - t0 < 60  # refused before the environment is built


# -- 2. physics blow-ups ----------------------------------------------------------------------------------------------


def test_nan_in_joint_velocities_resets_counts_and_never_reaches_the_networks(shared_env, reference, tmp_path):
    """NaN written into some worlds' joint velocities mid-rollout: those worlds are reset by the env, counted in
    metrics.jsonl (nonfinite_resets, per iteration), training runs to its end, and every parameter, the observation
    normaliser, the stored rollout and every logged loss stay finite."""
    import warp as wp

    env, _ = shared_env
    cfg = smoke_cfg()
    steps = cfg.schedule.num_steps_per_env
    inject = {3: [1], steps + 5: [0, 3], 3 * steps + 2: [2]}  # global step -> worlds (iterations 0, 1, 3)
    real_step = env.step
    count = [0]

    def step(actions):
        worlds = inject.get(count[0])
        if worlds is not None:
            qd = wp.to_torch(env.sim.state_0.joint_qd).view(env.num_envs, -1)
            qd[worlds, 6:] = float("nan")  # the 12 joint velocities of those worlds
        count[0] += 1
        return real_step(actions)

    env.step = step
    try:
        runner, recs = run_in_process(shared_env, cfg, tmp_path / "nan")
    finally:
        del env.step  # back to the class's method
    assert [r["iteration"] for r in recs] == list(range(cfg.schedule.total_iterations))
    assert [r["nonfinite_resets"] for r in recs] == [1, 2, 0, 1, 0]
    assert all(r["nonfinite_inputs"] == 0 for r in recs)  # the env caught every one itself
    assert all(r["nonfinite_resets"] == 0 for r in reference[1])
    alg = runner.alg
    for name, p in alg.nets.state_dict().items():
        assert torch.isfinite(p.float()).all(), name
    assert torch.isfinite(alg.normalizer.mean).all() and torch.isfinite(alg.normalizer.var).all()
    s = alg.storage
    for name in ("obs", "rewards", "features", "values", "returns", "advantages"):
        assert torch.isfinite(getattr(s, name)).all(), name
    for tensor in (alg.mu, alg.vbar, alg.psi, alg.v_star):
        assert torch.isfinite(tensor).all()
    for r in recs:
        assert all(v is not None and math.isfinite(v) for v in r["losses"].values()), r["losses"]
        assert all(v is not None for v in r["vbar"].values()) and all(math.isfinite(x) for x in sum(r["psi"], []))
    # a blow-up is not an ended episode: the final-distance statistics hold only real episode ends
    assert all(r["final_distance"] is None or r["final_distance"] > 0 for r in recs)


def test_nonfinite_values_the_env_misses_are_zeroed_counted_and_never_reach_the_networks(shared_env, tmp_path):
    """The runner's last line of defence: NaN / inf in what env.step returns (observation, rewards, features) is
    counted per iteration in nonfinite_inputs, zeroed, and the transition cut; the learner stays finite."""
    env, _ = shared_env
    cfg = smoke_cfg()
    steps = cfg.schedule.num_steps_per_env
    real_step = env.step
    count = [0]

    def step(actions):
        obs, rewards, dones, info = real_step(actions)
        k = count[0]
        count[0] += 1
        if k == 2:
            obs[1, 7] = float("nan")
        elif k == steps + 1:
            rewards[[0, 2], 1] = float("inf")
        elif k == 4 * steps - 1:
            info["features"][3] = -float("inf")
        return obs, rewards, dones, info

    env.step = step
    try:
        runner, recs = run_in_process(shared_env, cfg, tmp_path / "leak")
    finally:
        del env.step
    assert [r["nonfinite_inputs"] for r in recs] == [1, 2, 0, 1, 0]
    alg = runner.alg
    assert all(torch.isfinite(p.float()).all() for p in alg.nets.state_dict().values())
    assert torch.isfinite(alg.normalizer.mean).all() and torch.isfinite(alg.normalizer.var).all()
    assert torch.isfinite(alg.psi).all() and torch.isfinite(alg.vbar).all()
    assert all(math.isfinite(v) for r in recs for v in r["losses"].values())


def test_constraint_is_none_where_the_target_is_not_positive(reference, shared_env, tmp_path):
    """vbar / (alpha v*) has no meaning for alpha v* <= 0: None there (the old clamp_min(1e-8) printed -8.6e6)."""
    _, recs = reference
    for r in recs:
        if r["v_star"] is None:
            assert r["constraint"] is None and r["constraint_min"] is None
            continue
        for g, v in r["v_star"].items():
            if v <= 0:
                assert r["constraint"][g] is None and r["constraint_min"][g] is None
            else:  # mean over skills of vbar^{j,z} / (alpha^j v*_j) = (mean over skills of vbar^{j,z}) / (alpha^j v*_j)
                alpha = dict(zip(r["v_star"], smoke_cfg().dominic.alpha, strict=True))[g]
                assert r["constraint"][g] == pytest.approx(r["vbar"][g] / (alpha * v), rel=1e-4)
                assert r["constraint_min"][g] <= r["constraint"][g] + 1e-6
    # The smoke run's v* have all been positive since the action rate measures the joint targets: a zero and a
    # negative target directly.
    cfg = smoke_cfg()
    cfg.run_dir = str(tmp_path / "run")
    runner = Runner(cfg, env=shared_env[0], display=False)
    n = runner.alg.num_skills
    alpha, groups = cfg.dominic.alpha, runner.group_names
    summary = constraint_summary([1.0] * (3 * n), [0.0, -2.0, 4.0], alpha=alpha, group_names=groups)
    for ratios in summary:  # mean, worst over skills
        assert ratios["task"] is None and ratios["regularizer"] is None
        assert ratios["style"] == pytest.approx(1.0 / (cfg.dominic.alpha[2] * 4.0))


# -- 3. checkpoints ---------------------------------------------------------------------------------------------------

HANG_IN_SAVE = """
import io, runpy, sys, time
import torch
marker, hang_at, script = sys.argv[1], int(sys.argv[2]), sys.argv[3]
real_save = torch.save

def save(obj, f, *args, **kwargs):
    # The second write of the checkpoint of iteration `hang_at` (latest.pt): half the bytes, then wait to be killed.
    name = str(getattr(f, "name", f))
    if isinstance(obj, dict) and obj.get("iteration") == hang_at and name.endswith("latest.pt.tmp"):
        buf = io.BytesIO()
        real_save(obj, buf, *args, **kwargs)
        f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
        f.flush()
        open(marker, "w").close()
        time.sleep(600)
    return real_save(obj, f, *args, **kwargs)

torch.save = save
sys.argv = [script, *sys.argv[4:]]
runpy.run_path(script, run_name="__main__")
"""


def test_a_kill_during_a_save_leaves_the_previous_checkpoint_and_resume_repeats_the_run(reference, tmp_path):
    """SIGKILL while latest.pt is half written: latest.pt is still the previous complete checkpoint, the partial
    temporary file is not a checkpoint (a clear error) and is removed on resume, a partial last metrics line is
    dropped, and the resumed run (another process) repeats the uninterrupted run's records exactly."""
    run_dir = tmp_path / "killed"
    marker = tmp_path / "hanging"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-c", HANG_IN_SAVE, str(marker), "4", str(SCRIPT), "--preset", "smoke"]
    proc = subprocess.Popen(
        [*cmd, "--run-dir", str(run_dir)], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    try:
        deadline = time.monotonic() + 240
        while not marker.exists():
            assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
            assert time.monotonic() < deadline, "the run never reached the save of iteration 4"
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    ckpts = run_dir / "checkpoints"
    partial = ckpts / "latest.pt.tmp"
    assert partial.is_file() and partial.stat().st_size > 0
    assert Checkpoint.open(ckpts / "latest.pt").state["iteration"] == 3  # the previous complete checkpoint
    assert Checkpoint.open(ckpts / "model_000004.pt").state["iteration"] == 4  # written whole before latest.pt
    with pytest.raises(ValueError, match="latest.pt.tmp: not a readable checkpoint"):
        Checkpoint.open(partial)
    before = records(run_dir)
    assert [r["iteration"] for r in before] == [0, 1, 2, 3]
    with open(run_dir / "metrics.jsonl", "a") as f:
        f.write('{"iteration": 4, "pha')  # as if killed while appending a record

    proc = train("--resume", str(run_dir))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "latest.pt.tmp" in proc.stderr and "partial last record" in proc.stderr
    assert not list(ckpts.glob("*.tmp"))
    after = records(run_dir)  # every line parses: the partial one was dropped
    assert [r["iteration"] for r in after] == [0, 1, 2, 3, 4]  # iteration 3, past the checkpoint, written again
    ref = {r["iteration"]: without_timings(r) for r in reference[1]}
    for r in after:
        assert without_timings(r) == ref[r["iteration"]], r["iteration"]
    assert Checkpoint.open(ckpts / "latest.pt").state["iteration"] == 5


def complete_records(run_dir: Path) -> int:
    """The number of whole lines in metrics.jsonl (a record being appended is not one yet)."""
    path = run_dir / "metrics.jsonl"
    return path.read_bytes().count(b"\n") if path.is_file() else 0


def test_stop_signals_save_between_iterations_and_the_resumed_run_repeats_the_run(run_main, reference, tmp_path):
    """A preempted run: SIGTERM, sent once the first record is written, lets the iteration in flight end, saves the
    checkpoint of the iterations reached, prints one line and exits with 143; resumed (another process), SIGUSR1 does
    the same with 138; resumed once more (in this process), the run ends. Every iteration has one record, and they
    are the uninterrupted run's: the stops fall between iterations."""
    run_dir = tmp_path / "preempted"
    ckpts = run_dir / "checkpoints"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    long = ["--schedule.diversity-iterations", "100"]  # no end within the test: a signal that does nothing is seen
    commands = [["--preset", "smoke", "--run-dir", str(run_dir), *long], ["--resume", str(run_dir)]]
    reached = 0
    for signum, args in zip((signal.SIGTERM, signal.SIGUSR1), commands, strict=True):
        log = tmp_path / f"{signum.name}.stderr"
        with open(log, "w") as stderr:
            cmd = [sys.executable, str(SCRIPT), *args]
            proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=stderr)
            try:
                deadline = time.monotonic() + 240
                while complete_records(run_dir) <= reached:  # the first record of this command
                    assert proc.poll() is None, log.read_text()[-3000:]
                    assert time.monotonic() < deadline, "no record written"
                    time.sleep(0.05)
                proc.send_signal(signum)
                code = proc.wait(timeout=120)
            finally:
                if proc.poll() is None:
                    proc.kill()
        err = log.read_text()
        assert code == 128 + signum, (code, err[-3000:])
        recs = records(run_dir)
        assert [r["iteration"] for r in recs] == list(range(len(recs))) and len(recs) > reached
        reached = len(recs)
        ckpt = ckpts / f"model_{reached:06d}.pt"
        assert err.splitlines() == [f"stopped by {signum.name}: saved {ckpt} (iteration {reached})"], err
        assert (
            Checkpoint.open(ckpt).state["iteration"]
            == Checkpoint.open(ckpts / "latest.pt").state["iteration"]
            == reached
        )

    s = smoke_cfg().schedule
    diversity = reached + 1 - s.expert_iterations - s.warm_start_iterations  # one more iteration
    proc = run_main("train_solo", "--resume", str(run_dir), "--schedule.diversity-iterations", str(diversity))
    assert proc.returncode == 0, proc.stderr[-3000:]
    recs = records(run_dir)
    assert [r["iteration"] for r in recs] == list(range(reached + 1))
    ref = {r["iteration"]: without_timings(r) for r in reference[1]}  # the smoke run's first iterations
    for r in recs:
        if r["iteration"] in ref:
            assert without_timings(r) == ref[r["iteration"]], r["iteration"]


@pytest.fixture(scope="module")
def bad_checkpoints(reference, tmp_path_factory):
    run_dir, _ = reference
    out = tmp_path_factory.mktemp("bad_ckpts")
    data = (run_dir / "checkpoints" / "latest.pt").read_bytes()
    (out / "truncated.pt").write_bytes(data[: len(data) * 2 // 3])
    (out / "empty.pt").write_bytes(b"")
    (out / "notes.md").write_text("# a text file, not a checkpoint\n")
    return run_dir, out


@pytest.mark.parametrize(
    "args,needles",
    [
        (["--resume", "{bad}/truncated.pt"], ["--resume", "truncated.pt", "not a readable checkpoint"]),
        (["--resume", "{bad}/empty.pt"], ["--resume", "empty.pt", "not a readable checkpoint"]),
        # a file that is no checkpoint at all: our sentence, not torch's advice on weights_only
        (["--resume", "{bad}/notes.md"], ["--resume", "notes.md", "not a readable checkpoint", "torch.load raised"]),
        (["--preset", "smoke", "--expert", "{bad}/truncated.pt"], ["--expert", "truncated.pt", "not a readable"]),
        (["--resume", "{run}", "--dominic.num-skills", "3"], ["latest.pt", "--dominic.num-skills 2", "this run 3"]),
        (["--resume", "{run}", "--env.num-envs", "8"], ["latest.pt", "--env.num-envs 4", "this run 8"]),
        (
            # a checkpoint whose successor features trained (an expert at its end may start other features)
            ["--preset", "smoke", "--expert", "{run}/checkpoints/latest.pt", "--env.features", "velocity_joints"],
            ["--expert", "latest.pt", "--env.features 'velocity_direction'", "'velocity_joints'"],
        ),
        (
            ["--resume", "{run}", "--env.features", "velocity_joints"],
            ["--resume", "latest.pt", "--env.features 'velocity_direction'", "this run 'velocity_joints'"],
        ),
    ],
    ids=[
        "resume-truncated",
        "resume-empty",
        "resume-not-a-checkpoint",
        "expert-truncated",
        "resume-num-skills",
        "resume-num-envs",
        "expert-features-trained",
        "resume-features",
    ],
)
def test_truncated_or_mismatched_checkpoint_is_a_one_line_error(run_main, bad_checkpoints, args, needles):
    run_dir, bad = bad_checkpoints
    args = [a.format(bad=bad, run=run_dir) for a in args]
    t0 = time.perf_counter()
    res = run_main("train_solo", *args)
    assert_one_line_error(res, *needles)
    assert "weights_only" not in res.stderr
    assert time.perf_counter() - t0 < 60  # found before the environment is built


def test_checkpoint_of_another_observation_size_or_feature_dim_is_refused_by_the_runner(
    shared_env, reference, tmp_path
):
    """Sizes that only the built env knows: Runner.load / start_from compare the tensors and change nothing."""
    run_dir, _ = reference
    good = Checkpoint.open(run_dir / "checkpoints" / "latest.pt").state
    env, _ = shared_env
    cfg = smoke_cfg()
    cfg.run_dir = str(tmp_path / "target")
    runner = Runner(cfg, env=env, display=False)
    weights = {k: v.clone() for k, v in runner.alg.nets.state_dict().items()}

    def doctored(name, edit):
        ckpt = Checkpoint.open(run_dir / "checkpoints" / "latest.pt").state
        edit(ckpt)
        path = tmp_path / name
        torch.save(ckpt, path)
        return path

    norm = good["alg"]["normalizer"]
    obs = doctored("obs170.pt", lambda c: c["alg"]["normalizer"].update(mean=norm["mean"][:170], var=norm["var"][:170]))
    feat = doctored("feat15.pt", lambda c: c["alg"].update(psi=torch.zeros(2, 15)))
    envs = doctored("envs8.pt", lambda c: c["env"].update(num_envs=8))
    with pytest.raises(
        ValueError, match=r"obs170\.pt: checkpoint does not match this run: observation size 170, .* 171"
    ):
        runner.load(Checkpoint.open(obs))
    with pytest.raises(ValueError, match=r"obs170\.pt: .*observation size 170"):
        runner.start_from(Checkpoint.open(obs))
    with pytest.raises(ValueError, match=r"feat15\.pt: .*feature_dim 15, this run 3"):
        runner.load(Checkpoint.open(feat))
    with pytest.raises(ValueError, match=r"envs8\.pt: .*--env.num-envs 8, this run 4"):
        runner.load(Checkpoint.open(envs))
    runner.start_from(Checkpoint.open(envs))  # an expert's networks do not depend on the number of worlds
    runner2 = Runner(cfg, env=env, display=False)
    with pytest.raises(ValueError):
        runner2.load(Checkpoint.open(obs))
    assert runner2.iteration == 0
    assert all(torch.equal(v, weights[k]) for k, v in runner2.alg.nets.state_dict().items())  # nothing changed


# -- 4. determinism ---------------------------------------------------------------------------------------------------


def test_same_seed_same_metrics_on_the_cpu(shared_env, reference, tmp_path):
    """A second smoke run with the same seed repeats every metric but the timings, bit for bit; the kill-and-resume
    test above checks the same across processes."""
    _, again = run_in_process(shared_env, smoke_cfg(), tmp_path / "again")
    assert len(again) == len(reference[1])
    for a, b in zip(again, reference[1], strict=True):
        assert without_timings(a) == without_timings(b), a["iteration"]
    other = smoke_cfg()
    other.seed = 1
    _, different = run_in_process(shared_env, other, tmp_path / "seed1")
    assert without_timings(different[-1])["losses"] != without_timings(reference[1][-1])["losses"]


# -- 5. long runs -----------------------------------------------------------------------------------------------------


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_many_small_iterations_do_not_grow_host_memory_or_object_counts(shared_env, tmp_path):
    """60 iterations of 4 worlds x 4 steps through all three phases: after warm-up, the resident set size has no
    upward trend, and the numbers of Python objects and of torch tensors are the same at every sample."""
    cfg = smoke_cfg()
    s = cfg.schedule
    s.num_steps_per_env, s.expert_iterations, s.warm_start_iterations, s.diversity_iterations = 4, 10, 5, 45
    s.save_interval = 10
    cfg.network.hidden = (8,)
    cfg.ppo.num_epochs, cfg.ppo.num_minibatches = 1, 1
    rss, objects, tensors = {}, {}, {}

    def hook(runner, iteration, metrics):
        if iteration >= 20 and iteration % 5 == 0:
            gc.collect()
            everything = gc.get_objects()
            objects[iteration] = len(everything)
            tensors[iteration] = sum(issubclass(type(o), torch.Tensor) for o in everything)
            del everything
        rss[iteration] = _rss_bytes()

    run_in_process(shared_env, cfg, tmp_path / "long", on_iteration=hook)
    its = np.array(sorted(k for k in rss if k >= 20))
    values = np.array([rss[k] for k in its], dtype=np.float64)
    slope = np.polyfit(its, values, 1)[0]  # bytes per iteration
    growth = values[-10:].mean() - values[:10].mean()
    print(f"rss {values[0] / 2**20:.1f} MiB, slope {slope / 1024:.1f} KiB/iteration, growth {growth / 2**20:.2f} MiB")
    print(f"objects {objects}\ntensors {tensors}")
    assert slope < 16 * 1024, slope  # a leak of one rollout (4 x 4 x 171 floats = 11 KiB) per iteration fails
    assert growth < 1.5 * 2**20, growth
    assert len(set(tensors.values())) == 1, tensors
    assert max(objects.values()) - min(objects.values()) <= 50, objects
