"""Skill-masked networks and the observation normaliser."""

from __future__ import annotations

import numpy as np
import torch

from dominic_newton.algo.networks import DominicNetworks, MaskedMLP, aligned_rows
from dominic_newton.algo.normalizer import EmpiricalNormalizer


def make_mlp(num_heads=1, num_skills=4, keep_prob=0.9, hidden=(256, 128), seed=0, in_dim=7, out_dim=3):
    return MaskedMLP(
        in_dim, out_dim, hidden=hidden, num_heads=num_heads, num_skills=num_skills, keep_prob=keep_prob,
        mask_generator=torch.Generator().manual_seed(seed), weight_generator=torch.Generator().manual_seed(seed + 1),
    )  # fmt: skip


def np_last_hidden(net: MaskedMLP, x: np.ndarray, skill: np.ndarray, member=()) -> np.ndarray:
    """Reference: the last hidden layer's activations [B, K, h] (the output layer's input), looping over samples and
    heads in plain NumPy; ``member`` indexes a stacked network's member axis (``()``: a single network)."""
    ws = [w.detach()[member].numpy().astype(np.float64) for w in net.weights]
    bs = [b.detach()[member].numpy().astype(np.float64) for b in net.biases]
    masks = [m[member].numpy() for m in net.masks()]
    out = np.zeros((x.shape[0], net.num_heads, ws[-2].shape[-1]))
    elu = lambda v: np.where(v > 0, v, np.expm1(v))
    for b in range(x.shape[0]):
        for k in range(net.num_heads):
            h = x[b].astype(np.float64)
            for i in range(len(ws) - 1):
                h = elu(h @ ws[i][k] + bs[i][k]) * masks[i][skill[b], k]
            out[b, k] = h
    return out


def np_forward(net: MaskedMLP, x: np.ndarray, skill: np.ndarray) -> np.ndarray:
    """Reference: loop over samples and heads, plain NumPy."""
    w, b = net.weights[-1].detach().numpy().astype(np.float64), net.biases[-1].detach().numpy().astype(np.float64)
    return np.einsum("bki,kio->bko", np_last_hidden(net, x, skill), w) + b


def test_masked_mlp_matches_numpy_reference_mixed_skills_and_heads():
    net = make_mlp(num_heads=4, hidden=(16, 8), keep_prob=0.6)
    x = np.random.default_rng(0).normal(size=(10, 7)).astype(np.float32)
    skill = np.array([0, 1, 2, 3, 0, 1, 2, 3, 3, 0])
    got = net(torch.as_tensor(x), torch.as_tensor(skill)).detach().numpy()
    np.testing.assert_allclose(got, np_forward(net, x, skill), rtol=1e-4, atol=1e-5)


def test_masks_fixed_by_seed_keep_probability_and_saved():
    a, b, c = make_mlp(seed=0), make_mlp(seed=0), make_mlp(seed=5)
    for ma, mb, mc in zip(a.masks(), b.masks(), c.masks(), strict=True):
        assert torch.equal(ma, mb) and not torch.equal(ma, mc)
        assert set(ma.unique().tolist()) <= {0.0, 1.0}
        assert abs(ma.mean().item() - 0.9) < 0.03  # 4 skills x 256 or 128 units
    state = a.state_dict()
    assert "mask_0" in state and "mask_1" in state
    c.load_state_dict(state)
    assert all(torch.equal(ma, mc) for ma, mc in zip(a.masks(), c.masks(), strict=True))


