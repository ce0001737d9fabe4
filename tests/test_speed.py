"""The optimised kernels of thesis_rl.speed against the plain formulas they compute.

At the agents' shapes the optimised update computes bit for bit what the formulas compute, so the
comparisons are exact (``torch.equal``); where a shape sends elements through a kernel's scalar tail
(sizes that are not a multiple of the CPU's vector width) they agree to float rounding.
"""

import copy
import inspect
import platform

import numpy as np
import pytest
import torch
from torch import nn

from thesis_rl import speed
from thesis_rl.agents import DDPG, DDACVaRConfig, DDPGConfig, build_agent, ddacvar_config
from thesis_rl.agents.common import (
    first_nonfinite,
    loss_floats,
    make_adam,
    make_target,
    noise_free_action,
    soft_update,
)
from thesis_rl.car.evaluate import evaluate_policy
from thesis_rl.envs.car import car_params
from thesis_rl.nets import Actor, IQNCritic, IQNHead
from thesis_rl.quantile import huber, pinball_loss, quantile_td_loss
from thesis_rl.replay import Batch
from thesis_rl.speed import (
    IQNHeadFunction,
    LeanAdam,
    QuantileHuberTD,
    flat_parameters,
    flatten_parameters,
    keep_freed_memory,
)

torch.set_num_threads(1)

SMALL = {"actor_hidden": (32, 32), "critic_hidden": 32}


def _batch(b: int, obs_dim: int = 2, act_dim: int = 1, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch.from_arrays(
        rng.normal(size=(b, obs_dim)),
        rng.uniform(-1, 1, size=(b, act_dim)),
        rng.choice([-10.0, -30.0, 260.0], size=b),
        rng.normal(size=(b, obs_dim)),
        (rng.random(b) < 0.2).astype(float),
    )


def _states_equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_states_equal(a[k], b[k]) for k in a)
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_states_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_reference_mode_nests_and_restores():
    assert not speed.use_reference()
    with speed.reference():
        assert speed.use_reference()
        with speed.reference(False):
            assert not speed.use_reference()
        assert speed.use_reference()
    assert not speed.use_reference()


def test_every_marked_formula_has_its_kernel_and_shows_only_the_formula():
    marked = {
        "huber": huber, "quantile_td_loss": quantile_td_loss, "IQNHead.forward": IQNHead.forward,
        "IQNCritic.features": IQNCritic.features, "soft_update": soft_update,
        "make_target": make_target, "make_adam": make_adam, "noise_free_action": noise_free_action,
    }  # fmt: skip
    assert set(speed.KERNELS) == set(marked)
    for name, fn in marked.items():
        assert fn.formula.__qualname__ == name
        source = inspect.getsource(fn)  # what show_source displays: the formula, nothing else
        assert "speed.optimised" in source
        for word in ("use_reference", "Function.apply", "flat_parameters", "LeanAdam"):
            assert word not in source, (name, word)
    with pytest.raises(KeyError, match="no optimised kernel"):

        @speed.optimised
        def not_registered():
            pass


# --- the quantile-Huber TD loss ------------------------------------------------------------------


def _loss_and_grad(pred, target, taus, kappa, reference):
    pred = pred.clone().requires_grad_(True)
    with speed.reference(reference):
        loss = quantile_td_loss(pred, target, taus, kappa)
        (grad,) = torch.autograd.grad(loss, pred)
    return loss, grad


@pytest.mark.parametrize("n_prime", [32, 1])
@pytest.mark.parametrize("kappa", [1.0, 0.01, 5.0])
@pytest.mark.parametrize("scale", [0.01, 1.0, 100.0])
def test_fused_quantile_td_loss_is_the_reference_bit_for_bit(n_prime, kappa, scale):
    gen = torch.Generator().manual_seed(0)
    pred = torch.randn(128, 32, generator=gen) * scale  # (B, N): the agents' shapes
    target = torch.randn(128, n_prime, generator=gen) * scale
    target[0, 0] = pred[0, 0]  # an exact tie, u = 0
    target[1, 0] = pred[1, 0] + kappa  # u = κ, where the Huber loss turns linear
    target[2, 0] = pred[2, 0] - kappa
    taus = torch.rand(128, 32, generator=gen)
    loss, grad = _loss_and_grad(pred, target, taus, kappa, reference=False)
    ref_loss, ref_grad = _loss_and_grad(pred, target, taus, kappa, reference=True)
    assert torch.equal(loss, ref_loss) and torch.equal(grad, ref_grad)


