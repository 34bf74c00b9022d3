"""``dominic_newton.wrappers.RslRlVecEnv`` on the real simulation (Warp CPU), driven by rsl-rl-lib's own runner."""

from __future__ import annotations

import math

import pytest
import torch

from dominic_newton.kernels.observations import OBS_SLICES
from dominic_newton.wrappers import RslRlVecEnv

EPISODE_STEPS = 8


@pytest.fixture(scope="module")
def short_env():
    """4 worlds on flat ground with 8-step (0.16 s) episodes, so that episodes end within one rsl_rl iteration."""
    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg

    cfg = LocalNavEnvCfg(
        num_envs=4,
        terrain="flat",
        episode_length_s=EPISODE_STEPS * 0.02,
        task_window_s=0.08,
        random_episode_start=False,
        seed=3,
    )
    return LocalNavEnv(cfg, device="cpu")


def _rsl_rl_cfg() -> dict:
    mlp = dict(class_name="MLPModel", hidden_dims=[32, 32], activation="elu", obs_normalization=True)
    return {
        "num_steps_per_env": EPISODE_STEPS,
        "save_interval": 100,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "algorithm": dict(class_name="PPO", num_learning_epochs=2, num_mini_batches=2, learning_rate=1e-3),
        "actor": dict(mlp, distribution_cfg=dict(class_name="GaussianDistribution", init_std=1.0)),
        "critic": dict(mlp),
    }


def test_rsl_rl_on_policy_runner_trains_two_iterations(short_env, tmp_path, capsys):
    from rsl_rl.runners import OnPolicyRunner

    env = RslRlVecEnv(short_env)
    # a valid observation right after construction: level robots read projected gravity (0, 0, -1)
    obs = env.get_observations()["policy"]
    g0, g1 = OBS_SLICES["projected_gravity"]
    torch.testing.assert_close(obs[:, g0:g1], torch.tensor([0.0, 0.0, -1.0]).expand(4, 3), atol=0.11, rtol=0)
    runner = OnPolicyRunner(env, _rsl_rl_cfg(), log_dir=str(tmp_path), device="cpu")
    before = [p.detach().clone() for p in runner.alg.actor.parameters()]
    runner.learn(num_learning_iterations=2, init_at_random_ep_len=True)
    out = capsys.readouterr().out
    assert "Learning iteration 1/2" in out
    # the episode statistics reached rsl_rl's log, with finite means
    for key in ("Episode/return", "Episode/return_task", "Episode/success", "Episode/final_distance"):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(key + ":"))
        assert math.isfinite(float(line.split()[-1])), line
    after = list(runner.alg.actor.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
    assert list(tmp_path.glob("events.out.tfevents.*")) and (tmp_path / "model_1.pt").is_file()


def test_scalar_reward_is_the_weighted_sum_of_the_groups(short_env):
    weights = (2.0, -1.0, 0.5)
    env = RslRlVecEnv(short_env, group_weights=weights)
    actions = 0.3 * torch.ones(4, 12)
    state = short_env.state_dict()
    _, groups, _, _ = short_env.step(actions)  # the env alone, from the same state (the CPU replays bit for bit)
    short_env.load_state_dict(state)
    _, rewards, _, _ = env.step(actions)
    torch.testing.assert_close(rewards, groups @ torch.tensor(weights), rtol=1e-6, atol=1e-6)


def test_time_limit_is_a_truncation_and_statistics_are_per_episode(short_env):
    env = RslRlVecEnv(short_env)
    for k in range(EPISODE_STEPS):
        _, _, dones, extras = env.step(torch.zeros(4, 12))
        assert "time_outs" not in extras
        assert not extras["terminated"].any()
        assert bool(extras["truncated"].all()) == (k == EPISODE_STEPS - 1)
        assert torch.equal(dones, extras["truncated"])
    log = extras["log"]
    torch.testing.assert_close(log["Episode/length"], torch.full((4,), float(EPISODE_STEPS)))
    torch.testing.assert_close(log["Episode/terminated"], torch.zeros(4))
    assert log["Episode/return_task"].shape == (4,) and bool((log["Episode/return_task"] > 0).all())
    # the next episode starts from zero again: after one more step only that step's reward is counted
    _, rewards, dones, extras = env.step(torch.zeros(4, 12))
    assert not dones.any() and extras["log"]["Episode/return"].numel() == 0
    assert torch.equal(env.episode_length_buf, torch.ones(4, dtype=torch.int32))
    boot = RslRlVecEnv(short_env, bootstrap_time_outs=True)
    for _ in range(EPISODE_STEPS):
        _, _, _, extras = boot.step(torch.zeros(4, 12))
    assert extras["time_outs"].all()


def test_episode_length_buf_moves_the_clock_and_the_observation(short_env):
    env = RslRlVecEnv(short_env)
    env.episode_length_buf = torch.tensor([0, 2, 4, 6], dtype=torch.int32)
    assert torch.equal(short_env.episode_step, torch.tensor([0, 2, 4, 6], dtype=torch.int32))
    t = OBS_SLICES["remaining_time"][0]
    torch.testing.assert_close(env.get_observations()["policy"][:, t], torch.tensor([1.0, 0.75, 0.5, 0.25]))
    # the world whose clock stood at 6 of 8 times out after two steps, the others run on
    env.step(torch.zeros(4, 12))
    _, _, dones, _ = env.step(torch.zeros(4, 12))
    assert dones.tolist() == [False, False, False, True]
    with pytest.raises(ValueError, match=r"allowed integers in \[0, 7\]"):
        env.episode_length_buf = torch.tensor([0, 0, 0, 8], dtype=torch.int32)
    with pytest.raises(ValueError, match=r"allowed \(4,\)"):
        env.episode_length_buf = torch.zeros(3, dtype=torch.int32)


def test_bad_group_weights_are_a_one_line_error(short_env):
    with pytest.raises(ValueError, match=r"group_weights=\(1.0, 1.0\): allowed 3 finite numbers"):
        RslRlVecEnv(short_env, group_weights=(1.0, 1.0))
    with pytest.raises(ValueError, match="allowed 3 finite numbers"):
        RslRlVecEnv(short_env, group_weights=(1.0, float("nan"), 1.0))
