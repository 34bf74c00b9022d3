"""The DOMiNiC pure functions against NumPy references of the paper's equations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dominic_newton.algo.dominic import (
    aggregate_advantage,
    bounded_multipliers,
    compute_gae,
    constraint_ratio,
    diversity,
    lagrange_loss,
    multiplier_step,
    nearest_skill,
    repulsive_reward,
    sf_td_loss,
    skill_mean,
    vdw_reward,
)

RNG = np.random.default_rng(0)


def t(x):
    return torch.as_tensor(np.asarray(x), dtype=torch.float32)


# ---- NumPy references --------------------------------------------------------------------------------------------
def np_nearest(psi):
    n = psi.shape[0]
    idx, dist = np.zeros(n, dtype=np.int64), np.zeros(n)
    for z in range(n):
        best, best_d = -1, np.inf
        for k in range(n):
            if k == z:
                continue
            dk = np.sqrt(((psi[z] - psi[k]) ** 2).sum())
            if dk < best_d:  # strict: the first (lowest) index wins ties
                best, best_d = k, dk
        idx[z], dist[z] = best, best_d
    return idx, dist


def np_aggregate(ai, ae, sig, w=None, c=1.0):
    w = np.ones(ae.shape[1]) if w is None else np.asarray(w)
    out = np.zeros(ai.shape[0])
    for b in range(ai.shape[0]):
        out[b] = c * (1 - sig[b].max()) * ai[b] + sum(w[j] * sig[b, j] * ae[b, j] for j in range(ae.shape[1]))
    return out


def np_gae(r, v, d, last_v, gamma, lam):
    T, N = r.shape
    adv = np.zeros((T, N))
    for n in range(N):
        a = 0.0
        for s in reversed(range(T)):
            nv = last_v[n] if s == T - 1 else v[s + 1, n]
            nd = 1.0 - d[s, n]
            delta = r[s, n] + gamma * nd * nv - v[s, n]
            a = delta + gamma * lam * nd * a
            adv[s, n] = a
    return adv, adv + v


def np_constraint_ratio(vbar, v_star, alpha):
    """vbar^{j,z} / (alpha^j v*_j) [m, n], NaN for a group whose target alpha^j v*_j is not positive."""
    out = np.full(vbar.shape, np.nan)
    for j in range(vbar.shape[0]):
        target = alpha[j] * v_star[j]
        if target > 0:
            for z in range(vbar.shape[1]):
                out[j, z] = vbar[j, z] / target
    return out


# ---- aggregate_advantage -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("weights", [None, (3.0, 1.5, 1.0)])
@pytest.mark.parametrize("c", [1.0, 10.0])
def test_aggregate_advantage_matches_numpy(weights, c):
    ai, ae, sig = RNG.normal(size=64), RNG.normal(size=(64, 3)), RNG.uniform(size=(64, 3))
    got = aggregate_advantage(t(ai), t(ae), t(sig), group_weights=weights, intrinsic_weight=c)
    np.testing.assert_allclose(got.numpy(), np_aggregate(ai, ae, sig, weights, c), rtol=1e-5, atol=1e-5)


def test_aggregate_advantage_per_member_weights_are_each_members_own():
    """Members [P] with their own w_j [P, m] and c [P]: member k's aggregate is the one-run equation with its own."""
    ai, ae, sig = RNG.normal(size=(2, 16)), RNG.normal(size=(2, 16, 3)), RNG.uniform(size=(2, 16, 3))
    w, c = np.array([[3.0, 1.5, 1.0], [1.0, 1.0, 1.0]]), np.array([10.0, 1.0])
    got = aggregate_advantage(t(ai), t(ae), t(sig), group_weights=t(w), intrinsic_weight=t(c))
    for k in range(2):
        np.testing.assert_allclose(got[k].numpy(), np_aggregate(ai[k], ae[k], sig[k], w[k], c[k]), rtol=1e-5, atol=1e-5)


