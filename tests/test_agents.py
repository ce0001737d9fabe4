"""Agents: losses and updates of DDACVaR and DDPG on hand-made batches, targets, noise, configs;
this project's options and the factory that builds the agent a config asks for."""

import copy
import inspect

import numpy as np
import pytest
import torch

from thesis_rl.agents import (
    DDPG,
    DDACVaR,
    DDACVaRConfig,
    DDACVaROptions,
    DDACVaROptionsConfig,
    DDPGConfig,
    ODDACVaR,
    ODDACVaRConfig,
    OUNoise,
    StaticCVaR,
    StaticCVaRConfig,
    build_agent,
    config_from_data,
    ddacvar_config,
)
from thesis_rl.agents.common import actor_action, make_target, smoothed_target_action, soft_update
from thesis_rl.agents.ddacvar import (
    actor_taus,
    iqn_critic_loss,
    iqn_td_target,
    risk_actor_loss,
    uniform_taus,
)
from thesis_rl.agents.ddpg import q_actor_loss, q_critic_loss, q_td_target
from thesis_rl.agents.factory import config_fields, flat_settings
from thesis_rl.agents.options import nested_td_target
from thesis_rl.agents.search import (
    candidate_actions,
    candidate_values,
    risk_levels,
    search_actions,
    search_actor_loss,
)
from thesis_rl.nets import Actor, IQNCritic, ScalarCritic
from thesis_rl.replay import Batch
from thesis_rl.risk import Distortion
from thesis_rl.runs import canonical_config, config_hash

SMALL = {"actor_hidden": (32, 32)}

torch.set_num_threads(1)  # small networks: one thread is fastest, and the machine is shared


