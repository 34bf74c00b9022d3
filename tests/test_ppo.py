"""PPO losses, storage, and the DOMiNiC learner's phase logic (Torch only, no simulator)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dominic_newton.algo.members import check_member_cfgs, clip_grad_norm_
from dominic_newton.algo.ppo import (
    DominicPPO,
    clipped_surrogate_loss,
    clipped_value_loss,
    normalize_advantages,
)
from dominic_newton.algo.storage import InitialStateBuffer
from dominic_newton.train_cfg import DominicCfg, NetworkCfg, PPOCfg

RNG = np.random.default_rng(0)


def t(x):
    return torch.as_tensor(np.asarray(x), dtype=torch.float32)


def test_clipped_surrogate_matches_numpy():
    lp, olp, adv = RNG.normal(size=100) * 0.3, RNG.normal(size=100) * 0.3, RNG.normal(size=100)
    ratio = np.exp(lp - olp)
    ref = -np.mean(np.minimum(ratio * adv, np.clip(ratio, 0.8, 1.2) * adv))
    np.testing.assert_allclose(clipped_surrogate_loss(t(lp), t(olp), t(adv), 0.2).item(), ref, rtol=1e-5)


def test_clipped_value_loss_matches_numpy():
    v, ov, r = RNG.normal(size=(50, 4)), RNG.normal(size=(50, 4)), RNG.normal(size=(50, 4))
    vc = ov + np.clip(v - ov, -0.2, 0.2)
    ref = np.maximum((v - r) ** 2, (vc - r) ** 2).mean(0)
    np.testing.assert_allclose(clipped_value_loss(t(v), t(ov), t(r), 0.2).numpy(), ref, rtol=1e-5)
    np.testing.assert_allclose(clipped_value_loss(t(v), t(ov), t(r), None).numpy(), ((v - r) ** 2).mean(0), rtol=1e-5)


def test_normalize_advantages_per_stream():
    adv = RNG.normal(size=(200, 4)) * np.array([1.0, 10.0, 100.0, 0.1]) + np.array([5.0, -3.0, 0.0, 1.0])
    out = normalize_advantages(t(adv)).numpy()
    np.testing.assert_allclose(out.mean(0), 0.0, atol=1e-4)
    np.testing.assert_allclose(out.std(0, ddof=1), 1.0, rtol=1e-3)


def test_initial_state_buffer_ring_without_sync():
    buf = InitialStateBuffer(4, 2, torch.device("cpu"))
    obs = t([[1, 1], [2, 2], [3, 3]])
    buf.add(obs, torch.tensor([0, 1, 2]), torch.tensor([True, False, True]))
    assert buf.valid.sum().item() == 2 and buf.ptr.item() == 2
    np.testing.assert_allclose(buf.obs[:2].numpy(), [[1, 1], [3, 3]])
    buf.add(t([[4, 4], [5, 5], [6, 6]]), torch.tensor([1, 1, 1]), torch.tensor([True, True, True]))
    # slots 2, 3, then wrap to 0
    np.testing.assert_allclose(buf.obs[:4].numpy(), [[6, 6], [3, 3], [4, 4], [5, 5]])
    assert buf.valid[:4].all() and not buf.valid[4] and buf.ptr.item() == 1


def make_alg(num_envs=4, num_steps=6, num_obs=6, feature_dim=3, *, ppo=None, device="cpu", seed=0, **dominic_kwargs):
    kw = dict(num_skills=2, initial_state_buffer=64) | dominic_kwargs
    return DominicPPO(
        num_obs=num_obs, num_actions=2, num_groups=3, feature_dim=feature_dim, num_envs=num_envs,
        num_steps=num_steps, dominic=DominicCfg(**kw), ppo=ppo or PPOCfg(num_epochs=2, num_minibatches=2),
        network=NetworkCfg(hidden=(32, 32)), device=device, seed=seed,
    )  # fmt: skip


class Chain:
    """A fixed deterministic chain s_0 -> s_1 -> ... -> s_K (done), observations one-hot, phi(s_k) = f[k].

    Rewards are zero, or uniform in [0, 1) from ``reward_seed`` (two chains with one seed give the same rollout).
    Every step is device-side only (no host synchronisation), on ``device``."""

    def __init__(self, num_envs, length=5, feature_dim=3, *, device="cpu", reward_seed=None):
        self.length, self.num_envs = length, num_envs
        self.f = torch.as_tensor(
            np.random.default_rng(3).uniform(-1, 1, size=(length + 1, feature_dim)), dtype=torch.float32, device=device
        )
        self.eye = torch.eye(length + 1, device=device)
        self.pos = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.gen = None if reward_seed is None else torch.Generator(device=device).manual_seed(reward_seed)

    def obs(self):
        return self.eye[self.pos]

    def step(self):
        nxt = self.pos + 1
        features = self.f[nxt]
        dones = nxt == self.length
        self.pos = torch.where(dones, torch.zeros_like(nxt), nxt)
        if self.gen is None:
            rewards = torch.zeros(self.num_envs, 3, device=self.pos.device)
        else:
            rewards = torch.rand(self.num_envs, 3, device=self.pos.device, generator=self.gen)
        return self.obs(), rewards, dones, {"features": features}

    def psi_true(self, gamma):
        # psi(s_k) = sum_{i = k+1}^{K} gamma^(i - k - 1) f_i
        f = self.f.numpy()
        return np.array(
            [sum(gamma ** (i - k - 1) * f[i] for i in range(k + 1, self.length + 1)) for k in range(self.length)]
        )


def run_iteration(alg, env, obs):
    for _ in range(alg.num_steps):
        alg.act(obs)
        obs, rew, dones, info = env.step()
        alg.process_env_step(rew, dones, info)
    alg.compute_returns(obs)
    return obs, alg.update()


def assert_every_phase_runs_without_host_sync(alg, env):
    """In each phase, after a first iteration that records the phase's minibatch graph (capture syncs), a whole
    iteration (act / process_env_step / compute_returns / update) runs without one device-to-host synchronisation
    and gives finite statistics."""
    obs = env.obs()
    for phase in ("expert", "warm_start", "diversity"):
        alg.phase = phase
        if phase == "warm_start":
            alg.finish_expert()
        obs, _ = run_iteration(alg, env, obs)
        assert alg._update_step.graph is not None
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            obs, stats = run_iteration(alg, env, obs)
        finally:
            torch.cuda.set_sync_debug_mode(0)
        assert all(torch.isfinite(v).all() for v in stats.values())


def test_sf_td_loss_falls_on_fixed_chain_and_psi_converges():
    env = Chain(num_envs=4)
    alg = make_alg(num_envs=4, num_steps=5)  # docs/method.md's gamma_sf 0.95, lr 1e-3
    alg.phase = "warm_start"
    obs = env.obs()
    losses = []
    for _ in range(50):
        obs, stats = run_iteration(alg, env, obs)
        losses.append(stats["sf"].item())
    assert np.mean(losses[-5:]) < 0.05 * np.mean(losses[:3])
    psi_true = env.psi_true(0.95)
    # psi^z = psi^z(s_0) for both skills (each has its own masks, both learn the same chain)
    np.testing.assert_allclose(alg.psi.numpy(), np.stack([psi_true[0]] * 2), atol=0.1)
    x = alg.normalizer(torch.nn.functional.one_hot(torch.arange(5), 6).float())
    got = alg.nets.successor_features(x, torch.zeros(5, dtype=torch.long)).detach().numpy()
    np.testing.assert_allclose(got, psi_true, atol=0.1)


def test_phases_train_the_right_parts():
    env = Chain(num_envs=4, feature_dim=3)
    alg = make_alg(num_envs=4, num_steps=5)
    obs = env.obs()

    def snapshot():
        return (
            alg.nets.sf.weights[0].detach().clone(),
            alg.nets.critics.weights[0][3].detach().clone(),  # intrinsic head
            alg.nets.critics.weights[0][0].detach().clone(),  # task head
            alg.mu.detach().clone(),
        )

    # expert: no SF, no intrinsic critic, no mu
    sf0, vi0, ve0, mu0 = snapshot()
    obs, stats = run_iteration(alg, env, obs)
    sf1, vi1, ve1, mu1 = snapshot()
    assert torch.equal(sf0, sf1) and torch.equal(vi0, vi1) and torch.equal(mu0, mu1) and not torch.equal(ve0, ve1)
    assert torch.all(stats["sigma_mu"] == 1)
    assert alg.vbar_seen.all()
    alg.finish_expert()
    np.testing.assert_allclose(alg.v_star.numpy(), alg.vbar.mean(1).numpy())
    # warm start: SFs train, intrinsic critic and mu do not
    alg.phase = "warm_start"
    obs, stats = run_iteration(alg, env, obs)
    sf2, vi2, _, mu2 = snapshot()
    assert not torch.equal(sf1, sf2) and torch.equal(vi1, vi2) and torch.equal(mu1, mu2)
    assert torch.all(stats["sigma_mu"] == 1)
    # diversity: everything
    alg.phase = "diversity"
    obs, stats = run_iteration(alg, env, obs)
    sf3, vi3, _, mu3 = snapshot()
    assert not torch.equal(sf2, sf3) and not torch.equal(vi2, vi3) and not torch.equal(mu2, mu3)
    assert torch.all(stats["sigma_mu"] < 1)


def test_the_diversity_entropy_coefficient_replaces_the_entropy_bonus_in_the_diversity_phase_only():
    """--dominic.diversity-entropy-coef c: the expert and the warm start train with ppo.entropy_coef, as without it;
    the diversity phase trains as a learner whose ppo.entropy_coef is c (two iterations of each phase from one seed,
    bit for bit), and otherwise than without the flag."""

    def trained(phase, entropy_coef, diversity_entropy_coef):
        ppo = PPOCfg(num_epochs=2, num_minibatches=2, entropy_coef=entropy_coef)
        alg = make_alg(num_envs=4, num_steps=5, ppo=ppo, diversity_entropy_coef=diversity_entropy_coef)
        alg.phase, env = phase, Chain(num_envs=4, reward_seed=1)
        obs = env.obs()
        for _ in range(2):
            obs, _ = run_iteration(alg, env, obs)
        return [w.detach() for w in alg.nets.policy.parameters()]

    def same(a, b) -> bool:
        return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))

    for phase in ("expert", "warm_start"):
        assert same(trained(phase, 0.03, 0.0), trained(phase, 0.03, None)), phase
        assert not same(trained(phase, 0.03, 0.0), trained(phase, 0.0, None)), phase
    assert same(trained("diversity", 0.03, 0.0), trained("diversity", 0.0, None))
    assert not same(trained("diversity", 0.03, 0.0), trained("diversity", 0.03, None))


def trained_three_phases(ppo, device="cpu"):
    """A learner of seed 3 on a rewarding chain through one iteration of each phase, the action noise seeded per
    iteration (two calls see the same rollouts): every parameter's change from the start, each iteration's losses and
    the parameters' dtypes."""
    alg, env = (
        make_alg(num_envs=16, num_steps=8, ppo=ppo, device=device, seed=3),
        Chain(num_envs=16, device=device, reward_seed=0),
    )
    start = {n: p.detach().clone() for n, p in alg.nets.named_parameters()}
    obs, losses = env.obs(), []
    for it, phase in enumerate(("expert", "warm_start", "diversity")):
        alg.phase = phase
        if phase == "warm_start":
            alg.finish_expert()
        torch.manual_seed(it)  # the same action noise in both learners
        obs, stats = run_iteration(alg, env, obs)
        losses.append({k: stats[k] for k in ("surrogate", "entropy", "value", "sf")})
    steps = {n: p.detach() - start[n] for n, p in alg.nets.named_parameters()}
    return steps, losses, {n: p.dtype for n, p in alg.nets.named_parameters()}