def test_fused_quantile_td_loss_at_odd_shapes_agrees_to_rounding():
    gen = torch.Generator().manual_seed(1)
    pred, target = torch.randn(5, 3, generator=gen), torch.randn(5, 7, generator=gen)
    taus = torch.rand(5, 3, generator=gen)
    loss, grad = _loss_and_grad(pred, target, taus, 0.3, reference=False)
    ref_loss, ref_grad = _loss_and_grad(pred, target, taus, 0.3, reference=True)
    torch.testing.assert_close(loss, ref_loss, rtol=1e-6, atol=0)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-5, atol=1e-9)


def test_fused_quantile_td_loss_scales_an_upstream_gradient_and_falls_back():
    gen = torch.Generator().manual_seed(2)
    pred = torch.randn(8, 4, generator=gen, requires_grad=True)
    target, taus = torch.randn(8, 6, generator=gen), torch.rand(8, 4, generator=gen)
    (3.0 * QuantileHuberTD.apply(pred, target, taus, 1.0)).backward()
    with speed.reference():
        (ref,) = torch.autograd.grad(3.0 * quantile_td_loss(pred, target, taus), pred)
    torch.testing.assert_close(pred.grad, ref, rtol=1e-6, atol=1e-9)
    # κ = 0 is the pinball loss, computed by the formula
    pinball = pinball_loss(target.unsqueeze(1) - pred.unsqueeze(2), taus.unsqueeze(2))
    expected = pinball.mean(dim=2).sum(dim=1).mean()
    torch.testing.assert_close(quantile_td_loss(pred, target, taus, 0.0), expected)
    # levels that take a gradient go through the formula, differentiated by autograd
    taus_g = taus.clone().requires_grad_(True)
    quantile_td_loss(pred, target, taus_g).backward()
    assert taus_g.grad is not None
    with pytest.raises(ValueError, match="shape"):
        quantile_td_loss(pred, target, taus[:, :3])


@pytest.mark.parametrize("kappa", [0.01, 1.0, 5.0])
def test_fused_huber_is_the_formula_bit_for_bit(kappa):
    gen = torch.Generator().manual_seed(5)
    u = torch.randn(128 * 32 * 32 + 3, generator=gen) * 3 * kappa
    u[:3] = torch.tensor([kappa, -kappa, 0.0])  # where the two pieces meet, and zero
    u.requires_grad_(True)
    fast = huber(u, kappa)
    (fast_grad,) = torch.autograd.grad(fast.sum(), u)
    with speed.reference():
        plain = huber(u, kappa)
        (plain_grad,) = torch.autograd.grad(plain.sum(), u)
    assert torch.equal(fast, plain) and torch.equal(fast_grad, plain_grad)
    np.testing.assert_array_equal(huber(u.detach().numpy(), kappa), plain.detach().numpy())


# --- the IQN critic ------------------------------------------------------------------------------


def _critic_grads(critic, obs, act, taus, dz, reference: bool):
    critic.zero_grad()
    act = act.clone().requires_grad_(True)
    with speed.reference(reference):
        z = critic(obs, act, taus)  # (B, N)
        z.backward(dz)
    grads = [p.grad.clone() if p.grad is not None else None for p in critic.parameters()]
    return z.detach(), act.grad, grads


