"""The env step on a GPU: recorded in one CUDA graph, no host synchronisation (skipped without CUDA)."""

import pytest
import torch
import warp as wp

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@pytest.fixture(scope="module")
def cuda_env():
    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg

    return LocalNavEnv(LocalNavEnvCfg(num_envs=256, terrain="boxes", terrain_rows=4, terrain_cols=4), device="cuda:0")


def test_env_step_is_one_graph_without_host_syncs(cuda_env):
    env = cuda_env
    env.reset()
    a = torch.zeros(env.num_envs, 12, device="cuda:0")
    for _ in range(3):  # eager warm-up, then the capture
        env.step(a)
    assert env._graph is not None
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(20):
            obs, rew, dones, info = env.step(torch.randn(env.num_envs, 12, device="cuda:0"))
    finally:
        torch.cuda.set_sync_debug_mode(0)
    assert obs.device.type == "cuda" and torch.isfinite(obs).all() and torch.isfinite(rew).all()


def test_set_cfg_reaches_the_recorded_graph(cuda_env, retuned_step):
    """The step is a recorded graph when the config changes: the new sigma and clip are what the replay reads."""
    (obs0, info0), (obs1, info1) = retuned_step(cuda_env)
    assert cuda_env._graph is not None
    torque0, torque1 = info0["reward_terms"]["torque"], info1["reward_terms"]["torque"]
    torch.testing.assert_close(torque1, torque0**0.25, rtol=1e-5, atol=1e-6)
    assert obs0[:, :-1].abs().max() > 0.5 and obs1[:, :-1].abs().max() <= 0.5  # the last entry is the clock


@pytest.mark.skipif(not wp.is_cpu_available(), reason="Warp's CPU backend (warp-clang) is not installed")
def test_cuda_matches_cpu_physics_closely(cuda_env):
    """Same placement on both devices, zero actions for 0.5 s: the base heights agree (MuJoCo Warp on both)."""
    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg

    cfg = dict(
        num_envs=4,
        terrain="flat",
        observation_noise=False,
        push_interval_s=0.0,
        friction_range=(1.0, 1.0),
        added_mass_range=(0.0, 0.0),
    )
    heights = []
    for device in ("cpu", "cuda:0"):
        env = LocalNavEnv(LocalNavEnvCfg(**cfg), device=device)
        pos = torch.zeros(4, 3, device=device)
        pos[:, 2] = 0.4
        tgt = torch.tensor([[2.0, 0.0, 0.25]], device=device).repeat(4, 1)
        env.reset_to(pos, torch.zeros(4, device=device), tgt, torch.zeros(4, device=device))
        for _ in range(25):
            env.step(torch.zeros(4, 12, device=device))
        heights.append(env.base_pos_w[:, 2].cpu())
    torch.testing.assert_close(heights[0], heights[1], atol=5e-3, rtol=0)