def _batch(b: int = 16, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch.from_arrays(
        rng.normal(size=(b, 2)),
        rng.uniform(-1, 1, size=(b, 1)),
        rng.normal(size=b),
        rng.normal(size=(b, 2)),
        (rng.random(b) < 0.3).astype(float),
    )


def _params(net):
    return [p.detach().clone() for p in net.parameters()]


# --- shared pieces ---------------------------------------------------------------------------------


def test_soft_update_moves_targets_by_exactly_polyak():
    torch.manual_seed(0)
    net, target = Actor(2, 1, (8,)), Actor(2, 1, (8,))
    before, online = _params(target), _params(net)
    soft_update(net, target, polyak=0.25)
    for p_new, p_old, p in zip(target.parameters(), before, online, strict=True):
        torch.testing.assert_close(p_new, 0.25 * p + 0.75 * p_old, rtol=0, atol=1e-7)
    soft_update(net, target, polyak=1.0)
    for p_new, p in zip(target.parameters(), net.parameters(), strict=True):
        assert torch.equal(p_new, p)
    with pytest.raises(ValueError, match="polyak"):
        soft_update(net, target, polyak=1.5)


def test_make_target_is_frozen_copy():
    net = Actor(2, 1, (8,))
    target = make_target(net)
    assert all(not p.requires_grad for p in target.parameters())
    assert all(
        torch.equal(a, b) for a, b in zip(net.parameters(), target.parameters(), strict=True)
    )


def test_target_smoothing_noise_is_clipped_and_actions_bounded():
    torch.manual_seed(0)
    actor = Actor(2, 1, (8,))
    obs = torch.randn(4096, 2)
    g = torch.Generator().manual_seed(0)
    smooth = smoothed_target_action(actor, obs, noise_std=0.2, noise_clip=0.5, generator=g)
    plain = actor(obs).detach()
    assert smooth.abs().max() <= 1.0
    assert (smooth - plain).abs().max() <= 0.5 + 1e-6
    inside = plain.abs() < 0.4  # far from the action bounds the noise is visible and clipped
    diff = (smooth - plain)[inside]
    assert 0.15 < diff.std() < 0.21 and diff.abs().max() > 0.4
    assert torch.equal(smoothed_target_action(actor, obs, 0.0, 0.5), plain)


def test_ou_noise_decay_reset_variance_and_state():
    noise = OUNoise(1, theta=0.15, sigma=0.3, decay=0.9, seed=0)
    assert noise.scale == pytest.approx(0.3)
    for _ in range(3):
        noise.reset()
    assert noise.scale == pytest.approx(0.3 * 0.9**3)
    assert noise.state[0] == 0.0
    # stationary variance of x ← (1 − θ)x + σε is σ² / (1 − (1 − θ)²)
    stationary = OUNoise(1, theta=0.15, sigma=0.3, seed=1)
    xs = np.array([stationary.sample()[0] for _ in range(40_000)])[1000:]
    assert xs.var() == pytest.approx(0.09 / (1 - 0.85**2), rel=0.1)
    state = stationary.state_dict()
    a = [stationary.sample()[0] for _ in range(5)]
    clone = OUNoise(1, seed=123)
    clone.load_state_dict(state)
    assert a == [clone.sample()[0] for _ in range(5)]
    with pytest.raises(ValueError, match="decay"):
        OUNoise(1, decay=0.0)


# --- DDACVaR ---------------------------------------------------------------------------------------


def _iqn_pair(seed: int = 0):
    torch.manual_seed(seed)
    critic, actor = IQNCritic(2, 1, hidden=32), Actor(2, 1, (32,))
    return critic, actor, make_target(critic), make_target(actor)


def test_actor_taus_lie_below_alpha():
    g = torch.Generator().manual_seed(0)
    taus = actor_taus(64, 8, Distortion("cvar", alpha=0.1), generator=g)
    assert taus.shape == (64, 8)
    assert taus.min() >= 0 and taus.max() <= 0.1 and taus.max() > 0.09
    full = actor_taus(64, 8, Distortion("cvar", alpha=1.0), generator=g)
    assert full.max() > 0.9


def test_iqn_td_target_shape_terminal_and_no_grad():
    critic, actor, critic_targ, actor_targ = _iqn_pair()
    batch = _batch(8)
    tau_primes = uniform_taus(8, 32, torch.Generator().manual_seed(1))
    y = iqn_td_target(critic_targ, actor_targ, batch, tau_primes, gamma=0.9, reward_scale=0.5)
    assert y.shape == (8, 32) and torch.isfinite(y).all() and not y.requires_grad
    done = batch.done.bool()
    # a terminal transition's target is the (scaled) reward at every level
    torch.testing.assert_close(y[done], (0.5 * batch.rew[done]).unsqueeze(-1).expand(-1, 32))


def test_iqn_td_target_uses_the_smoothed_target_actor():
    critic, actor, critic_targ, actor_targ = _iqn_pair()
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(1.0)  # online actor differs from the target actor
    batch = _batch(8)
    tau_primes = uniform_taus(8, 16, torch.Generator().manual_seed(1))
    y = iqn_td_target(
        critic_targ, actor_targ, batch, tau_primes, 0.99, 0.2, 0.5, 1.0,
        torch.Generator().manual_seed(5),
    )  # fmt: skip
    a_next = smoothed_target_action(
        actor_targ, batch.next_obs, 0.2, 0.5, torch.Generator().manual_seed(5)
    )
    manual = batch.rew[:, None] + 0.99 * (1 - batch.done[:, None]) * critic_targ(
        batch.next_obs, a_next, tau_primes
    )
    torch.testing.assert_close(y, manual.detach(), rtol=0, atol=0)
    with_online = batch.rew[:, None] + 0.99 * (1 - batch.done[:, None]) * critic_targ(
        batch.next_obs, actor(batch.next_obs), tau_primes
    )
    assert not torch.allclose(y, with_online)
    no_smoothing = iqn_td_target(critic_targ, actor_targ, batch, tau_primes, 0.99, 0.0)
    assert not torch.allclose(y, no_smoothing)


def test_nested_target_is_reward_plus_the_tail_mean():
    critic, actor, critic_targ, actor_targ = _iqn_pair()
    batch = _batch(8)
    tau_primes = actor_taus(8, 32, Distortion("cvar", alpha=0.1), torch.Generator().manual_seed(2))
    next_act = actor_targ(batch.next_obs)  # (B, 1)
    full = iqn_td_target(critic_targ, actor_targ, batch, tau_primes, 0.9, next_act=next_act)
    nested = nested_td_target(critic_targ, batch, next_act, tau_primes, 0.9)
    assert full.shape == (8, 32) and nested.shape == (8, 1) and not nested.requires_grad
    torch.testing.assert_close(nested[:, 0], full.mean(dim=1))
    cfg = DDACVaROptionsConfig(alpha=0.1, target="nested", critic_hidden=32, **SMALL)
    agent = DDACVaROptions(2, 1, cfg, device="cpu")
    for i in range(2):
        out = agent.update(_batch(16, seed=i))
    assert torch.isfinite(out["critic_loss"]) and torch.isfinite(out["actor_loss"])
    with pytest.raises(ValueError, match="target"):
        DDACVaROptionsConfig(target="dynamic")


def test_iqn_critic_loss_finite_grad_only_into_critic_and_decreases():
    critic, actor, critic_targ, actor_targ = _iqn_pair()
    batch = _batch(32)
    g = torch.Generator().manual_seed(0)
    tau_primes = uniform_taus(32, 32, g)
    target = iqn_td_target(critic_targ, actor_targ, batch, tau_primes, 0.99)
    opt = torch.optim.Adam(critic.parameters(), lr=1e-3)
    losses = []
    for _ in range(150):
        taus = uniform_taus(32, 32, g)
        loss = iqn_critic_loss(critic, batch, taus, target, kappa=1.0)
        assert loss.shape == () and torch.isfinite(loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(p.grad is None for p in critic_targ.parameters())
    assert all(p.grad is None for p in actor_targ.parameters())
    assert all(p.grad is None for p in actor.parameters())
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])