def test_a_bfloat16_update_keeps_float32_parameters_and_takes_the_float32_steps_to_bf16_precision():
    """--ppo.update-precision bfloat16 (autocast, here on the CPU): from one seed and the same rollouts in every
    phase, the parameters stay float32 and differ from the float32 update's (the products are bf16), its losses agree
    within 2 % and each critic and successor-feature parameter's change from the start within 5 % of the float32
    one's. The policy's steps differ more (12-24 % at its first layer, where Adam scales a noisy surrogate gradient):
    what a learning run decides, not this test."""

    def trained(precision):
        return trained_three_phases(PPOCfg(num_epochs=2, num_minibatches=2, update_precision=precision))

    (steps32, losses32, _), (steps16, losses16, dtypes16) = trained("float32"), trained("bfloat16")
    assert set(dtypes16.values()) == {torch.float32}
    assert not all(torch.equal(steps16[n], steps32[n]) for n in steps32)
    for a, b in zip(losses16, losses32, strict=True):
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=2e-2, atol=1e-4, msg=k)
    for name in (n for n in steps32 if n.startswith(("critics.", "sf."))):
        assert (steps16[name] - steps32[name]).norm() <= 0.05 * steps32[name].norm(), name


def test_a_tfloat32_update_is_the_float32_update_on_the_cpu_and_leaves_the_process_setting():
    """--ppo.update-precision tfloat32 (TF32 cuBLAS products, a GPU's): on the CPU the same steps as float32 to the
    bit, and after each update the process's own cuBLAS setting is back."""
    matmul = torch.backends.cuda.matmul
    before = matmul.fp32_precision
    steps32 = trained_three_phases(PPOCfg(num_epochs=2, num_minibatches=2))[0]
    steps_tf32 = trained_three_phases(PPOCfg(num_epochs=2, num_minibatches=2, update_precision="tfloat32"))[0]
    assert all(torch.equal(steps_tf32[n], step) for n, step in steps32.items())
    assert matmul.fp32_precision == before


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_tfloat32_update_on_cuda_takes_the_float32_steps_to_tf32_precision():
    """On a GPU the TF32 update differs from the float32 one (its products round to a 10-bit mantissa) and its
    losses agree within 1 %; the process's cuBLAS setting is back after it."""
    dev, before = torch.device("cuda:0"), torch.backends.cuda.matmul.fp32_precision
    steps32, losses32, _ = trained_three_phases(PPOCfg(num_epochs=2, num_minibatches=2), dev)
    steps_tf32, losses_tf32, _ = trained_three_phases(
        PPOCfg(num_epochs=2, num_minibatches=2, update_precision="tfloat32"), dev
    )
    assert not all(torch.equal(steps_tf32[n], steps32[n]) for n in steps32)
    for a, b in zip(losses_tf32, losses32, strict=True):
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=1e-2, atol=1e-4, msg=k)
    assert torch.backends.cuda.matmul.fp32_precision == before


