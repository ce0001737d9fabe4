"""Compiled updates: the DDACVaR update's two losses through ``torch.compile``, compiled once per process.

``torch.compile`` traces a function into one graph and generates fused code for its forward and
backward passes. For the Car's small networks over half of an eager update's time is operator
overhead and elementwise passes over (B·N, ·) tensors, which the compiler fuses; but compiling costs
20–25 s per process on a cold cache. A grid's worker process trains many runs of the same shapes, so this module
keeps the compiled functions at module level: the first run of a worker pays the compile, every later
run of that worker reuses it (the networks are the functions' arguments, not constants of the graph).

What is compiled is the arithmetic of :meth:`thesis_rl.agents.ddacvar.DDACVaR.update`, as its plain
formulas:

* the critic's loss, target included: y_j = s·r + γ(1 − d)·Z'(x', a'; τ'_j) with the smoothed
  target action a', and Σ_i mean_j ρ^κ_{τ_i}(y_j − Z(x, a; τ_i)) (thesis eq. 3.2–3.3);
* the actor's loss −mean_k Z(x, μ(x); τ_k) with the critic frozen (thesis eq. 3.12–3.13).

The random levels and the smoothing noise are drawn outside the graph, by the agent's generator in
the eager update's order, and Adam and the soft target updates run eagerly (already one fused pass
each). A compiled run therefore draws the same numbers as its eager twin; its arithmetic is fused and
reordered, so its floats differ in the last bits and the trajectories drift apart over a run. That is
why a compiled run is a run of its own (``CarRunConfig.compile`` is part of its hash) and eager stays
the bit-for-bit reference.

It is opt-in: on the 2-core machine this project was measured on, the update alone ran 1.4× faster
compiled, but whole runs only 1.04–1.09× and a ten-run grid not faster (``docs/throughput.md``).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable

import torch

from .agents.common import frozen, gradient_step, smoothed_target_action, soft_update
from .agents.ddacvar import DDACVaR, actor_taus, uniform_taus
from .draws import normal
from .nets import IQNCritic, IQNHead
from .quantile import quantile_td_loss
from .replay import Batch

#: The compiled functions of this process, by name: compiled once, reused by every later agent.
_COMPILED: dict[str, Callable] = {}
#: Seconds this process spent in its first calls of each compiled function (tracing and code
#: generation included), by name; read by the training loop for the run's summary.
COMPILE_SECONDS: dict[str, float] = {}


def critic_z(critic: IQNCritic, obs, act, taus) -> torch.Tensor:
    """Z(x, a; τ) (B, N) by the critic's plain formulas (the optimised kernels' hand-written
    backward passes would hide the arithmetic from the compiler)."""
    psi = IQNCritic.features.formula(critic, obs, act)  # (B, F)
    return IQNHead.forward.formula(critic.head, psi, taus)  # (B, N)


def critic_loss(
    critic, critic_targ, actor_targ, obs, act, rew, next_obs, done, taus, tau_primes, eps,
    gamma: float, noise_std: float, noise_clip: float, reward_scale: float, kappa: float,
):  # fmt: skip
    """The quantile-Huber TD loss of :func:`thesis_rl.agents.ddacvar.iqn_critic_loss` against the
    target of :func:`~thesis_rl.agents.ddacvar.iqn_td_target`, with the smoothing noise ``eps``
    (B, act_dim) of N(0, 1) drawn by the caller (None: no smoothing)."""
    with torch.no_grad():
        std = noise_std if eps is not None else 0.0
        next_act = smoothed_target_action(actor_targ, next_obs, std, noise_clip, unit_noise=eps)
        next_z = critic_z(critic_targ, next_obs, next_act, tau_primes)  # (B, N')
        target = (reward_scale * rew).unsqueeze(-1) + gamma * (1.0 - done).unsqueeze(-1) * next_z
    pred = critic_z(critic, obs, act, taus)  # (B, N)
    return quantile_td_loss.formula(pred, target, taus, kappa)


def actor_loss(actor, critic, obs, taus) -> torch.Tensor:
    """−mean_k Z(x, μ(x); τ_k) (:func:`thesis_rl.agents.ddacvar.risk_actor_loss`)."""
    return -critic_z(critic, obs, actor(obs), taus).mean()


def _backend():
    """Inductor behind AOTAutograd with the default partitioner, which hands the backward pass the
    forward's outputs. Inductor's own (min-cut) partitioner saves ReLU masks as booleans instead,
    and the CPU code it writes for those stores ran 10× slower than eager here."""
    from torch._dynamo.backends.common import aot_autograd
    from torch._functorch.partitioners import default_partition
    from torch._inductor.compile_fx import compile_fx_inner
    from torch._inductor.decomposition import select_decomp_table

    return aot_autograd(
        fw_compiler=compile_fx_inner,
        bw_compiler=compile_fx_inner,
        partition_fn=default_partition,
        decompositions=select_decomp_table(),
    )


def compiled(fn: Callable) -> Callable:
    """``torch.compile(fn)``, made once per process and timed on its first call."""
    name = fn.__qualname__
    if name not in _COMPILED:
        inner = torch.compile(fn, backend=_backend(), dynamic=False)

        def first_call(*args, **kwargs):
            start = time.perf_counter()
            out = inner(*args, **kwargs)
            COMPILE_SECONDS[name] = time.perf_counter() - start
            _COMPILED[name] = inner
            return out

        _COMPILED[name] = first_call
    return _COMPILED[name]


def compile_seconds() -> float:
    """Seconds this process has spent compiling so far (first calls of the compiled functions)."""
    return float(sum(COMPILE_SECONDS.values()))


def check_compiler(device) -> None:
    """Raise a RuntimeError that says what to install when ``torch.compile`` cannot generate code
    for ``device`` here: a C++ compiler on the CPU, triton on a GPU."""
    if torch.device(device).type == "cuda":
        try:
            import triton  # noqa: F401
        except ImportError as err:
            raise RuntimeError(
                "compiled updates on a GPU need triton (pip install triton, which CUDA builds of "
                "torch ship with); or train with compile=False"
            ) from err
        return

    from torch._inductor import config as inductor_config

    names = inductor_config.cpp.cxx
    names = names if isinstance(names, (list, tuple)) else (names,)
    found = [n for n in names if n is not None and shutil.which(n)]
    if not found and not shutil.which("g++") and not shutil.which("clang++"):
        raise RuntimeError(
            "compiled updates need a C++ compiler for torch.compile's CPU code and none was found "
            "(install g++, e.g. apt install g++, or set CXX); or train with compile=False"
        )


def supports(agent) -> bool:
    """True for the agents whose update this module compiles: the thesis's DDACVaR itself (not
    this project's options, the static objective or DDPG, whose updates differ)."""
    return type(agent) is DDACVaR