def test_masked_units_have_zero_activation_and_zero_gradient():
    net = make_mlp(hidden=(32, 16), keep_prob=0.5)
    # a seeded input: drawn from the global RNG, the last claim (a kept unit gets a gradient) failed for about 1 in 70
    # draws, whichever the tests before this one had consumed
    x = torch.randn(1, 7, generator=torch.Generator().manual_seed(0))
    skill = torch.tensor([2])
    dead = net.mask_0[2, 0] == 0
    assert dead.any() and (~dead).any()
    # Zero activation of a dead first-layer unit: the weights reading it (rows of layer 2) do not change the output,
    # while a live unit's do.
    y0 = net(x, skill).detach()
    with torch.no_grad():
        net.weights[1][0, dead, :] += 100.0
    assert torch.equal(net(x, skill).detach(), y0)
    with torch.no_grad():
        net.weights[1][0, ~dead, :] += 1.0
    assert not torch.allclose(net(x, skill).detach(), y0)
    # Zero gradient: the first layer's weights and biases into dead units get none from this skill's sample.
    net.zero_grad()
    net(x, skill).sum().backward()
    g_w, g_b = net.weights[0].grad[0], net.biases[0].grad[0]
    assert torch.all(g_w[:, dead] == 0) and torch.all(g_b[dead] == 0)
    assert g_b[~dead].abs().sum() > 0
    dead2 = net.mask_1[2, 0] == 0
    assert torch.all(net.biases[1].grad[0][dead2] == 0) and net.biases[1].grad[0][~dead2].abs().sum() > 0
    # another skill that keeps those units does train them
    keep_other = (net.mask_0[:, 0] == 1) & dead  # [n, h]
    other = int(keep_other.any(dim=1).float().argmax())
    net.zero_grad()
    net(x, torch.tensor([other])).sum().backward()
    assert net.biases[0].grad[0][keep_other[other]].abs().sum() > 0


def test_two_skills_give_different_outputs_for_one_input():
    net = make_mlp()
    x = torch.randn(1, 7).expand(4, 7)
    y = net(x, torch.arange(4))
    for i in range(4):
        for j in range(i + 1, 4):
            assert not torch.allclose(y[i], y[j])
    # with keep probability 1 every skill is the same network
    full = make_mlp(keep_prob=1.0)
    y = full(x, torch.arange(4))
    assert torch.allclose(y[0], y[3])


def test_dominic_networks_shapes_and_policy_init():
    nets = DominicNetworks(num_obs=171, num_actions=12, num_groups=3, feature_dim=15, num_skills=8)
    x, z = torch.randn(5, 171), torch.tensor([0, 1, 2, 7, 7])
    dist = nets.policy.distribution(x, z)
    assert dist.mean.shape == (5, 12)
    assert torch.allclose(dist.stddev, torch.ones(5, 12))  # log std init 0
    assert nets.values(x, z).shape == (5, 4)
    assert nets.successor_features(x, z).shape == (5, 15)
    # critic heads have their own hidden weights and their own masks
    assert nets.critics.weights[0].shape == (4, 171, 256)
    m = nets.critics.mask_0
    assert not torch.equal(m[:, 0], m[:, 1])
    # rebuilding with another weight seed keeps the masks
    other = DominicNetworks(num_obs=171, num_actions=12, num_groups=3, feature_dim=15, num_skills=8, weight_seed=3)
    assert torch.equal(other.policy.mean_net.mask_0, nets.policy.mean_net.mask_0)
    assert not torch.equal(other.policy.mean_net.weights[0], nets.policy.mean_net.weights[0])


def test_normalizer_matches_numpy_running_statistics():
    rng = np.random.default_rng(1)
    norm = EmpiricalNormalizer(5, eps=1e-2, clip=100.0)
    batches = [rng.normal(loc=3.0, scale=2.0, size=(k, 5)) for k in (1, 7, 64, 13)]
    for b in batches:
        norm.update(torch.as_tensor(b, dtype=torch.float32))
    data = np.concatenate(batches)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-4, atol=1e-5)
    assert norm.count.item() == len(data)
    x = rng.normal(size=(3, 5))
    ref = (x - data.mean(0)) / (np.sqrt(data.var(0)) + 1e-2)
    np.testing.assert_allclose(norm(torch.as_tensor(x, dtype=torch.float32)).numpy(), ref, rtol=1e-4, atol=1e-5)
    # clipping
    small = EmpiricalNormalizer(1, clip=5.0)
    small.update(torch.zeros(4, 1))
    assert small(torch.tensor([[1e3]])).item() == 5.0