def test_aggregate_advantage_all_constraints_met_is_intrinsic():
    ai, ae = RNG.normal(size=16), RNG.normal(size=(16, 3))
    got = aggregate_advantage(t(ai), t(ae), torch.zeros(16, 3))
    np.testing.assert_allclose(got.numpy(), ai, rtol=1e-6)


def test_aggregate_advantage_sigma_one_is_extrinsic_sum():
    ai, ae = RNG.normal(size=16), RNG.normal(size=(16, 3))
    got = aggregate_advantage(t(ai), t(ae), torch.ones(16, 3))
    np.testing.assert_allclose(got.numpy(), ae.sum(axis=1), rtol=1e-5, atol=1e-6)


def test_aggregate_advantage_max_not_sum():
    # one violated group (sigma 1) zeroes the intrinsic term even if the others are met
    got = aggregate_advantage(t([5.0]), t([[0.0, 0.0, 0.0]]), t([[0.0, 1.0, 0.0]]))
    assert got.item() == 0.0


def test_aggregate_advantage_bad_shapes():
    with pytest.raises(ValueError, match="adv_ext"):
        aggregate_advantage(torch.zeros(4), torch.zeros(4, 3), torch.zeros(4, 2))


# ---- lagrange_loss -----------------------------------------------------------------------------------------------
def test_lagrange_loss_matches_numpy_and_gradient():
    m, n = 3, 5
    mu, vbar = RNG.normal(size=(m, n)), RNG.uniform(10, 60, size=(m, n))
    vstar, alpha = np.array([28.0, 36.0, 52.0]), np.array([0.9, 0.8, 0.7])
    ref = sum(mu[j, z] * (alpha[j] * vstar[j] - vbar[j, z]) for j in range(m) for z in range(n))
    mu_t = t(mu).requires_grad_(True)
    loss = lagrange_loss(mu_t, t(vbar), t(vstar), t(alpha))
    np.testing.assert_allclose(loss.item(), ref, rtol=1e-4, atol=1e-3)
    loss.backward()
    np.testing.assert_allclose(mu_t.grad.numpy(), (alpha * vstar)[:, None] - vbar, rtol=1e-5)


def test_violated_constraint_pushes_multiplier_up_met_pushes_down():
    """sigma(mu) weighs the extrinsic advantage: a violated constraint must raise it.

    The paper's loss has gradient alpha v* - vbar > 0 when violated, so descent would lower mu: the learner ascends it
    (Adam maximize=True). One step of that optimiser must raise mu where violated and lower it where met."""
    vstar, alpha = t([28.0, 36.0, 52.0]), t([0.9, 0.8, 0.7])
    vbar = t([[10.0, 40.0], [36.0, 20.0], [52.0, 30.0]])  # skill 0: task violated; skill 1: reg and style violated
    violated = (vbar < (alpha * vstar)[:, None]).numpy()
    mu = torch.zeros(3, 2, requires_grad=True)
    opt = torch.optim.Adam([mu], lr=5e-3, maximize=True)
    lagrange_loss(mu, vbar, vstar, alpha).backward()
    assert np.all((mu.grad.numpy() > 0) == violated)  # paper's gradient sign: positive when violated
    opt.step()
    mu_np = mu.detach().numpy()
    assert np.all(mu_np[violated] > 0) and np.all(mu_np[~violated] < 0)
    assert np.all(bounded_multipliers(mu.detach()).numpy()[violated] > 0.5)