@pytest.mark.parametrize("frozen", [False, True])
def test_optimised_iqn_critic_is_the_reference_bit_for_bit(frozen):
    torch.manual_seed(0)
    critic = IQNCritic(2, 1)
    gen = torch.Generator().manual_seed(3)
    obs, act = torch.randn(128, 2, generator=gen), torch.rand(128, 1, generator=gen) * 2 - 1
    taus, dz = torch.rand(128, 8, generator=gen), torch.randn(128, 8, generator=gen)
    critic.requires_grad_(not frozen)  # frozen: the actor's loss, only ∂Z/∂a is needed
    fast = _critic_grads(critic, obs, act, taus, dz, reference=False)
    plain = _critic_grads(critic, obs, act, taus, dz, reference=True)
    assert torch.equal(fast[0], plain[0]) and torch.equal(fast[1], plain[1])
    for g_fast, g_plain in zip(fast[2], plain[2], strict=True):
        assert (g_fast is None and g_plain is None) if frozen else torch.equal(g_fast, g_plain)


def test_iqn_head_function_skips_the_weight_gradients_it_is_not_asked_for():
    torch.manual_seed(0)
    head = IQNCritic(2, 1, hidden=16).head
    psi = torch.rand(4, 16, requires_grad=True)
    head.requires_grad_(False)
    head(psi, torch.rand(4, 5)).sum().backward()
    assert psi.grad is not None and all(p.grad is None for p in head.parameters())
    args = (psi.detach(), torch.rand(4, 5), head.embed.freqs, *[p for p in head.parameters()])
    assert IQNHeadFunction.apply(*args).shape == (4, 5)


# --- optimisers and targets ----------------------------------------------------------------------


def test_lean_adam_steps_exactly_as_torch_adam_and_shares_its_state_dict():
    torch.manual_seed(0)
    net = IQNCritic(2, 1, hidden=16)
    twin = copy.deepcopy(net)
    plain = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    lean = LeanAdam(twin.parameters(), lr=1e-3, fused=True)
    gen = torch.Generator().manual_seed(4)
    for _ in range(6):
        for opt, model in ((plain, net), (lean, twin)):
            opt.zero_grad()
            model(torch.ones(3, 2), torch.zeros(3, 1), torch.full((3, 4), 0.5)).sum().backward()
        for p, q in zip(net.parameters(), twin.parameters(), strict=True):
            noise = torch.randn(p.shape, generator=gen)
            p.grad.add_(noise)
            q.grad.add_(noise)
        plain.step()
        lean.step()
    assert all(torch.equal(p, q) for p, q in zip(net.parameters(), twin.parameters(), strict=True))
    assert _states_equal(plain.state_dict(), lean.state_dict())
    other = torch.optim.Adam(copy.deepcopy(twin).parameters(), lr=1e-3, fused=True)
    other.load_state_dict(lean.state_dict())  # torch's Adam reads the lean one's state
    assert _states_equal(other.state_dict(), lean.state_dict())


def test_flat_parameters_and_soft_updates_are_exact():
    torch.manual_seed(0)
    net, target = Actor(2, 1, (7, 5)), Actor(2, 1, (7, 5))  # odd sizes: scalar tails
    before = [p.detach().clone() for p in net.parameters()]
    flat = flatten_parameters(net)
    assert flat.shape == (sum(p.numel() for p in net.parameters()),)
    assert all(torch.equal(p, q) for p, q in zip(net.parameters(), before, strict=True))
    assert flat_parameters(net) is flat and flat_parameters(target) is None
    assert flat_parameters(copy.deepcopy(net)) is None  # a copy has buffers of its own
    plain_target = copy.deepcopy(target)
    flatten_parameters(target)
    for polyak in (0.005, 0.3, 1.0):
        soft_update(net, target, polyak)  # one buffer each
        for p, q in zip(before, plain_target.parameters(), strict=True):
            q.data.mul_(1.0 - polyak).add_(p, alpha=polyak)  # the per-parameter reference
        assert all(
            torch.equal(p, q)
            for p, q in zip(target.parameters(), plain_target.parameters(), strict=True)
        )


def test_make_target_flattens_outside_reference_mode_only():
    net = Actor(2, 1, (8,))
    target = make_target(net)
    assert flat_parameters(net) is not None and flat_parameters(target) is not None
    assert all(not p.requires_grad for p in target.parameters())
    with speed.reference():
        plain = Actor(2, 1, (8,))
        plain_target = make_target(plain)
        assert isinstance(make_adam(plain.parameters(), 1e-3), torch.optim.Adam)
    assert flat_parameters(plain) is None and flat_parameters(plain_target) is None
    assert isinstance(make_adam(net.parameters(), 1e-3), LeanAdam)
    net.to(torch.float64)  # moved: no longer views of the buffer, soft updates go per parameter
    assert flat_parameters(net) is None


