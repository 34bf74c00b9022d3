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