def test_split_weight_gradients_train_as_the_whole_minibatch_reductions():
    """--ppo.weight-grad-splits 4 (each weight gradient as 4 partial sums over the minibatch, then their sum): from one
    seed and the same rollouts in every phase, the losses and every parameter's change agree with one reduction's to
    float32 rounding; the default (None) on the CPU is one reduction, to the bit, and 32 partial sums on CUDA."""
    assert PPOCfg().weight_grad_splits_on("cuda") == 32
    assert PPOCfg(weight_grad_splits=4).weight_grad_splits_on("cuda") == 4

    def trained(splits):
        return trained_three_phases(PPOCfg(num_epochs=2, num_minibatches=2, weight_grad_splits=splits))[:2]

    (steps1, losses1), (steps4, losses4), (steps_default, _) = trained(1), trained(4), trained(None)
    assert all(torch.equal(steps_default[n], step) for n, step in steps1.items())
    for a, b in zip(losses4, losses1, strict=True):
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)
    for name, step in steps1.items():
        assert (steps4[name] - step).norm() <= 1e-4 * step.norm() + 1e-7, name


def test_state_dict_round_trip():
    env = Chain(num_envs=4)
    a = make_alg()
    a.phase = "warm_start"
    obs = env.obs()
    for _ in range(2):
        obs, _ = run_iteration(a, env, obs)
    state = a.state_dict()
    b = make_alg(mask_seed=9)  # other masks: the checkpoint's must win
    b.load_state_dict(state)
    for (k, va), vb in zip(a.nets.state_dict().items(), b.nets.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    for name in ("vbar", "psi", "v_star"):
        assert torch.equal(getattr(a, name), getattr(b, name))
    assert torch.equal(a.mu, b.mu) and b.phase == "warm_start"
    assert torch.equal(a.normalizer.mean, b.normalizer.mean)


def test_a_learner_loaded_from_a_state_dict_trains_on_as_the_learner_it_came_from():
    """state_dict() is a copy: a learner given another's state (both alive, as a sweep's members given one start)
    takes the same next iteration bit for bit, and neither one's step changes the other's optimiser state."""
    a, b = make_alg(num_envs=4, num_steps=5), make_alg(num_envs=4, num_steps=5, mask_seed=9)
    chains = {alg: Chain(num_envs=4, reward_seed=1) for alg in (a, b)}
    obs = {alg: chain.obs() for alg, chain in chains.items()}
    obs[a], _ = run_iteration(a, chains[a], obs[a])
    obs[b], _ = run_iteration(b, chains[b], obs[b])
    a.finish_expert()
    b.load_state_dict(a.state_dict())
    for alg in (a, b):
        alg.phase = "diversity"
        obs[alg], _ = run_iteration(alg, chains[alg], obs[alg])
    for (name, x), y in zip(a.nets.state_dict().items(), b.nets.state_dict().values(), strict=True):
        assert torch.equal(x, y), name


def test_act_inference_is_the_policy_mean_of_each_skill_and_leaves_the_learner_alone():
    alg = make_alg(num_envs=4, num_obs=6)
    obs = torch.randn(4, 6, generator=torch.Generator().manual_seed(1)) * 3 + 1
    alg.act(obs)  # normaliser statistics to apply
    before = {k: v.clone() for k, v in alg.normalizer.state_dict().items()}
    step, initial = alg.storage.step, alg.initial_states.ptr.clone()
    skills = torch.tensor([0, 1, 0, 1])
    a = alg.act_inference(obs, skills)
    # by hand: mask of skill z on every hidden layer, on normalised observations, the mean of the Gaussian
    ref = alg.nets.policy.distribution((obs - before["mean"]) / (before["var"].sqrt() + alg.normalizer.eps), skills)
    torch.testing.assert_close(a, ref.mean)
    torch.testing.assert_close(alg.act_inference(obs, skills), a, rtol=0, atol=0)  # deterministic
    same_obs = obs[:1].repeat(2, 1)
    other = alg.act_inference(same_obs, torch.tensor([0, 1]))
    assert not torch.allclose(other[0], other[1])  # the skill selects the mask
    psi = alg.psi_inference(obs, skills)
    assert psi.shape == (4, alg.feature_dim) and torch.isfinite(psi).all()
    for k, v in alg.normalizer.state_dict().items():
        assert torch.equal(v, before[k]), k  # applied, not updated
    assert alg.storage.step == step and torch.equal(alg.initial_states.ptr, initial)


def test_skill_assignment():
    fixed = make_alg(num_envs=6, num_skills=3)
    np.testing.assert_array_equal(fixed.skills.numpy(), [0, 1, 2, 0, 1, 2])
    res = make_alg(num_envs=64, num_skills=4, skill_assignment="resample")
    before = res.skills.clone()
    res.act(torch.zeros(64, 6))
    dones = torch.zeros(64, dtype=torch.bool)
    dones[:32] = True
    res.process_env_step(torch.zeros(64, 3), dones, {"features": torch.zeros(64, 3)})
    assert torch.equal(res.skills[32:], before[32:]) and not torch.equal(res.skills[:32], before[:32])
    assert torch.equal(res.initial, dones)


@pytest.mark.parametrize("intrinsic", ["repulsive", "vdw"])
def test_intrinsic_reward_uses_stored_features(intrinsic):
    alg = make_alg(intrinsic=intrinsic)
    alg.psi.copy_(t([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    r = alg.intrinsic_reward(t([[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), torch.tensor([0, 1]))
    scale = 1.0 - (1.0 / 2.0) ** 3 if intrinsic == "vdw" else 1.0
    np.testing.assert_allclose(r.numpy(), [scale, -scale], rtol=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("skill_assignment", ["fixed", "resample"])
def test_rollout_and_update_have_no_host_sync_on_cuda(skill_assignment):
    """act / process_env_step / compute_returns / update in every phase without one device-to-host synchronisation."""
    dev = torch.device("cuda:0")
    env = Chain(num_envs=64, device=dev, reward_seed=0)
    alg = make_alg(
        num_envs=64, num_steps=8, ppo=PPOCfg(num_minibatches=4), device=dev, num_skills=4,
        skill_assignment=skill_assignment,
    )  # fmt: skip
    assert_every_phase_runs_without_host_sync(alg, env)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_graphed_update_matches_eager_update_on_cuda():
    """The update through a recorded CUDA graph does the same arithmetic as the eager one: same parameters,
    multipliers, moving averages and losses after iterations of every phase."""
    dev = torch.device("cuda:0")
    learners = [
        make_alg(
            num_envs=64, num_steps=8, ppo=PPOCfg(num_minibatches=4, cuda_graph=g), device=dev, seed=3, num_skills=4
        )
        for g in (False, True)
    ]
    envs = [Chain(num_envs=64, device=dev, reward_seed=0) for _ in learners]  # identical rollouts
    obs = [env.obs() for env in envs]
    for it, phase in enumerate(("expert", "expert", "warm_start", "diversity", "diversity")):
        stats = []
        for i, (alg, env) in enumerate(zip(learners, envs, strict=True)):
            alg.phase = phase
            if phase == "warm_start":
                alg.finish_expert()
            torch.manual_seed(it)  # the same action noise in both learners
            obs[i], st = run_iteration(alg, env, obs[i])
            stats.append(st)
        for k in stats[0]:
            torch.testing.assert_close(stats[1][k], stats[0][k], rtol=1e-4, atol=1e-5, msg=f"{phase}: {k}")
    eager, graphed = learners
    assert graphed._update_step.graph is not None and eager._update_step.graph is None
    for (name, a), (_, b) in zip(eager.nets.named_parameters(), graphed.nets.named_parameters(), strict=True):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5, msg=name)
    torch.testing.assert_close(graphed.mu, eager.mu, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(graphed.vbar, eager.vbar, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(graphed.psi, eager.psi, rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_recorded_rollout_step_matches_the_eager_one_on_cuda():
    """The learner's rollout step replayed from its CUDA graphs stores what the eager one stores (observations,
    actions from the same random stream, skills redrawn at episode ends, values) and trains to the same parameters,
    over iterations of every phase; the recording is kept across phases."""
    dev = torch.device("cuda:0")
    learners = [
        make_alg(
            num_envs=64, num_steps=8, ppo=PPOCfg(num_minibatches=4, rollout_cuda_graph=g), device=dev, seed=5,
            num_skills=4, skill_assignment="resample",
        )
        for g in (False, True)
    ]  # fmt: skip
    envs = [Chain(num_envs=64, device=dev, reward_seed=0) for _ in learners]
    obs = [env.obs() for env in envs]
    for phase in ("expert", "expert", "warm_start", "diversity", "diversity"):
        for i, (alg, env) in enumerate(zip(learners, envs, strict=True)):
            alg.phase = phase
            if phase == "warm_start" and not alg.v_star_set:
                alg.finish_expert()
            for _ in range(alg.num_steps):
                alg.act(obs[i])
                obs[i], rew, dones, info = env.step()
                alg.process_env_step(rew, dones, info)
            alg.compute_returns(obs[i])
        eager, graphed = (alg.storage for alg in learners)
        for name in ("obs", "initial", "skills", "actions", "log_probs", "values", "rewards", "dones", "returns"):
            torch.testing.assert_close(getattr(graphed, name), getattr(eager, name), msg=f"{phase}: {name}")
        assert torch.equal(learners[1].skills, learners[0].skills)
        for alg in learners:
            alg.update()
    assert learners[1]._act_step.graph is not None and learners[1]._store_step.graph is not None
    assert learners[0]._act_step is None
    for (name, a), (_, b) in zip(*(alg.nets.named_parameters() for alg in learners), strict=True):
        torch.testing.assert_close(b, a, msg=name)
    # a checkpoint's round trip (the generators registered with the graphs included) drops the recordings
    learners[1].load_state_dict(learners[1].state_dict())
    assert learners[1]._act_step.graph is None and learners[1]._store_step.graph is None


# ---- a population's stacked learner --------------------------------------------------------------------------------
@pytest.fixture
def one_thread():
    """Bit-for-bit comparisons of a member with its single learner run on one torch thread, as the cpu and smoke
    presets do: with more, a reduction may be split differently over a member's slice than over a single tensor."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def make_population(specs, num_envs=4, num_steps=5, **dominic_kwargs):
    """A stacked learner of ``specs`` (one dict of seed and DominicCfg fields per member) and its single learners."""
    base = dict(num_skills=3, initial_state_buffer=16, skill_assignment="resample") | dominic_kwargs
    cfgs = [DominicCfg(**(base | {k: v for k, v in s.items() if k != "seed"})) for s in specs]
    kw = dict(
        num_obs=6, num_actions=2, num_groups=3, feature_dim=3, num_envs=num_envs, num_steps=num_steps,
        ppo=PPOCfg(num_epochs=2, num_minibatches=2), network=NetworkCfg(hidden=(32, 32)), device="cpu",
    )  # fmt: skip
    stacked = DominicPPO(dominic=cfgs, seed=[s["seed"] for s in specs], **kw)
    return stacked, [DominicPPO(dominic=c, seed=s["seed"], **kw) for c, s in zip(cfgs, specs, strict=True)]


class Chains:
    """One Chain per member, their outputs stacked along the member axis."""

    def __init__(self, chains):
        self.chains = chains

    def obs(self):
        return torch.stack([c.obs() for c in self.chains])

    def step(self):
        outs = [c.step() for c in self.chains]
        obs, rew, dones = (torch.stack(x) for x in list(zip(*outs, strict=True))[:3])
        return obs, rew, dones, {"features": torch.stack([o[3]["features"] for o in outs])}


def assert_member_is(stacked, k, single):
    a, b = stacked.state_dict(member=k), single.state_dict()
    assert a.keys() == b.keys()
    for key in ("nets", "normalizer", "initial_states"):
        for name, value in b[key].items():
            assert torch.equal(a[key][name], value), (k, key, name)
    for name in ("mu", "vbar", "vbar_seen", "v_star", "psi"):
        assert torch.equal(a[name], b[name]), (k, name)
    for name, value in b["mu_update"].items():
        assert torch.equal(a["mu_update"][name], value), (k, "mu_update", name)
    for opt in ("optimizer", "sf_optimizer"):
        assert a[opt]["state"].keys() == b[opt]["state"].keys()
        for i, entry in b[opt]["state"].items():
            for name, value in entry.items():
                assert torch.equal(a[opt]["state"][i][name], value), (k, opt, i, name)
    assert torch.equal(a["generator"], b["generator"])


def test_population_learner_members_learn_as_their_single_learners(one_thread):
    """Three members with other seeds, alpha, l0, intrinsic rewards, multiplier updates and constraint margins in one
    stacked learner end every phase exactly where each one's single learner does (networks, optimiser moments,
    normaliser, mu and its update's state, vbar, psi, initial states, generator, every logged statistic): nothing of
    one member reaches the other."""
    specs = [
        dict(seed=3, alpha=(0.9, 0.8, 0.7), intrinsic="vdw", l0=1.0),
        dict(seed=4, alpha=(0.5, 0.7, 0.9), intrinsic="vdw", l0=0.3, lagrange_lr=1e-3, constraint_margin=0.05),
        dict(seed=5, alpha=(0.9, 0.8, 0.7), intrinsic="repulsive", lagrange_update="pid", pid_kp=4.0, pid_kd=1.0,
             constraint_margin=0.1),
    ]  # fmt: skip
    stacked, singles = make_population(specs)
    envs = [Chain(num_envs=4, reward_seed=k) for k in range(3)]
    together = Chains([Chain(num_envs=4, reward_seed=k) for k in range(3)])
    obs, obs_k = together.obs(), [env.obs() for env in envs]
    for phase in ("expert", "warm_start", "diversity", "diversity"):
        for alg in (stacked, *singles):
            alg.phase = phase
            if phase == "warm_start" and not alg.v_star_set:
                alg.finish_expert()
        obs, stats = run_iteration(stacked, together, obs)
        for k, (single, env) in enumerate(zip(singles, envs, strict=True)):
            obs_k[k], single_stats = run_iteration(single, env, obs_k[k])
            for name, value in single_stats.items():
                assert torch.equal(stats[name][k], value), (phase, k, name)
            assert_member_is(stacked, k, single)
    assert not torch.equal(stacked.mu[0], stacked.mu[1])  # the members did differ
    assert not torch.equal(stacked.mu[0], stacked.mu[2])


def test_member_state_is_a_single_learners_state():
    """``state_dict(member=k)`` is a single learner's state: it loads into one, and back into any member, leaving the
    other members alone; a member whose optimiser has taken another number of steps than the others' is refused."""
    stacked, (single, _) = make_population([dict(seed=3), dict(seed=4)])
    together = Chains([Chain(num_envs=4, reward_seed=k) for k in range(2)])
    stacked.phase = "warm_start"
    obs, _ = run_iteration(stacked, together, together.obs())
    single.load_state_dict(stacked.state_dict(member=1))
    assert_member_is(stacked, 1, single)
    member0 = {k: v.clone() for k, v in stacked.state_dict(member=0)["nets"].items()}
    stacked.load_state_dict(stacked.state_dict(member=0), member=1)
    for name, value in member0.items():
        assert torch.equal(stacked.state_dict(member=1)["nets"][name], value)
        assert torch.equal(stacked.state_dict(member=0)["nets"][name], value)
    stacked.load_state_dict(single.state_dict(), member=1)
    assert_member_is(stacked, 1, single)

    fresh, _ = make_population([dict(seed=3), dict(seed=4)])
    fresh.load_state_dict(stacked.state_dict(member=0), member=0)
    run_iteration(stacked, together, obs)  # four more optimiser steps
    with pytest.raises(ValueError, match="member 1's optimiser state has step 8, the others 4"):
        fresh.load_state_dict(stacked.state_dict(member=1), member=1)


def test_clip_grad_norm_is_torch_s_per_member():
    g = torch.Generator().manual_seed(0)
    stacked = [torch.nn.Parameter(torch.zeros(2, *shape)) for shape in ((3, 4), (5,), (2, 2, 2))]
    for p, scale in zip(stacked, (1.0, 3.0, 0.01), strict=True):
        p.grad = torch.randn(p.shape, generator=g) * scale
    stacked[0].grad[1] *= 1e-3  # member 1's norm below the limit: unchanged
    singles = [[torch.nn.Parameter(p.detach()[k].clone()) for p in stacked] for k in range(2)]
    for k, params in enumerate(singles):
        for p, q in zip(params, stacked, strict=True):
            p.grad = q.grad[k].clone()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
    clip_grad_norm_(stacked, 1.0, lead=1)
    for k, params in enumerate(singles):
        for p, q in zip(params, stacked, strict=True):
            assert torch.equal(q.grad[k], p.grad), k
    assert torch.linalg.vector_norm(torch.cat([p.grad[0].flatten() for p in stacked])) == pytest.approx(1.0, rel=1e-5)


def test_members_may_differ_in_what_a_sweep_varies_only():
    check_member_cfgs([DominicCfg(alpha=(0.5, 0.7, 0.9), l0=10.0), DominicCfg(alpha=(0.9, 0.7, 0.9), l0=40.0)])
    check_member_cfgs([DominicCfg(), DominicCfg(intrinsic="repulsive", lagrange_update="pid", pid_ki=0.1)])
    with pytest.raises(ValueError, match="member 1 has another --dominic.num-skills than member 0"):
        check_member_cfgs([DominicCfg(), DominicCfg(num_skills=4)])
    with pytest.raises(ValueError, match="configs for 1 seeds"):
        DominicPPO(
            num_obs=6, num_actions=2, num_groups=3, feature_dim=3, num_envs=4, num_steps=5,
            dominic=[DominicCfg(), DominicCfg()], ppo=PPOCfg(), network=NetworkCfg(), device="cpu", seed=[0],
        )  # fmt: skip


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_population_rollout_and_update_have_no_host_sync_on_cuda():
    """The stacked learner of two members, as the single one: no device-to-host synchronisation in any phase."""
    dev = torch.device("cuda:0")
    specs = [
        dict(seed=3, alpha=(0.9, 0.8, 0.7), intrinsic="vdw", l0=1.0),
        dict(seed=4, alpha=(0.5, 0.7, 0.9), intrinsic="vdw", l0=0.3),
    ]
    base = dict(num_skills=4, initial_state_buffer=16, skill_assignment="resample")
    alg = DominicPPO(
        num_obs=6, num_actions=2, num_groups=3, feature_dim=3, num_envs=64, num_steps=8,
        dominic=[DominicCfg(**(base | {k: v for k, v in s.items() if k != "seed"})) for s in specs],
        ppo=PPOCfg(num_minibatches=4), network=NetworkCfg(hidden=(32, 32)), device=dev, seed=[3, 4],
    )  # fmt: skip
    env = Chains([Chain(num_envs=64, device=dev, reward_seed=k) for k in range(2)])
    assert_every_phase_runs_without_host_sync(alg, env)