# --- whole updates -------------------------------------------------------------------------------


def _run(make, batches, reference: bool):
    with speed.reference(reference):
        agent = make()
        losses = [agent.update(b) for b in batches]
    return agent, losses


@pytest.mark.parametrize(
    "overrides",
    [
        {"alpha": 0.1, "reward_scale": 0.01},
        {"alpha": 1.0, "kappa": 0.01},
        {"alpha": 0.1, "search_candidates": 8},
        {"alpha": 0.1, "target": "nested", "actor_gradient": "straight_through"},
        {"alpha": 0.1, "objective": "static", "reward_scale": 0.01},
        {"alpha": 0.1, "objective": "static", "reward_scale": 0.01, "search_candidates": 8},
        {"alpha": 1.0, "search_candidates": 16, "critic_features": 64, "reward_scale": 0.01},
    ],
)
def test_optimised_ddacvar_update_is_the_reference_bit_for_bit(overrides):
    """The thesis's agent and each of this project's options (search, nested, straight-through,
    static with and without the search, the cruise)."""
    config = ddacvar_config(DDACVaRConfig(**SMALL), **overrides)
    batches = [_batch(128, seed=i) for i in range(6)]

    def make():
        return build_agent(config, 2, 1, seed=3, device="cpu")

    fast, fast_losses = _run(make, batches, reference=False)
    plain, plain_losses = _run(make, batches, reference=True)
    assert fast_losses[-1].keys() >= {"critic_loss", "actor_loss"}
    assert _states_equal(fast_losses, plain_losses)  # losses, step by step
    assert _states_equal(fast.state_dict(), plain.state_dict())  # nets, targets, Adam, generator
    again, again_losses = _run(make, batches, reference=False)
    assert _states_equal(again_losses, fast_losses)  # deterministic for a seed


def test_optimised_td3_update_is_the_reference_bit_for_bit():
    config = DDPGConfig(td3=True, batch_size=64, critic_hidden=(32, 32), actor_hidden=(32, 32))
    batches = [_batch(64, obs_dim=17, act_dim=6, seed=i) for i in range(4)]

    def make():
        return DDPG(17, 6, config, seed=0, device="cpu")

    fast, fast_losses = _run(make, batches, reference=False)
    plain, plain_losses = _run(make, batches, reference=True)
    assert _states_equal(fast_losses, plain_losses)
    assert _states_equal(fast.state_dict(), plain.state_dict())


@pytest.mark.parametrize("frozen_vae", [False, True])
def test_optimised_oddacvar_update_is_the_reference_bit_for_bit(frozen_vae):
    from thesis_rl.agents import ODDACVaR, ODDACVaRConfig

    config = ODDACVaRConfig(alpha=0.1, vae_hidden=(64, 64), **SMALL)
    batches = [_batch(128, obs_dim=17, act_dim=6, seed=i) for i in range(6)]

    def make():
        agent = ODDACVaR(17, 6, config, seed=2, device="cpu")
        if frozen_vae:
            agent.freeze_vae()
        return agent

    fast, fast_losses = _run(make, batches, reference=False)
    plain, plain_losses = _run(make, batches, reference=True)
    assert fast_losses[-1].keys() >= {"critic_loss", "actor_loss"}
    assert ("vae_loss" in fast_losses[0]) is not frozen_vae
    assert _states_equal(fast_losses, plain_losses)
    assert _states_equal(fast.state_dict(), plain.state_dict())


