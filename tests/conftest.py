"""Shared, session-scoped environments: Warp compiles the simulation path once (about 90 s on 2 cores the first
time, then from ~/.cache/warp), and every env test reuses these few small worlds instead of building its own."""

import pytest


@pytest.fixture(scope="session")
def flat_env():
    """8 worlds on flat ground, no observation noise, no pushes, every episode starting at t = 0."""
    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg  # lazily: torch-only tests need no Warp

    cfg = LocalNavEnvCfg(
        num_envs=8,
        terrain="flat",
        observation_noise=False,
        push_interval_s=0.0,
        random_episode_start=False,
        seed=1,
    )
    return LocalNavEnv(cfg, device="cpu")


@pytest.fixture(scope="session")
def boxes_env():
    """8 worlds on a 2 x 2 grid of box tiles with the full task: noise, pushes, domain randomisation."""
    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg

    cfg = LocalNavEnvCfg(num_envs=8, terrain="boxes", terrain_rows=2, terrain_cols=2, seed=2)
    return LocalNavEnv(cfg, device="cpu")


@pytest.fixture
def run_main(capsys):
    """``run_main("train_solo", *args)``: ``main(args)`` of examples/train_solo.py (or another example with a
    ``main(argv) -> int``) in this process, as a finished command: a ``subprocess.CompletedProcess`` of its exit
    status, stdout and stderr. For the error cases: they pay no Python and Warp start-up."""
    import subprocess

    from example_scripts import example

    def run(name: str, *args: str) -> subprocess.CompletedProcess:
        module = example(name)
        capsys.readouterr()  # what came before is not this command's
        try:
            code = module.main(list(args))
        except SystemExit as e:  # argparse's own errors
            code = e.code
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess([name, *args], code, out, err)

    return run


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """A run directory trained by ``examples/train_solo.py --preset smoke`` (about 20 s on 2 cores): 2 skills."""
    import subprocess
    import sys
    from pathlib import Path

    run_dir = tmp_path_factory.mktemp("smoke") / "run"
    train = Path(__file__).resolve().parents[1] / "examples" / "train_solo.py"
    res = subprocess.run(
        [sys.executable, str(train), "--preset", "smoke", "--run-dir", str(run_dir)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return run_dir


def step_before_and_after_retuning(env):
    """One policy step from the same state with ``env.cfg`` and, after ``env.set_cfg``, with sigma_torque doubled
    and obs_clip 0.5; the env's config is restored afterwards. Three steps come first, so that on a GPU the step is
    already a recorded CUDA graph when the config changes. Returns ``(before, after)``, each ``(obs, info)``."""
    import dataclasses

    import torch

    env.reset()
    gen = torch.Generator().manual_seed(5)
    actions = [torch.randn(env.num_envs, 12, generator=gen).to(env.device) for _ in range(4)]
    for a in actions[:3]:
        env.step(a)
    saved, cfg0 = env.state_dict(), env.cfg
    try:
        obs0, _, _, info0 = env.step(actions[3])
        env.load_state_dict(saved)
        env.set_cfg(dataclasses.replace(cfg0, sigma_torque=2 * cfg0.sigma_torque, obs_clip=0.5))
        obs1, _, _, info1 = env.step(actions[3])
    finally:
        env.set_cfg(cfg0)
    return (obs0, info0), (obs1, info1)


@pytest.fixture(scope="session")
def retuned_step():
    return step_before_and_after_retuning


@pytest.fixture(scope="session")
def legacy_layout():
    """``legacy_layout(cfg_dict)``: a config dict of today's tree as ``cfg_to_dict(TrainCfg)`` wrote it before
    ``TrainCfg.env`` (checkpoint version 2): top-level num_envs / terrain / seed, dominic.features."""

    def convert(cfg: dict) -> dict:
        old = {k: v for k, v in cfg.items() if k != "env"}
        old["num_envs"], old["terrain"], old["seed"] = cfg["env"]["num_envs"], cfg["env"]["terrain"], cfg["seed"]
        old["dominic"] = {**cfg["dominic"], "features": cfg["env"]["features"]}
        return old

    return convert