def test_stacked_members_are_the_single_networks_of_their_seeds():
    """P weight seeds give P members' networks on a leading axis: member k's parameters, masks and outputs (on its own
    inputs, bit for bit) are those of the single networks of seed k."""
    kw = dict(num_obs=9, num_actions=3, num_groups=3, feature_dim=4, num_skills=3, hidden=(16, 8), mask_seed=2)
    stacked = DominicNetworks(weight_seed=(3, 4), **kw)
    singles = [DominicNetworks(weight_seed=s, **kw) for s in (3, 4)]
    g = torch.Generator().manual_seed(0)
    x, z = torch.randn(2, 20, 9, generator=g), torch.randint(3, (2, 20), generator=g)
    dist = stacked.policy.distribution(x, z)
    assert dist.mean.shape == (2, 20, 3) and stacked.values(x, z).shape == (2, 20, 4)
    for k, single in enumerate(singles):
        for key, value in single.state_dict().items():
            assert torch.equal(stacked.state_dict()[key][k], value), (k, key)
        assert torch.equal(dist.mean[k], single.policy.distribution(x[k], z[k]).mean)
        assert torch.equal(dist.stddev[k], single.policy.distribution(x[k], z[k]).stddev)
        assert torch.equal(stacked.values(x, z)[k], single.values(x[k], z[k]))
        assert torch.equal(stacked.successor_features(x, z)[k], single.successor_features(x[k], z[k]))
    assert not torch.equal(dist.mean[0], singles[1].policy.distribution(x[0], z[0]).mean)  # the seeds differ


def test_normalizer_members_keep_their_own_statistics():
    stacked, singles = EmpiricalNormalizer(5, members=(2,)), [EmpiricalNormalizer(5) for _ in range(2)]
    g = torch.Generator().manual_seed(1)
    for scale in (1.0, 10.0, 0.1):
        x = torch.randn(2, 7, 5, generator=g) * scale + torch.tensor([[0.0], [5.0]])[:, :, None]
        stacked.update(x)
        for k, single in enumerate(singles):
            single.update(x[k])
    for k, single in enumerate(singles):
        for key, value in single.state_dict().items():
            assert torch.equal(stacked.state_dict()[key][k], value), (k, key)
        assert torch.equal(stacked(x)[k], single(x[k]))


def test_aligned_rows_keeps_the_values_and_starts_each_row_at_16_bytes():
    x = torch.randn(2, 5, 171, generator=torch.Generator().manual_seed(0))
    a = aligned_rows(x)
    assert a.shape == x.shape and torch.equal(a, x)
    assert a.stride(-1) == 1 and a.stride(-2) % 4 == 0 and a.data_ptr() % 16 == 0
    already = torch.zeros(6, 8)
    assert aligned_rows(already).data_ptr() == already.data_ptr()  # nothing copied where the rows are aligned


def test_split_weight_gradients_are_the_gradients_of_the_whole_minibatch():
    """grad_splits sums each weight gradient as partial sums over slices of the batch: the outputs and every gradient
    are those of one reduction (single networks and stacked members, 1 and 4 heads, a split that does not divide the
    batch), and the output layer's weight gradient is the NumPy sum over all samples sum_b h_b^T g_b."""
    kw = dict(num_obs=9, num_actions=3, num_groups=3, feature_dim=4, num_skills=3, hidden=(16, 8), mask_seed=2)
    g = torch.Generator().manual_seed(0)
    for seed, lead in ((3, ()), ((3, 4), (2,))):
        nets = DominicNetworks(weight_seed=seed, **kw).double()
        x, z = torch.randn(*lead, 24, 9, generator=g).double(), torch.randint(3, (*lead, 24), generator=g)
        for net in (nets.policy.mean_net, nets.critics):
            c = torch.randn(*lead, 24, net.num_heads, net.biases[-1].shape[-1], generator=g).double()
            grads = {}
            for splits in (1, 4, 6, 9):  # 9: gcd(9, 24) = 3 slices
                net.zero_grad(set_to_none=True)
                out = net(x, z, splits)
                (out * c).sum().backward()
                grads[splits] = (out.detach(), [p.grad.clone() for p in net.parameters()], net.weights[-1].grad.clone())
            for splits in (4, 6, 9):
                torch.testing.assert_close(grads[splits][0], grads[1][0], rtol=1e-12, atol=1e-12)
                for a, b in zip(grads[splits][1], grads[1][1], strict=True):
                    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
            # dL/dW_out[k] = sum_b h[b, k]^T c[b, k], h the NumPy reference's last hidden activations, per member
            for k in np.ndindex(*lead):
                h = np_last_hidden(net, x[k].numpy(), z[k].numpy(), k)
                expected = np.einsum("bki,bko->kio", h, c[k].numpy())
                np.testing.assert_allclose(grads[6][2][k].numpy(), expected, rtol=1e-10, atol=1e-12)