def test_checkpoints_move_between_the_two_implementations():
    config = DDACVaRConfig(**SMALL)
    batches = [_batch(128, seed=i) for i in range(3)]
    fast, _ = _run(lambda: build_agent(config, 2, 1, seed=0, device="cpu"), batches, False)
    with speed.reference():
        plain = build_agent(config, 2, 1, seed=9, device="cpu")
        plain.load_state_dict(copy.deepcopy(fast.state_dict()))
        plain_next = plain.update(_batch(128, seed=10))
    fast_next = fast.update(_batch(128, seed=10))
    assert _states_equal(fast_next, plain_next)
    assert _states_equal(fast.state_dict(), plain.state_dict())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_ddacvar_on_cuda_matches_its_reference():
    config = DDACVaRConfig(**SMALL, alpha=0.1)
    batches = [_batch(128, seed=i).to("cuda") for i in range(4)]

    def make():
        return build_agent(config, 2, 1, seed=0, device="cuda")

    fast, fast_losses = _run(make, batches, reference=False)
    plain, plain_losses = _run(make, batches, reference=True)
    for got, want in zip(fast_losses, plain_losses, strict=True):
        assert got.keys() == want.keys()
        for name in want:
            assert got[name].device.type == "cuda"
            torch.testing.assert_close(got[name], want[name], rtol=1e-4, atol=1e-6)
    for p, q in zip(fast.critic.parameters(), plain.critic.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)
    assert fast.act(np.zeros((3, 2), np.float32)).shape == (3, 1)


# --- the loop's helpers, settings and the evaluation ---------------------------------------------


def test_first_nonfinite_and_loss_floats():
    assert first_nonfinite({"a": torch.tensor(1.0), "b": 2.0}) is None
    assert first_nonfinite({"a": torch.tensor(1.0), "b": torch.tensor(float("nan"))})[0] == "b"
    name, value = first_nonfinite({"a": float("inf"), "b": torch.tensor(1.0)})
    assert name == "a" and value == float("inf")
    assert loss_floats({"a": torch.tensor(0.5), "b": None}) == {"a": 0.5, "b": None}


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_keep_freed_memory_applies_on_glibc():
    assert keep_freed_memory() is True


@pytest.mark.parametrize("rows", [1, 5])
def test_noise_free_action_by_layers_is_the_module_call(rows):
    torch.manual_seed(0)
    actor = Actor(17, 6, (400, 300))
    obs = np.random.default_rng(0).normal(size=(rows, 17))
    fast = noise_free_action(actor, obs, torch.device("cpu"))
    with speed.reference():
        plain = noise_free_action(actor, obs, torch.device("cpu"))
    assert fast.shape == (rows, 6)
    np.testing.assert_array_equal(fast, plain)


def test_fast_evaluation_returns_exactly_the_reference_results():
    torch.manual_seed(0)
    agent = build_agent(DDACVaRConfig(**SMALL), 2, 1, seed=0, device="cpu")
    params = car_params("draft", penalty_prob=0.2)
    fast = evaluate_policy(agent.act, params, 300, seed=5)
    with speed.reference():
        plain = evaluate_policy(agent.act, params, 300, seed=5)
    assert fast.keys() == plain.keys()
    for key in fast:
        np.testing.assert_array_equal(fast[key], plain[key])


def test_fast_evaluation_handles_distinct_states():
    class Policy:
        calls: list[int] = []

        def __call__(self, obs):
            self.calls.append(len(obs))
            return -np.tanh(obs[:, :1])  # (n, 1)

    from thesis_rl.car.evaluate import _distinct_rows

    policy = Policy()
    rows = _distinct_rows(policy)
    obs = np.array([[0.0, 0.0], [1.0, 0.5], [0.0, 0.0]], np.float32)
    np.testing.assert_array_equal(rows(obs), -np.tanh(obs[:, :1]))
    same = np.zeros((4, 2), np.float32)
    np.testing.assert_array_equal(rows(same), np.zeros((4, 1)))
    assert policy.calls == [2, 1]


def test_unused_parameter_is_skipped_like_torch_adam():
    net = nn.Linear(2, 2)
    unused = nn.Parameter(torch.ones(3))
    opt = LeanAdam([*net.parameters(), unused], lr=0.1)
    net(torch.ones(1, 2)).sum().backward()
    opt.step()  # torch's full step: the unused parameter has no gradient and stays
    assert torch.equal(unused, torch.ones(3))
