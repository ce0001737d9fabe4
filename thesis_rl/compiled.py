"""Compiled updates: the DDACVaR update's two losses through ``torch.compile``, compiled once per process.

``torch.compile`` traces a function into one graph and generates fused code for its forward and
backward passes. For the Car's small networks over half of an eager update's time is operator
overhead and elementwise passes over (B·N, ·) tensors, which the compiler fuses; but compiling costs
20–25 s per process on a cold cache. A grid's worker process trains many runs of the same shapes, so this module
keeps the compiled functions at module level: the first run of a worker pays the compile, every later
run of that worker reuses it (the networks are the functions' arguments, not constants of the graph).

What is compiled are the two functions :meth:`thesis_rl.agents.ddacvar.DDACVaR.update` calls, traced
inside :func:`thesis_rl.speed.for_compiler` so the compiler sees their plain formulas where an
optimised kernel's hand-written backward pass would hide the arithmetic from it:

* :func:`~thesis_rl.agents.ddacvar.ddacvar_critic_loss`, the critic's loss, target included:
  y_j = s·r + γ(1 − d)·Z'(x', a'; τ'_j) with the smoothed target action a', and
  Σ_i mean_j ρ^κ_{τ_i}(y_j − Z(x, a; τ_i)) (thesis eq. 3.2–3.3);
* :func:`~thesis_rl.agents.ddacvar.risk_actor_loss`, the actor's loss −mean_k Z(x, μ(x); τ_k) with
  the critic frozen (thesis eq. 3.12–3.13).

The update around them is the eager one: the random levels and the smoothing noise are drawn
outside the graph, by the agent's generator in the eager order, and Adam and the soft target
updates run eagerly (already one fused pass each). A compiled run therefore draws the same numbers
as its eager twin; its arithmetic is fused and reordered, so its floats differ in the last bits and
the trajectories drift apart over a run. That is why a compiled run is a run of its own
(``CarRunConfig.compile`` is part of its hash) and eager stays the bit-for-bit reference.

It is opt-in: on the 2-core machine this project was measured on, the update alone ran 1.4× faster
compiled, but whole runs only 1.04–1.09× and a ten-run grid not faster (``docs/throughput.md``).
"""

from __future__ import annotations

import functools
import shutil
import time
from collections.abc import Callable

import torch

from . import speed
from .agents.ddacvar import DDACVaR, ddacvar_critic_loss, risk_actor_loss
from .replay import Batch

#: The compiled functions of this process, by name: compiled once, reused by every later agent.
_COMPILED: dict[str, Callable] = {}
#: Seconds this process spent in its first calls of each compiled function (tracing and code
#: generation included), by name; read by the training loop for the run's summary.
COMPILE_SECONDS: dict[str, float] = {}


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
    """``torch.compile(fn)``, traced and run inside :func:`thesis_rl.speed.for_compiler`, made once
    per process and timed on its first call."""
    name = fn.__qualname__
    if name not in _COMPILED:
        inner = torch.compile(fn, backend=_backend(), dynamic=False)

        def formulas(*args, **kwargs):
            with speed.for_compiler():
                return inner(*args, **kwargs)

        def first_call(*args, **kwargs):
            start = time.perf_counter()
            out = formulas(*args, **kwargs)
            COMPILE_SECONDS[name] = time.perf_counter() - start
            _COMPILED[name] = formulas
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

    return functools.partial(
        DDACVaR.update, agent,
        critic_loss_fn=compiled(ddacvar_critic_loss), actor_loss_fn=compiled(risk_actor_loss),
    )  # fmt: skip