def test_risk_actor_loss_is_minus_the_sampled_tail_mean():
    critic, actor, _, _ = _iqn_pair()
    obs = _batch(8).obs
    taus = actor_taus(8, 8, Distortion("cvar", alpha=0.1), torch.Generator().manual_seed(0))
    loss = risk_actor_loss(actor, critic, obs, taus)
    manual = -critic(obs, actor(obs), taus).mean()
    torch.testing.assert_close(loss, manual)
    loss.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in actor.parameters())


def test_ddacvar_update_schedule_and_soft_updates():
    agent = DDACVaR(2, 1, DDACVaRConfig(alpha=0.1, critic_hidden=32, **SMALL), seed=0, device="cpu")
    batch = _batch(16)
    actor0, actor_targ0 = _params(agent.actor), _params(agent.actor_targ)
    critic_targ0 = _params(agent.critic_targ)
    out = agent.update(batch)
    assert set(out) == {"critic_loss"} and torch.isfinite(out["critic_loss"])
    # first critic step: actor and targets untouched (policy_delay = 2)
    assert all(torch.equal(a, b) for a, b in zip(_params(agent.actor), actor0, strict=True))
    assert all(
        torch.equal(a, b) for a, b in zip(_params(agent.critic_targ), critic_targ0, strict=True)
    )
    out = agent.update(batch)
    assert set(out) == {"critic_loss", "actor_loss"} and agent.n_updates == 2
    assert all(p.requires_grad for p in agent.critic.parameters())  # unfrozen after the actor step
    assert not all(torch.equal(a, b) for a, b in zip(_params(agent.actor), actor0, strict=True))
    for p_t, p_t0, p in zip(
        agent.actor_targ.parameters(), actor_targ0, agent.actor.parameters(), strict=True
    ):
        torch.testing.assert_close(p_t, 0.005 * p + 0.995 * p_t0, rtol=0, atol=1e-7)
    for p_t, p_t0, p in zip(
        agent.critic_targ.parameters(), critic_targ0, agent.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(p_t, 0.005 * p + 0.995 * p_t0, rtol=0, atol=1e-7)


def test_ddacvar_state_dict_round_trip_continues_identically():
    cfg = DDACVaRConfig(critic_hidden=32, **SMALL)
    a = DDACVaR(2, 1, cfg, seed=0, device="cpu")
    for i in range(3):
        a.update(_batch(16, seed=i))
    b = DDACVaR(2, 1, cfg, seed=42, device="cpu")
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    for i in range(3):
        assert a.update(_batch(16, seed=10 + i)) == b.update(_batch(16, seed=10 + i))
    obs = np.zeros((3, 2), np.float32)
    np.testing.assert_array_equal(a.act(obs), b.act(obs))
    q = a.quantiles(obs, np.array([0.1, 0.5, 0.9]))
    assert q.shape == (3, 3) and np.isfinite(q).all()


def test_ddacvar_config_validation():
    with pytest.raises(ValueError, match="alpha"):
        DDACVaRConfig(alpha=0.0)
    with pytest.raises(ValueError, match="distortion"):
        DDACVaRConfig(distortion="entropic")
    with pytest.raises(ValueError, match="n_taus"):
        DDACVaRConfig(n_taus=0)
    with pytest.raises(ValueError, match="eta"):
        DDACVaRConfig(distortion="cpw", eta=0.1)
    assert DDACVaRConfig(distortion="wang").risk == Distortion("wang", eta=-0.75)


@pytest.mark.parametrize("distortion", ["wang", "cpw", "power"])
def test_other_distortions_train(distortion):
    agent = DDACVaR(
        2, 1, DDACVaRConfig(distortion=distortion, critic_hidden=32, **SMALL), device="cpu"
    )
    for i in range(2):
        out = agent.update(_batch(16, seed=i))
    assert torch.isfinite(out["actor_loss"])


# --- DDPG ------------------------------------------------------------------------------------------


def test_q_td_target_terminal_and_twin_minimum():
    torch.manual_seed(0)
    q1, q2, actor = ScalarCritic(2, 1, (16,)), ScalarCritic(2, 1, (16,)), Actor(2, 1, (16,))
    batch = _batch(8)
    y = q_td_target([q1, q2], actor, batch, gamma=0.9)
    next_a = actor(batch.next_obs)
    expected = batch.rew + 0.9 * (1 - batch.done) * torch.minimum(
        q1(batch.next_obs, next_a), q2(batch.next_obs, next_a)
    )
    torch.testing.assert_close(y, expected.detach())
    assert y.shape == (8,) and not y.requires_grad


def test_q_losses_decrease_and_actor_climbs_critic():
    torch.manual_seed(0)
    critic, actor = ScalarCritic(2, 1, (32,)), Actor(2, 1, (32,))
    batch = _batch(32)
    target = q_td_target([make_target(critic)], make_target(actor), batch, 0.99)
    opt = torch.optim.Adam(critic.parameters(), lr=1e-2)
    first = q_critic_loss(critic, batch, target).item()
    for _ in range(200):
        loss = q_critic_loss(critic, batch, target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.2 * first
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-2)
    start = q_actor_loss(actor, critic, batch.obs).item()
    for _ in range(50):
        loss = q_actor_loss(actor, critic, batch.obs)
        actor_opt.zero_grad()
        loss.backward()
        actor_opt.step()
    assert loss.item() < start


@pytest.mark.parametrize("td3", [False, True])
def test_ddpg_update_runs_and_respects_delay(td3):
    cfg = DDPGConfig(td3=td3, critic_hidden=(32,), **SMALL)
    agent = DDPG(2, 1, cfg, seed=0, device="cpu")
    assert len(agent.critics) == (2 if td3 else 1)
    out = agent.update(_batch(16))
    assert torch.isfinite(out["critic_loss"]) and (("actor_loss" in out) is (not td3))
    out = agent.update(_batch(16))
    assert "actor_loss" in out
    assert agent.value(np.zeros((2, 2), np.float32)).shape == (2,)
    b = DDPG(2, 1, cfg, seed=9, device="cpu")
    b.load_state_dict(copy.deepcopy(agent.state_dict()))
    assert agent.update(_batch(16, 3)) == b.update(_batch(16, 3))


def test_straight_through_actor_gradient():
    torch.manual_seed(0)
    actor = Actor(2, 1, (8,))
    with torch.no_grad():
        actor.net[-1].bias.fill_(5.0)  # saturate: tanh'(5) ≈ 2e-4
    obs = torch.randn(4, 2)
    plain = actor_action(actor, obs, "tanh")
    st = actor_action(actor, obs, "straight_through")
    torch.testing.assert_close(st, plain)  # same forward value
    # loss −a pushes the pre-activation up, beyond the bound: blocked; loss +a pulls it back: full
    (-st.sum()).backward()
    assert actor.net[-1].bias.grad.abs().item() == 0.0
    actor.zero_grad()
    st = actor_action(actor, obs, "straight_through")
    st.sum().backward()
    torch.testing.assert_close(actor.net[-1].bias.grad, torch.tensor([4.0]))
    actor.zero_grad()
    actor(obs).sum().backward()  # the plain tanh gradient has all but vanished
    assert actor.net[-1].bias.grad.abs().item() < 4.0 * 1e-2
    with pytest.raises(ValueError, match="straight_through"):
        actor_action(actor, obs, "sigmoid")


# --- the action search ---------------------------------------------------------------------------


def test_candidate_values_equal_the_critic_on_every_pair():
    torch.manual_seed(0)
    critic = IQNCritic(2, 1, hidden=16, feature_dim=8)
    obs, cands, levels = torch.randn(5, 2), torch.rand(7, 1) * 2 - 1, torch.rand(1, 4)
    z = candidate_values(critic, obs, cands, levels)  # (5, 7, 4)
    assert z.shape == (5, 7, 4)
    for m in range(7):
        ref = critic(obs, cands[m].expand(5, 1), levels.expand(5, -1))  # (5, 4)
        torch.testing.assert_close(z[:, m], ref, rtol=1e-5, atol=1e-6)


def test_candidate_actions_are_one_per_slice_of_the_action_box():
    gen = torch.Generator().manual_seed(0)
    cands = candidate_actions(16, 1, gen)
    assert cands.shape == (16, 1)
    slices = torch.floor((cands[:, 0] + 1.0) / 2.0 * 16).long()
    assert torch.equal(slices, torch.arange(16))
    with pytest.raises(ValueError, match="positive"):
        candidate_actions(0, 1, gen)


def test_search_actions_pick_the_best_candidate_and_keep_ties_with_the_actor():
    torch.manual_seed(1)
    critic = IQNCritic(2, 1, hidden=16, feature_dim=8)
    levels = risk_levels(Distortion("cvar", alpha=0.1), 8)
    obs, center = torch.randn(6, 2), torch.rand(6, 1) * 2 - 1
    cands = candidate_actions(9, 1, torch.Generator().manual_seed(2))
    best = search_actions(critic, obs, center, cands, levels)
    for b in range(6):
        options = torch.cat([center[b : b + 1], cands])  # (10, 1)
        scores = critic(obs[b].expand(10, 2), options, levels.expand(10, -1)).mean(dim=1)
        torch.testing.assert_close(best[b], options[scores.argmax()])
    # a candidate set that only repeats the actor's action leaves it unchanged
    same = search_actions(critic, obs[:1], center[:1], center[:1].expand(4, 1), levels)
    assert torch.equal(same, center[:1])


def test_risk_levels_are_the_midpoints_of_the_cvar_tail():
    levels = risk_levels(Distortion("cvar", alpha=0.2), 4)
    torch.testing.assert_close(levels, torch.tensor([[0.025, 0.075, 0.125, 0.175]]))


def test_search_actor_loss_pulls_a_saturated_actor_straight_through_tanh():
    torch.manual_seed(0)
    actor = Actor(2, 1, (8,))
    obs = torch.randn(4, 2)
    pre = actor.net(obs).detach().requires_grad_(True)
    best = torch.zeros(4, 1)
    search_actor_loss(actor, obs, best, pre=pre).backward()
    mu = torch.tanh(pre.detach())
    torch.testing.assert_close(pre.grad, (mu - best) / 4)  # d/dpre of ½·mean(μ − a*)², no tanh'
    with torch.no_grad():
        actor.net[-1].bias.fill_(5.0)  # saturate: μ ≈ 1 everywhere
    actor.zero_grad()
    search_actor_loss(actor, obs, best).backward()
    assert actor.net[-1].bias.grad.abs().item() > 0.5  # plain tanh would give ≈ 1e-4


def test_ddacvar_update_with_the_action_search():
    cfg = DDACVaROptionsConfig(alpha=0.1, search_candidates=8, critic_hidden=32, **SMALL)
    a = DDACVaROptions(2, 1, cfg, seed=3, device="cpu")
    b = DDACVaROptions(2, 1, cfg, seed=3, device="cpu")
    batch = _batch(32)
    out = [a.update(batch) for _ in range(4)]
    assert "search_loss" in out[1] and torch.isfinite(out[1]["search_loss"])
    assert "search_loss" not in out[0]  # the actor steps every policy_delay updates
    assert [b.update(batch) for _ in range(4)] == out  # seeded: identical
    plain = DDACVaR(2, 1, DDACVaRConfig(alpha=0.1, critic_hidden=32, **SMALL), seed=3, device="cpu")
    assert "search_loss" not in plain.update(batch) | plain.update(batch)


def test_the_searched_target_action_is_not_smoothed():
    """With the search the critic's target action is the searched one, so TD3's target smoothing
    settings leave the updates exactly as they are (and without it they do not)."""
    batch = _batch(32)

    def losses(search: int, noise: float) -> list[dict]:
        cfg = DDACVaROptionsConfig(
            alpha=0.1, search_candidates=search, target_noise=noise, critic_hidden=32, **SMALL
        )
        agent = DDACVaROptions(2, 1, cfg, seed=5, device="cpu")
        return [agent.update(batch) for _ in range(4)]

    assert losses(8, 0.0) == losses(8, 0.3)
    assert losses(0, 0.0) != losses(0, 0.3)


def test_search_config_validation():
    with pytest.raises(ValueError, match="search_candidates"):
        DDACVaROptionsConfig(search_candidates=-1)
    with pytest.raises(ValueError, match="search_candidates"):
        DDACVaROptionsConfig(search_candidates=2.5)
    with pytest.raises(ValueError, match="search_weight"):
        DDACVaROptionsConfig(search_candidates=4, search_weight=-0.1)
    with pytest.raises(ValueError, match="actor_gradient"):
        DDACVaROptionsConfig(actor_gradient="sigmoid")
    with pytest.raises(TypeError):  # the thesis's config has no options
        DDACVaRConfig(search_candidates=4)


def test_action_quantiles_are_the_critic_at_the_given_actions_in_return_units():
    cfg = DDACVaRConfig(alpha=0.1, critic_hidden=32, reward_scale=0.01, **SMALL)
    agent = DDACVaR(2, 1, cfg, seed=0, device="cpu")
    obs = np.array([[0.0, 0.0], [1.0, 0.9], [1.5, 1.2]], dtype=np.float32)
    act = np.array([[-1.0], [0.0], [0.7]], dtype=np.float32)
    taus = np.array([0.05, 0.5, 0.95], dtype=np.float32)
    got = agent.action_quantiles(obs, act, taus)
    with torch.no_grad():
        manual = agent.critic(
            torch.as_tensor(obs), torch.as_tensor(act), torch.as_tensor(taus).expand(3, -1)
        )
    assert got.shape == (3, 3)
    np.testing.assert_allclose(got, manual.numpy() / 0.01, rtol=1e-6)
    # without actions it is the critic at the actor's own action
    np.testing.assert_allclose(agent.action_quantiles(obs, None, taus), agent.quantiles(obs, taus))


# --- the thesis's update, this project's options and the factory ---------------------------------


def test_the_thesis_update_reads_on_one_screen_and_knows_no_option():
    source = inspect.getsource(DDACVaR.update)
    assert len(source.splitlines()) <= 50
    for word in ("static", "search", "nested", "straight", "threshold", "if c."):
        assert word not in source, word


def test_options_at_their_defaults_are_the_thesis_agent_bit_for_bit():
    cfg = DDACVaRConfig(alpha=0.1, critic_hidden=32, reward_scale=0.01, **SMALL)
    thesis = DDACVaR(2, 1, cfg, seed=7, device="cpu")
    opts = DDACVaROptions(2, 1, DDACVaROptionsConfig(**vars(cfg)), seed=7, device="cpu")
    for i in range(4):
        batch = _batch(32, seed=i)
        assert thesis.update(batch) == opts.update(batch)
    for p, q in zip(thesis.critic.parameters(), opts.critic.parameters(), strict=True):
        assert torch.equal(p, q)


def test_ddacvar_config_picks_the_class_the_settings_need():
    base = DDACVaRConfig(reward_scale=0.01)
    assert type(ddacvar_config(base)) is DDACVaRConfig and ddacvar_config(base) == base
    nested = ddacvar_config(base, target="nested")
    assert type(nested) is DDACVaROptionsConfig and nested.reward_scale == 0.01
    cruise = ddacvar_config(base, search_candidates=16, critic_features=64)
    assert type(cruise) is DDACVaROptionsConfig and cruise.critic_features == 64
    static = ddacvar_config(base, objective="static", threshold_init=5.0)
    assert type(static) is StaticCVaRConfig and static.threshold_init == 5.0
    assert type(ddacvar_config(nested, target="distribution")) is DDACVaRConfig
    with pytest.raises(ValueError, match="static objective"):
        ddacvar_config(base, threshold_low=-50.0)  # a static setting without the static objective
    with pytest.raises(ValueError, match="distribution target"):
        ddacvar_config(base, objective="static", target="nested")
    with pytest.raises(ValueError, match="objective"):
        ddacvar_config(objective="dynamic")
    with pytest.raises(ValueError, match="no setting"):
        ddacvar_config(base, searches=3)
    assert {"search_candidates", "threshold_low", "kappa"} <= set(config_fields(DDACVaRConfig))
    assert set(config_fields(DDPGConfig)) == {
        f.name for f in DDPGConfig.__dataclass_fields__.values()
    }


def test_build_agent_makes_the_agent_each_config_asks_for():
    small = {"critic_hidden": 32, **SMALL}
    cases = [
        (DDACVaRConfig(**small), DDACVaR),
        (DDACVaROptionsConfig(search_candidates=4, **small), DDACVaROptions),
        (StaticCVaRConfig(alpha=0.1, **small), StaticCVaR),
        (DDPGConfig(critic_hidden=(32,), **SMALL), DDPG),
        (ODDACVaRConfig(vae_hidden=(16, 16), **small), ODDACVaR),
    ]
    for config, cls in cases:
        assert type(build_agent(config, 2, 1, seed=0, device="cpu")) is cls
    with pytest.raises(ValueError, match="no agent"):
        build_agent({"alpha": 0.1}, 2, 1)


def test_options_configs_keep_the_run_hashes_of_the_single_config_they_replace():
    """Before the split every option was a field of one config; a config without an option's field
    hashes (and is stored and loaded back) as that config did with the option at its default."""
    old_fields = {
        "target": "distribution", "search_candidates": 0, "search_weight": 1.0,
        "actor_gradient": "tanh", "objective": "thesis", "threshold_low": -100.0,
        "threshold_high": 300.0, "threshold_init": 0.0, "threshold_update": True,
    }  # fmt: skip
    thesis = DDACVaRConfig(alpha=0.1, reward_scale=0.01)
    old_layout = {**canonical_config(thesis), **old_fields}
    assert config_hash(thesis) == config_hash(old_layout)
    for config, changes in [
        (ddacvar_config(thesis, target="nested"), {"target": "nested"}),
        (ddacvar_config(thesis, search_candidates=16, critic_features=64),
         {"search_candidates": 16, "critic_features": 64}),
        (ddacvar_config(thesis, objective="static"), {"objective": "static"}),
    ]:  # fmt: skip
        old = {**old_layout, **changes}
        assert config_hash(config) == config_hash(old) and flat_settings(config) == old
        assert config_from_data(DDACVaRConfig, old) == config  # a config file written before
        assert config_from_data(DDACVaRConfig, canonical_config(config)) == config  # and after


# --- pinned against the code before the options moved out of DDACVaR ----------------------------

#: Two updates of each agent on the batches of :func:`_pinned_run`, recorded with the single
#: DDACVaR class that dispatched over the options (before they moved into agents of their own):
#: the losses of both updates and float64 sums of the networks' parameters afterwards. On the
#: machine that recorded them the new agents reproduce them bit for bit; the tolerance only allows
#: for another CPU's rounding in matrix products.
PINNED = {
    "thesis": {'critic_loss': 11.255712509155273, 'actor_loss': -0.013385755941271782, 'critic_loss_0': 11.24096965789795, 'actor_sum': 11.870516189395858, 'critic_sum': 6.193324168852996, 'critic_targ_sum': 6.221256553719286},
    "nested": {'critic_loss': 11.279552459716797, 'actor_loss': -0.013420081697404385, 'critic_loss_0': 11.237271308898926, 'actor_sum': 11.870514777045173, 'critic_sum': 6.190162338112714, 'critic_targ_sum': 6.22124073721352},
    "search": {'critic_loss': 11.3358736038208, 'search_loss': 0.30471304059028625, 'actor_loss': 0.29128745198249817, 'critic_loss_0': 11.23964786529541, 'actor_sum': 11.871515914594056, 'critic_sum': 6.221116664353758, 'critic_targ_sum': 6.221395529340953},
    "cruise": {'critic_loss': 11.115241050720215, 'search_loss': 0.46456608176231384, 'actor_loss': 0.3582368493080139, 'critic_loss_0': 11.057371139526367, 'actor_sum': 11.86719964142685, 'critic_sum': 3.5886657795090287, 'critic_targ_sum': 3.7259827881844103},
    "static": {'critic_loss': 10.939492225646973, 'actor_loss': 0.9375852346420288, 'critic_loss_0': 11.0571928024292, 'actor_sum': 10.589613890246255, 'critic_sum': 2.9856968329986557, 'critic_targ_sum': 2.9748003182321554},
    "static_search": {'critic_loss': 10.381549835205078, 'search_loss': 0.15616093575954437, 'actor_loss': 1.0116971731185913, 'critic_loss_0': 11.049790382385254, 'actor_sum': 10.588242740312126, 'critic_sum': 2.9840939026908018, 'critic_targ_sum': 2.974792354609235},
}  # fmt: skip
PINNED_SETTINGS = {
    "thesis": ({}, DDACVaR),
    "nested": ({"target": "nested", "actor_gradient": "straight_through"}, DDACVaROptions),
    "search": ({"search_candidates": 8}, DDACVaROptions),
    "cruise": ({"alpha": 1.0, "search_candidates": 16, "critic_features": 64}, DDACVaROptions),
    "static": ({"objective": "static"}, StaticCVaR),
    "static_search": ({"objective": "static", "search_candidates": 8}, StaticCVaR),
}


def _pinned_batch(seed: int) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch.from_arrays(
        rng.normal(size=(32, 2)), rng.uniform(-1, 1, size=(32, 1)),
        rng.choice([-10.0, -30.0, 260.0], size=32), rng.normal(size=(32, 2)),
        (rng.random(32) < 0.3).astype(float),
    )  # fmt: skip


@pytest.mark.parametrize("name", sorted(PINNED))
def test_each_agent_reproduces_the_single_class_it_replaces(name):
    settings, cls = PINNED_SETTINGS[name]
    base = DDACVaRConfig(alpha=0.1, reward_scale=0.01, actor_hidden=(32, 32), critic_hidden=32)
    agent = build_agent(ddacvar_config(base, **settings), 2, 1, seed=4, device="cpu")
    assert type(agent) is cls
    out = [agent.update(_pinned_batch(i)) for i in range(2)]
    got = {k: float(v) for k, v in out[1].items()}
    got["critic_loss_0"] = float(out[0]["critic_loss"])
    for key, net in (
        ("actor_sum", "actor"),
        ("critic_sum", "critic"),
        ("critic_targ_sum", "critic_targ"),
    ):
        got[key] = float(sum(p.detach().double().sum() for p in getattr(agent, net).parameters()))
    assert got.keys() == PINNED[name].keys()
    for key, want in PINNED[name].items():
        assert got[key] == pytest.approx(want, rel=1e-6, abs=1e-9), key