def compiled_update(agent) -> Callable[[Batch], dict[str, torch.Tensor]]:
    """A replacement for ``agent.update`` that runs both losses compiled; ``agent`` is a
    :class:`~thesis_rl.agents.ddacvar.DDACVaR` (ValueError otherwise). Same draws, same order, same
    optimiser and target steps as the eager update."""
    if not supports(agent):
        raise ValueError(
            f"compiled updates exist for the thesis's DDACVaR agent only, not {type(agent).__name__}; "
            "train this agent with compile=False"
        )
    check_compiler(agent.device)

    c = agent.config
    scalars = dict(
        gamma=c.gamma, noise_std=c.target_noise, noise_clip=c.target_noise_clip,
        reward_scale=c.reward_scale, kappa=c.kappa,
    )  # fmt: skip

    def update(batch: Batch) -> dict[str, torch.Tensor]:
        g, b = agent.generator, len(batch)
        taus = uniform_taus(b, c.n_taus, g, agent.device)  # (B, N)
        tau_primes = uniform_taus(b, c.n_tau_primes, g, agent.device)  # (B, N')
        eps = None
        if c.target_noise > 0.0:
            eps = normal((b, batch.act.shape[-1]), g, agent.device)  # (B, act_dim)
        loss = compiled(critic_loss)(
            agent.critic, agent.critic_targ, agent.actor_targ, batch.obs, batch.act, batch.rew,
            batch.next_obs, batch.done, taus, tau_primes, eps, **scalars,
        )  # fmt: skip
        gradient_step(agent.critic_opt, loss)
        agent.n_updates += 1
        out = {"critic_loss": loss.detach()}
        if agent.n_updates % c.policy_delay == 0:
            taus_k = actor_taus(b, c.n_actor_taus, agent.risk, g, agent.device)  # (B, K)
            with frozen(agent.critic):
                a_loss = compiled(actor_loss)(agent.actor, agent.critic, batch.obs, taus_k)
                gradient_step(agent.actor_opt, a_loss)
            soft_update(agent.critic, agent.critic_targ, c.polyak)
            soft_update(agent.actor, agent.actor_targ, c.polyak)
            out["actor_loss"] = a_loss.detach()
        return out

    return update