def test_learner_multiplier_step_direction():
    """The learner's own step (DominicPPO._update_multipliers) raises mu for a violated constraint."""
    from dominic_newton.algo.ppo import DominicPPO
    from dominic_newton.train_cfg import DominicCfg, NetworkCfg, PPOCfg

    alg = DominicPPO(
        num_obs=4, num_actions=2, num_groups=3, feature_dim=3, num_envs=4, num_steps=2,
        dominic=DominicCfg(num_skills=2), ppo=PPOCfg(), network=NetworkCfg(hidden=(8,)), device="cpu",
    )  # fmt: skip
    alg.v_star.copy_(t([28.0, 36.0, 52.0]))
    alg.vbar.copy_(t([[10.0, 40.0], [36.0, 40.0], [52.0, 50.0]]))
    alg._update_multipliers()
    mu = alg.mu.detach().numpy()
    assert mu[0, 0] > 0 and mu[0, 1] < 0 and mu[1, 0] < 0 and mu[2, 1] < 0
    alg.mu.data.fill_(2.999)
    alg.vbar.fill_(0.0)
    for _ in range(5):
        alg._update_multipliers()
    assert float(alg.mu.detach().max()) <= 3.0  # clamped to [-3, 3]


def test_constraint_margin_moves_the_bound_the_multipliers_aim_at():
    """--dominic.constraint-margin m: the learner's PID acts on e + m, e = (alpha v* - vbar) / (alpha v*), so a skill
    sitting exactly on its bound (met, and left alone at the paper's margin 0) raises its multiplier to kp m + ki m."""
    from dominic_newton.algo.ppo import DominicPPO
    from dominic_newton.train_cfg import DominicCfg, NetworkCfg, PPOCfg

    alpha, v_star = np.array([0.9, 0.8, 0.7]), np.array([28.0, 36.0, 52.0])
    vbar = np.stack([alpha * v_star, alpha * v_star * 1.1], axis=-1)  # skill 0 on its bounds, skill 1 10 % above
    mus = {}
    for margin in (0.0, 0.05, 0.2):
        alg = DominicPPO(
            num_obs=4, num_actions=2, num_groups=3, feature_dim=3, num_envs=4, num_steps=2,
            dominic=DominicCfg(num_skills=2, lagrange_update="pid", pid_kp=10.0, pid_ki=0.5, constraint_margin=margin),
            ppo=PPOCfg(), network=NetworkCfg(hidden=(8,)), device="cpu",
        )  # fmt: skip
        alg.v_star.copy_(t(v_star))
        alg.vbar.copy_(t(vbar))
        alg._update_multipliers()
        mus[margin] = alg.mu.detach().numpy()
        e = (alpha * v_star)[:, None] - vbar
        e = e / (alpha * v_star)[:, None] + margin
        np.testing.assert_allclose(mus[margin], np.clip(10.0 * e + 0.5 * e, -3.0, 3.0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mus[0.0][:, 0], 0.0, atol=1e-5)  # on the bound: no push at the paper's margin
    assert np.all(mus[0.05][:, 0] > 0.5) and np.all(mus[0.05][:, 1] < 0)  # 10 % above a 5 % margin: still let go
    assert np.all(mus[0.2][:, 1] > 0)  # ... but not above a 20 % one


def fresh_multiplier_state(shape):
    state = {k: torch.zeros(shape) for k in ("exp_avg", "exp_avg_sq", "integral", "prev_error")}
    state["step"] = torch.zeros(())
    return state


def test_multiplier_step_adam_is_torch_adam_ascending_the_paper_loss():
    """The 'adam' update is torch's Adam (maximize=True) on L_mu, then the clamp, over a sequence of moving vbar."""
    vstar, alpha = t([28.0, 36.0, 52.0]), t([0.9, 0.8, 0.7])
    mu = torch.zeros(3, 4)
    ref = torch.zeros(3, 4, requires_grad=True)
    opt = torch.optim.Adam([ref], lr=0.05, maximize=True)
    state = fresh_multiplier_state(mu.shape)
    target = alpha * vstar
    for _ in range(30):
        vbar = t(RNG.uniform(15.0, 55.0, size=(3, 4)))
        gap = target[:, None] - vbar
        multiplier_step(mu, gap, target, state, lr=0.05, kp=0.0, ki=0.0, kd=0.0, pid=False, clamp=0.5)
        opt.zero_grad()
        lagrange_loss(ref, vbar, vstar, alpha).backward()
        opt.step()
        with torch.no_grad():
            ref.clamp_(-0.5, 0.5)
        torch.testing.assert_close(mu, ref.detach(), rtol=1e-5, atol=1e-6)
    assert float(state["step"]) == 30 and mu.abs().max() == 0.5  # some reached the clamp


def test_multiplier_step_pid_matches_numpy():
    """PID Lagrangian on e = (alpha v* - vbar) / (alpha v*): I <- clip(I + ki e), mu = clip(kp e + I + kd de)."""
    target = t([25.2, 28.8, 36.4])
    kp, ki, kd, c = 4.0, 0.3, 2.0, 3.0
    mu, state = torch.zeros(3, 2), fresh_multiplier_state((3, 2))
    integral, prev = np.zeros((3, 2)), None
    for _ in range(25):
        gap = RNG.uniform(-10.0, 10.0, size=(3, 2))
        multiplier_step(mu, t(gap), target, state, lr=1.0, kp=kp, ki=ki, kd=kd, pid=True, clamp=c)
        e = gap / target.numpy()[:, None]
        integral = np.clip(integral + ki * e, -c, c)
        expected = np.clip(kp * e + integral + kd * (0.0 if prev is None else e - prev), -c, c)
        prev = e
        np.testing.assert_allclose(mu.numpy(), expected, rtol=1e-5, atol=1e-6)


def test_multiplier_step_chooses_the_update_per_member():
    """Member 0 steps by Adam, member 1 by the PID, each as it would alone."""
    target = t([[25.2, 28.8, 36.4], [25.2, 28.8, 36.4]])
    gap = t(RNG.uniform(-5.0, 5.0, size=(2, 3, 4)))
    mu, state = torch.zeros(2, 3, 4), fresh_multiplier_state((2, 3, 4))
    lr, kp = t([0.01, 0.0]), t([0.0, 5.0])
    multiplier_step(mu, gap, target, state, lr=lr, kp=kp, ki=0.0, kd=0.0, pid=torch.tensor([False, True]), clamp=3.0)
    for k, pid in enumerate((False, True)):
        alone, s_k = torch.zeros(3, 4), fresh_multiplier_state((3, 4))
        multiplier_step(alone, gap[k], target[k], s_k, lr=float(lr[k]), kp=float(kp[k]), ki=0.0, kd=0.0, pid=pid,
                        clamp=3.0)  # fmt: skip
        torch.testing.assert_close(mu[k], alone, rtol=1e-6, atol=1e-7)


def test_multiplier_step_clamps_each_member_to_its_own_bound():
    """mu_clamp per member [P]: a large gradient step drives mu (Adam) and the PID's integral to each member's bound."""
    target = t([[25.2, 28.8, 36.4], [25.2, 28.8, 36.4]])
    gap = t(np.full((2, 3, 4), 5.0))
    clamp = t([3.0, 5.0])
    for pid in (False, True):
        mu, state = torch.zeros(2, 3, 4), fresh_multiplier_state((2, 3, 4))
        for _ in range(20):
            multiplier_step(mu, gap, target, state, lr=1.0, kp=100.0, ki=10.0, kd=0.0, pid=pid, clamp=clamp)
        np.testing.assert_array_equal(mu.numpy(), np.broadcast_to(clamp.numpy()[:, None, None], (2, 3, 4)))
        if pid:
            np.testing.assert_array_equal(state["integral"].numpy(), mu.numpy())


def test_lagrange_loss_bad_shapes():
    with pytest.raises(ValueError, match="v_star"):
        lagrange_loss(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(2), torch.zeros(3))


# ---- nearest_skill, intrinsic rewards, diversity ---------------------------------------------------------------------
@pytest.mark.parametrize("n,d", [(2, 3), (8, 3), (8, 15)])
def test_nearest_skill_matches_numpy(n, d):
    psi = RNG.normal(size=(n, d))
    idx, dist = nearest_skill(t(psi))
    ref_idx, ref_dist = np_nearest(psi.astype(np.float32))
    np.testing.assert_array_equal(idx.numpy(), ref_idx)
    np.testing.assert_allclose(dist.numpy(), ref_dist, rtol=1e-5)
    assert np.all(idx.numpy() != np.arange(n))


def test_nearest_skill_ties_lowest_index_and_never_self():
    # skill 0 at the origin, 1 and 2 at equal distance; skill 3 duplicates 0 (distance 0 to 0, never itself)
    psi = t([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]])
    idx, dist = nearest_skill(psi)
    np.testing.assert_array_equal(idx.numpy(), [3, 0, 0, 0])
    np.testing.assert_allclose(dist.numpy(), [0.0, 1.0, 1.0, 0.0])
    # all equal: every skill's nearest is the lowest other index
    idx, _ = nearest_skill(torch.ones(4, 3))
    np.testing.assert_array_equal(idx.numpy(), [1, 0, 0, 0])


