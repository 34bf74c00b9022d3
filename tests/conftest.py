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
