"""O-DDACVaR: the VAE, its loss and KL, the perturbation actor, the behaviour-constrained targets,
the update schedule, the VAE's freezing rule and checkpoints, on hand-made batches."""

import copy

import numpy as np
import pytest
import torch

from thesis_rl.agents.offline import (
    ODDACVaR,
    ODDACVaRConfig,
    VAEStopper,
    behaviour_target_action,
    gaussian_kl,
    perturbation_actor_loss,
    vae_loss,
)
from thesis_rl.nets import VAE, IQNCritic, PerturbationActor
from thesis_rl.replay import Batch

torch.set_num_threads(1)

OBS, ACT = 5, 3
SMALL = {"vae_hidden": (32, 32), "actor_hidden": (32, 32), "critic_hidden": 32}


def _batch(b: int = 16, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch.from_arrays(
        rng.normal(size=(b, OBS)),
        rng.uniform(-1, 1, size=(b, ACT)),
        rng.normal(size=b),
        rng.normal(size=(b, OBS)),
        (rng.random(b) < 0.2).astype(float),
    )


def _params(net):
    return [p.detach().clone() for p in net.parameters()]


def _same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


# --- the VAE ---------------------------------------------------------------------------------------


def test_gaussian_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(64, 4, generator=g) * 2
    log_std = torch.randn(64, 4, generator=g)
    q = torch.distributions.Normal(mean, log_std.exp())
    p = torch.distributions.Normal(torch.zeros_like(mean), torch.ones_like(mean))
    torch.testing.assert_close(gaussian_kl(mean, log_std), torch.distributions.kl_divergence(q, p))
    assert torch.all(gaussian_kl(torch.zeros(3), torch.zeros(3)) == 0)  # the prior itself


def test_vae_shapes_latent_size_and_log_std_clamp():
    torch.manual_seed(0)
    vae = VAE(OBS, ACT, hidden=(16, 16))
    assert vae.latent_dim == 2 * ACT  # BCQ's latent size
    obs, act = torch.randn(8, OBS), torch.rand(8, ACT) * 2 - 1
    with torch.no_grad():
        vae.log_std.bias.fill_(50.0)  # far above the clamp
        _, log_std = vae.encode(obs, act)
    assert torch.all(log_std == 15.0)
    recon, mean, log_std = vae(obs, act)
    assert recon.shape == (8, ACT) and mean.shape == log_std.shape == (8, 2 * ACT)


def test_decode_draws_clipped_latents_and_its_mode_is_z_zero():
    torch.manual_seed(0)
    vae = VAE(OBS, ACT, hidden=(16, 16))
    obs = torch.randn(256, OBS)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    sampled = vae.decode(obs, generator=g1)
    z = torch.randn(256, 2 * ACT, generator=g2).clamp(-0.5, 0.5)
    torch.testing.assert_close(sampled, vae.decode(obs, z))
    torch.testing.assert_close(vae.decode_mode(obs), vae.decode(obs, torch.zeros(256, 2 * ACT)))
    assert sampled.abs().max() <= 1.0


def test_vae_loss_is_mse_plus_half_kl_of_the_same_draw():
    torch.manual_seed(0)
    vae = VAE(OBS, ACT, hidden=(16, 16))
    b = _batch(32)
    loss, recon_loss, kl = vae_loss(vae, b.obs, b.act, 0.5, torch.Generator().manual_seed(1))
    recon, mean, log_std = vae(b.obs, b.act, torch.Generator().manual_seed(1))
    torch.testing.assert_close(recon_loss, ((recon - b.act) ** 2).mean())
    torch.testing.assert_close(kl, gaussian_kl(mean, log_std).mean())
    torch.testing.assert_close(loss, recon_loss + 0.5 * kl)


def test_vae_learns_a_state_dependent_action():
    """A deterministic behaviour a = tanh(W x): after training, the decoder's proposals match it."""
    torch.manual_seed(0)
    vae = VAE(OBS, ACT, hidden=(64, 64))
    opt = torch.optim.Adam(vae.parameters(), lr=3e-3)
    w = torch.randn(OBS, ACT)
    g = torch.Generator().manual_seed(0)
    for _ in range(400):
        obs = torch.randn(128, OBS, generator=g)
        loss, _, _ = vae_loss(vae, obs, torch.tanh(obs @ w), 0.5, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    obs = torch.randn(512, OBS, generator=g)
    with torch.no_grad():
        err = (vae.decode_mode(obs) - torch.tanh(obs @ w)).abs().mean().item()
    assert err < 0.1, f"decoded actions are off by {err:.3f} on average"


# --- the perturbation actor and the targets --------------------------------------------------------


def test_perturbation_stays_within_lambda_and_the_action_box():
    torch.manual_seed(0)
    actor = PerturbationActor(OBS, ACT, (16,), perturbation=0.3)
    with torch.no_grad():
        actor.net[-1].bias.fill_(10.0)  # saturate the perturbation at +λ
    obs, proposed = torch.randn(100, OBS), torch.rand(100, ACT) * 2 - 1
    act = actor(obs, proposed)
    assert act.abs().max() <= 1.0
    torch.testing.assert_close(act, (proposed + 0.3).clamp(-1, 1), atol=1e-5, rtol=0)
    identity = PerturbationActor(OBS, ACT, (16,), perturbation=0.0)
    torch.testing.assert_close(identity(obs, proposed), proposed)
    with pytest.raises(ValueError, match="perturbation"):
        PerturbationActor(OBS, ACT, perturbation=-0.1)


def test_target_action_perturbs_a_vae_proposal_of_the_next_state():
    torch.manual_seed(0)
    vae, actor = VAE(OBS, ACT, hidden=(16, 16)), PerturbationActor(OBS, ACT, (16,))
    next_obs = torch.randn(10, OBS)
    got = behaviour_target_action(actor, vae, next_obs, torch.Generator().manual_seed(5))
    proposal = vae.decode(next_obs, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(got, actor(next_obs, proposal))
    assert not got.requires_grad


def test_perturbation_actor_loss_is_minus_the_tail_mean_and_trains_only_the_actor():
    torch.manual_seed(0)
    vae, actor = VAE(OBS, ACT, hidden=(16, 16)), PerturbationActor(OBS, ACT, (16,))
    critic = IQNCritic(OBS, ACT, hidden=16)
    obs, taus = torch.randn(12, OBS), torch.rand(12, 4) * 0.1
    loss = perturbation_actor_loss(actor, critic, vae, obs, taus, torch.Generator().manual_seed(2))
    proposal = vae.decode(obs, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(loss, -critic(obs, actor(obs, proposal), taus).mean())
    loss.backward()
    assert all(p.grad is not None for p in actor.parameters())
    assert all(p.grad is None for p in vae.parameters())


# --- the agent ---------------------------------------------------------------------------------------


def test_update_schedule_trains_vae_critic_and_every_second_step_the_actor():
    agent = ODDACVaR(OBS, ACT, ODDACVaRConfig(alpha=0.1, **SMALL), seed=0, device="cpu")
    vae0, actor0, targ0 = _params(agent.vae), _params(agent.actor), _params(agent.actor_targ)
    out = agent.update(_batch())
    assert {"vae_loss", "recon_loss", "kl", "critic_loss"} <= set(out) and "actor_loss" not in out
    assert not _same(vae0, _params(agent.vae)) and _same(actor0, _params(agent.actor))
    out = agent.update(_batch(seed=1))
    assert "actor_loss" in out and np.isfinite(list(out.values())).all()
    assert not _same(actor0, _params(agent.actor)) and not _same(targ0, _params(agent.actor_targ))


def test_a_frozen_or_pretrained_vae_does_not_move():
    agent = ODDACVaR(OBS, ACT, ODDACVaRConfig(**SMALL), seed=0, device="cpu")
    agent.freeze_vae()
    vae0 = _params(agent.vae)
    out = agent.update(_batch())
    assert "vae_loss" not in out and _same(vae0, _params(agent.vae))
    pre = ODDACVaR(OBS, ACT, ODDACVaRConfig(vae_pretrain_updates=5, **SMALL), seed=0, device="cpu")
    assert not pre.vae_trainable
    vae0 = _params(pre.vae)
    pre.update(_batch())
    assert _same(vae0, _params(pre.vae))
    pre.update_vae(_batch())  # the loop's pretraining step still trains it
    assert not _same(vae0, _params(pre.vae)) and pre.n_vae_updates == 1


def test_vae_stopper_freezes_after_patience_settled_windows():
    stopper = VAEStopper(start=10, every=2, window=3, tol=0.03, patience=2)
    fired = [n for n in range(1, 40) if stopper.observe(n, 1.0)]
    # records at n = 12, 14, 16, …; the window is full at 16 (first settled), patience 2 → 18
    assert fired[0] == 18
    noisy = VAEStopper(start=0, every=1, window=3, tol=0.03, patience=1)
    assert not any(noisy.observe(n, float(n % 2)) for n in range(1, 50))
    state = stopper.state_dict()
    again = VAEStopper(start=10, every=2, window=3, tol=0.03, patience=2)
    again.load_state_dict(state)
    assert again.count == stopper.count and again.history == stopper.history


def test_same_seed_same_updates_and_checkpoint_round_trip_continues_identically():
    cfg = ODDACVaRConfig(alpha=0.1, **SMALL)
    a = ODDACVaR(OBS, ACT, cfg, seed=3, device="cpu")
    b = ODDACVaR(OBS, ACT, cfg, seed=3, device="cpu")
    for i in range(3):
        assert a.update(_batch(seed=i)) == b.update(_batch(seed=i))
    state = copy.deepcopy(a.state_dict())  # as if saved and loaded: no tensor is shared
    c = ODDACVaR(OBS, ACT, cfg, seed=99, device="cpu")
    c.load_state_dict(state)
    for i in range(3, 6):
        assert a.update(_batch(seed=i)) == c.update(_batch(seed=i))
    for name in ("actor", "critic", "vae", "actor_targ", "critic_targ"):
        assert _same(_params(getattr(a, name)), _params(getattr(c, name)))
    frozen = ODDACVaR(OBS, ACT, cfg, seed=3, device="cpu")
    frozen.freeze_vae()
    restored = ODDACVaR(OBS, ACT, cfg, seed=3, device="cpu")
    restored.load_state_dict(frozen.state_dict())
    assert not restored.vae_trainable


def test_act_is_deterministic_bounded_and_quantiles_are_the_critic_at_the_policy():
    agent = ODDACVaR(OBS, ACT, ODDACVaRConfig(reward_scale=0.5, **SMALL), seed=0, device="cpu")
    obs = np.random.default_rng(0).normal(size=(7, OBS)).astype(np.float32)
    act = agent.act(obs)
    assert act.shape == (7, ACT) and np.abs(act).max() <= 1.0
    np.testing.assert_array_equal(act, agent.act(obs))
    taus = np.array([0.1, 0.5, 0.9], np.float32)
    z = agent.quantiles(obs, taus)
    obs_t = torch.as_tensor(obs)
    with torch.no_grad():
        want = agent.critic(obs_t, torch.as_tensor(act), torch.as_tensor(taus).expand(7, -1))
    np.testing.assert_allclose(z, want.numpy() / 0.5, rtol=1e-6)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"alpha": 0.0}, "alpha"),
        ({"perturbation": 3.0}, "perturbation"),
        ({"vae_pretrain_updates": -1}, "vae_pretrain_updates"),
        ({"distortion": "median"}, "distortion"),
        ({"eta": 0.5}, "eta"),
        ({"batch_size": 0}, "batch_size"),
    ],
)
def test_config_validation(bad, match):
    with pytest.raises(ValueError, match=match):
        ODDACVaRConfig(**bad)