def test_nearest_skill_needs_two():
    with pytest.raises(ValueError, match="n >= 2"):
        nearest_skill(torch.zeros(1, 3))


def test_intrinsic_rewards_match_numpy():
    n, d, b = 6, 3, 50
    psi, phi = RNG.normal(size=(n, d)).astype(np.float32), RNG.normal(size=(b, d)).astype(np.float32)
    skill = RNG.integers(0, n, size=b)
    ref_idx, ref_dist = np_nearest(psi)
    rep = np.array([phi[i] @ (psi[skill[i]] - psi[ref_idx[skill[i]]]) for i in range(b)])
    l0 = 2.0
    vdw = np.array([(1 - (ref_dist[skill[i]] / l0) ** 3) * rep[i] for i in range(b)])
    sk = torch.as_tensor(skill)
    np.testing.assert_allclose(repulsive_reward(t(phi), t(psi), sk).numpy(), rep, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(vdw_reward(t(phi), t(psi), sk, l0).numpy(), vdw, rtol=1e-4, atol=1e-5)


def test_vdw_sign_flips_at_l0():
    psi = t([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # l_z = 1 for both
    phi = t([[-1.0, 0.0, 0.0]])  # moving away from skill 1 is good for skill 0 while l < l0
    sk = torch.tensor([0])
    assert vdw_reward(phi, psi, sk, 2.0).item() > 0  # repulsive below l0
    assert vdw_reward(phi, psi, sk, 0.5).item() < 0  # attractive above l0
    assert vdw_reward(phi, psi, sk, 1.0).item() == 0  # equilibrium
    with pytest.raises(ValueError, match="l0"):
        vdw_reward(phi, psi, sk, 0.0)


def test_diversity_matches_numpy():
    psi = RNG.normal(size=(8, 3)).astype(np.float32)
    np.testing.assert_allclose(diversity(t(psi)).item(), np_nearest(psi)[1].mean(), rtol=1e-5)
    assert diversity(torch.zeros(4, 3)).item() == 0.0


# ---- constraint_ratio ----------------------------------------------------------------------------------------------
def test_constraint_ratio_matches_numpy_and_is_undefined_without_a_positive_target():
    vbar = RNG.normal(size=(4, 5)) * 3.0
    v_star = np.array([2.0, 0.0, -1.5, np.nan])  # a positive target, then zero, negative and NaN ones
    alpha = np.array([0.9, 0.8, 0.7, 0.6])
    want = np_constraint_ratio(vbar, v_star, alpha)
    assert np.isfinite(want[0]).all() and np.isnan(want[1:]).all()
    got = constraint_ratio(torch.as_tensor(vbar), torch.as_tensor(v_star), tuple(alpha))
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12)
    # numbers, one group and skill at a time: the same values, None where the tensor has NaN
    for j in range(4):
        for z in range(5):
            one = constraint_ratio(float(vbar[j, z]), float(v_star[j]), float(alpha[j]))
            assert (one is None) if np.isnan(want[j, z]) else one == pytest.approx(want[j, z], rel=1e-12)
    assert constraint_ratio(1.8, 2.0, 0.9) == pytest.approx(1.0)
    # a member axis: v* [k, m] per member, alpha [m] shared or [k, m] per member
    vbars, v_stars = RNG.normal(size=(2, 3, 4)), np.abs(RNG.normal(size=(2, 3))) * np.array([[1, 1, 1], [1, -1, 1]])
    alphas = np.array([[0.9, 0.8, 0.7], [0.5, 0.5, 0.5]])
    shared = constraint_ratio(t(vbars), t(v_stars), t(alphas[0]))
    own = constraint_ratio(t(vbars), t(v_stars), t(alphas))
    for k in range(2):
        np.testing.assert_allclose(shared[k].numpy(), np_constraint_ratio(vbars[k], v_stars[k], alphas[0]), rtol=1e-5)
        np.testing.assert_allclose(own[k].numpy(), np_constraint_ratio(vbars[k], v_stars[k], alphas[k]), rtol=1e-5)
    assert torch.isnan(own[1, 1]).all() and not torch.isnan(own[0]).any()
    for bad in ((torch.zeros(3), torch.zeros(3), torch.ones(3)), (torch.zeros(3, 4), torch.zeros(4), torch.ones(4))):
        with pytest.raises(ValueError, match="constraint_ratio"):
            constraint_ratio(*bad)
    with pytest.raises(ValueError, match="constraint_ratio"):
        constraint_ratio(torch.zeros(3, 4), torch.zeros(3), torch.ones(2))


# ---- GAE -----------------------------------------------------------------------------------------------------------
def test_gae_hand_computed():
    # T = 3, one env, gamma 0.5, lambda 0.5, a done after step 1 (index 1): no bootstrap across it.
    r = t([[1.0], [2.0], [3.0]])
    v = t([[0.5], [1.0], [2.0]])
    d = torch.tensor([[False], [True], [False]])
    last = t([4.0])
    adv, ret = compute_gae(r, v, d, last, gamma=0.5, gae_lambda=0.5)
    # t=2: delta = 3 + 0.5*4 - 2 = 3, A = 3
    # t=1: done: delta = 2 - 1 = 1, A = 1
    # t=0: delta = 1 + 0.5*1.0 - 0.5 = 1, A = 1 + 0.25*1 = 1.25
    np.testing.assert_allclose(adv.numpy()[:, 0], [1.25, 1.0, 3.0])
    np.testing.assert_allclose(ret.numpy()[:, 0], [1.75, 2.0, 5.0])


def test_gae_matches_numpy_with_streams():
    T, N, K = 12, 5, 4
    r, v = RNG.normal(size=(T, N, K)), RNG.normal(size=(T, N, K))
    d, last = RNG.uniform(size=(T, N)) < 0.2, RNG.normal(size=(N, K))
    adv, ret = compute_gae(t(r), t(v), torch.as_tensor(d), t(last), gamma=0.99, gae_lambda=0.95)
    for k in range(K):
        ra, rr = np_gae(r[..., k], v[..., k], d.astype(float), last[:, k], 0.99, 0.95)
        np.testing.assert_allclose(adv[..., k].numpy(), ra, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(ret[..., k].numpy(), rr, rtol=1e-4, atol=1e-4)


# ---- successor features, per-skill means ----------------------------------------------------------------------------
def test_sf_td_loss_matches_numpy():
    b, d = 10, 3
    psi_s, phi, psi_n = (RNG.normal(size=(b, d)).astype(np.float32) for _ in range(3))
    done = RNG.uniform(size=b) < 0.3
    ref = np.mean([((phi[i] + 0.95 * (1 - done[i]) * psi_n[i] - psi_s[i]) ** 2).sum() for i in range(b)])
    got = sf_td_loss(t(psi_s), t(phi), t(psi_n), torch.as_tensor(done), gamma=0.95)
    np.testing.assert_allclose(got.item(), ref, rtol=1e-5)


def test_skill_mean_matches_numpy():
    vals, sk = RNG.normal(size=(30, 3)).astype(np.float32), RNG.integers(0, 4, size=30)
    sk[sk == 2] = 3  # skill 2 has no samples
    w = (RNG.uniform(size=30) < 0.7).astype(np.float32)
    mean, count = skill_mean(t(vals), torch.as_tensor(sk), 5, weights=t(w))
    for z in range(5):
        sel = (sk == z) & (w > 0)
        np.testing.assert_allclose(count[z].item(), sel.sum())
        ref = vals[sel].mean(axis=0) if sel.any() else np.zeros(3)
        np.testing.assert_allclose(mean[z].numpy(), ref, rtol=1e-5, atol=1e-6)


# ---- the member axis ------------------------------------------------------------------------------------------------
def test_every_function_with_a_member_axis_is_the_function_of_each_member():
    """A leading member axis [P] (a population's stacked learner) computes, bit for bit, what each member's slice
    gives alone: the functions never mix members (per-member reductions, per-member skill lookups, per-member l0)."""
    g = torch.Generator().manual_seed(0)
    P, B, n, m, d, T = 3, 40, 5, 3, 4, 6
    r = lambda *shape: torch.randn(*shape, generator=g)  # noqa: E731
    skill = torch.randint(n, (P, B), generator=g)
    psi, phi, l0 = r(P, n, d), r(P, B, d), torch.tensor([0.5, 2.0, 9.0])
    sig = torch.rand(P, B, m, generator=g)
    mu, vbar, v_star, alpha = r(P, m, n), r(P, m, n), r(P, m), torch.rand(P, m, generator=g)
    dones = torch.rand(P, B, generator=g) < 0.3
    w = (torch.rand(P, B, generator=g) < 0.5).float()
    adv_int, adv_ext = r(P, B), r(P, B, m)
    pick = lambda x, k: x if k is None else x[k]  # noqa: E731

    def skill_means(values, skills, weights):  # mean [..., n, d] and count [..., n] side by side
        mean, count = skill_mean(values, skills, n, weights=weights)
        return torch.cat([mean.flatten(-2), count], dim=-1)

    cases = {
        "aggregate_advantage": lambda k: aggregate_advantage(
            pick(adv_int, k), pick(adv_ext, k), pick(sig, k), intrinsic_weight=3.0
        ),
        "lagrange_loss": lambda k: lagrange_loss(pick(mu, k), pick(vbar, k), pick(v_star, k), pick(alpha, k)),
        "nearest_skill": lambda k: torch.stack([x.float() for x in nearest_skill(pick(psi, k))], dim=-2),
        "repulsive_reward": lambda k: repulsive_reward(pick(phi, k), pick(psi, k), pick(skill, k)),
        "vdw_reward": lambda k: vdw_reward(pick(phi, k), pick(psi, k), pick(skill, k), pick(l0, k)),
        "diversity": lambda k: diversity(pick(psi, k)),
        "sf_td_loss": lambda k: sf_td_loss(
            pick(phi, k), pick(psi[:, :1].expand(P, B, d), k), pick(phi, k).flip(-2), pick(dones, k), gamma=0.9
        ),
        "skill_mean": lambda k: skill_means(pick(phi, k), pick(skill, k), pick(w, k)),
    }
    for name, f in cases.items():
        stacked = f(None)
        for k in range(P):
            assert torch.equal(stacked[k], f(k)), f"{name}, member {k}"
    # GAE: the member axis is one of the batch dims after time
    R, V, D, L = r(T, P, B, 2), r(T, P, B, 2), torch.rand(T, P, B, generator=g) < 0.2, r(P, B, 2)
    adv, ret = compute_gae(R, V, D, L, gamma=0.99, gae_lambda=0.95)
    for k in range(P):
        a, rt = compute_gae(R[:, k], V[:, k], D[:, k], L[k], gamma=0.99, gae_lambda=0.95)
        assert torch.equal(adv[:, k], a) and torch.equal(ret[:, k], rt), f"gae, member {k}"
