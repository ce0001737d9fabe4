"""Throughput of the updates and evaluations at the thesis's settings, optimised against reference.

Run from the repository root::

    python benchmarks/throughput.py            # every case, several repeats (a few minutes)
    python benchmarks/throughput.py --quick    # fewer repeats, under a minute
    python benchmarks/throughput.py --cases car-ddacvar,vae-halfcheetah

Each case is one registered function (:func:`case`) that builds what it measures and returns a
step function. The harness builds every case twice, once inside :func:`thesis_rl.speed.reference`
(the plain implementations, the numerical ground truth) and once outside (the optimised ones),
warms both up, then times them in alternating repeats in the same process, so that a change of
load on this shared machine hits both alike. It reports medians with their spread (min–max over
the repeats), the speed-up as the median of the per-repeat ratios, and for one step of each: the
FLOPs of its matrix products (``torch.utils.flop_counter``), the number of ATen operator calls,
the peak memory of the tensors it allocates (from the profiler's memory events), and the ratio of
the achieved step time to the time the FLOPs alone would take at the machine's fp32 matmul rate.
It prints a table and writes ``benchmarks/results.json`` with the load average before and after.

Not a test: the numbers depend on the machine and on what else runs on it. The one-off studies
(compiled updates, the allocator setting) are ``benchmarks/studies.py``.

To add a case::

    @case("my-case", unit="update")
    def my_case():
        \"\"\"What it measures (one line, shown in the table notes).\"\"\"
        agent = ...  # built inside or outside speed.reference() by the harness
        return lambda: agent.update(batch)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from thesis_rl import speed
from thesis_rl._io import atomic_write_text
from thesis_rl.agents import DDPG, DDACVaR, DDACVaRConfig, DDPGConfig, ODDACVaR, ODDACVaRConfig
from thesis_rl.agents.common import gradient_step, make_adam, noise_free_action, speed_setup
from thesis_rl.agents.offline import vae_loss
from thesis_rl.car.grid import CAR_AGENT_CONFIG
from thesis_rl.nets import VAE, Actor
from thesis_rl.replay import ReplayBuffer

RESULTS = Path(__file__).with_name("results.json")


@dataclass(frozen=True)
class Case:
    """One benchmark case: ``build()`` returns the step function that the harness times."""

    name: str
    build: Callable[[], Callable[[], object]]
    unit: str = "update"
    items: int = 1
    steps: int = 200
    quick_steps: int = 60
    threads: int | None = None
    cycle: int = 1
    """Steps in one cycle of the work (2 for the agents whose actor steps every second update):
    FLOPs, operator calls and peak memory are counted over a cycle and given per step."""

    @property
    def doc(self) -> str:
        """The first line of the build function's docstring."""
        return (self.build.__doc__ or "").strip().splitlines()[0]


CASES: dict[str, Case] = {}


def case(name: str, **options) -> Callable:
    """Register ``build`` as the case ``name`` (options: see :class:`Case`)."""

    def register(build: Callable[[], Callable[[], object]]) -> Callable:
        CASES[name] = Case(name, build, **options)
        return build

    return register


# --- the cases -----------------------------------------------------------------------------------


def _random_buffer(obs_dim: int, act_dim: int, n: int = 20_000, seed: int = 0) -> ReplayBuffer:
    """A replay buffer of ``n`` random transitions (HalfCheetah-like scales for obs_dim > 2)."""
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(obs_dim, act_dim, capacity=n, seed=seed)
    if obs_dim == 2:  # the Car: x in [0, 2], v in [-1, 2], its three kinds of reward
        obs, next_obs = rng.uniform([0, -1], [2, 2], (n, 2)), rng.uniform([0, -1], [2, 2], (n, 2))
        rew = rng.choice([-10.0, -30.0, 260.0], n)
    else:
        obs, next_obs = rng.normal(size=(n, obs_dim)), rng.normal(size=(n, obs_dim))
        rew = rng.normal(size=n)
    buffer.add(obs, rng.uniform(-1, 1, (n, act_dim)), rew, next_obs, rng.random(n) < 0.05)
    return buffer


def _updates(agent, buffer: ReplayBuffer) -> Callable[[], object]:
    size = agent.config.batch_size
    return lambda: agent.update(buffer.sample(size, agent.device))


@case("car-ddacvar", unit="update", steps=200, quick_steps=60, cycle=2)
def car_ddacvar():
    """DDACVaR on the Car: the CVaR agent (α = 0.1) of chapter 04's recipe, random transitions."""
    config = replace(CAR_AGENT_CONFIG, alpha=0.1)
    return _updates(DDACVaR(2, 1, config, seed=0, device="cpu"), _random_buffer(2, 1))


@case("car-ddacvar-2-threads", unit="update", steps=200, quick_steps=0, threads=2, cycle=2)
def car_ddacvar_two_threads():
    """The same DDACVaR update on 2 threads (both cores of this machine)."""
    return car_ddacvar()


@case("td3-halfcheetah", unit="update", steps=100, quick_steps=30, cycle=2)
def td3_halfcheetah():
    """TD3 (DDPG with td3=True) at TD3's sizes 256-256, batch 256, HalfCheetah-shaped data."""
    config = DDPGConfig(td3=True, batch_size=256, critic_hidden=(256, 256), actor_hidden=(256, 256))
    return _updates(DDPG(17, 6, config, seed=0, device="cpu"), _random_buffer(17, 6))


@case("vae-halfcheetah", unit="update", steps=40, quick_steps=15)
def vae_halfcheetah():
    """One VAE training step at the thesis's sizes (obs 17, act 6, 750-750, latent 12, batch 128)."""
    torch.manual_seed(0)
    vae = VAE(17, 6)
    opt = make_adam(vae.parameters(), 1e-3)
    buffer, gen = _random_buffer(17, 6), torch.Generator().manual_seed(1)

    def step():
        batch = buffer.sample(128)
        gradient_step(opt, vae_loss(vae, batch.obs, batch.act, 0.5, gen)[0])

    return step


@case("oddacvar-halfcheetah", unit="update", steps=40, quick_steps=15, cycle=2)
def oddacvar_halfcheetah():
    """O-DDACVaR (α = 0.1) at the thesis's sizes on HalfCheetah-shaped data, its VAE training too."""
    agent = ODDACVaR(17, 6, ODDACVaRConfig(alpha=0.1), seed=0, device="cpu")
    return _updates(agent, _random_buffer(17, 6))


@case("oddacvar-halfcheetah-frozen-vae", unit="update", steps=100, quick_steps=30, cycle=2)
def oddacvar_halfcheetah_frozen():
    """The same O-DDACVaR update with its VAE frozen (pretrained, as in chapter 06's recipe)."""
    agent = ODDACVaR(17, 6, ODDACVaRConfig(alpha=0.1), seed=0, device="cpu")
    agent.freeze_vae()
    return _updates(agent, _random_buffer(17, 6))


@case("offline-td3-halfcheetah", unit="update", steps=100, quick_steps=30, cycle=2)
def offline_td3_halfcheetah():
    """The offline baseline (DDACVaR's IQN critic and tanh actor, α = 1) on HalfCheetah shapes."""
    return _updates(DDACVaR(17, 6, DDACVaRConfig(), seed=0, device="cpu"), _random_buffer(17, 6))


@case("car-evaluation", unit="episode", items=5000, steps=3, quick_steps=1)
def car_evaluation():
    """Car batched evaluation: 5000 noise-free episodes of a DDACVaR actor, draft preset, P = 0.2."""
    from thesis_rl.car.evaluate import evaluate_policy
    from thesis_rl.envs.car import car_params

    agent = DDACVaR(2, 1, CAR_AGENT_CONFIG, seed=0, device="cpu")
    params = car_params("draft", penalty_prob=0.2)
    return lambda: evaluate_policy(agent.act, params, 5000, seed=1)


@case("halfcheetah-evaluation", unit="env step", items=4000, steps=3, quick_steps=1)
def halfcheetah_evaluation():
    """Batched evaluation on the risky HalfCheetah: 20 episodes of 200 steps of an O-DDACVaR policy
    (VAE decoder and perturbation actor per step), as chapter 06 evaluates its agents."""
    from thesis_rl.envs.risky import rollout_risky

    agent = ODDACVaR(17, 6, ODDACVaRConfig(alpha=0.1), seed=0, device="cpu")
    return lambda: rollout_risky(agent.act, 20, 200, seed=0)


@case("halfcheetah-rollout", unit="env step", items=200, steps=5, quick_steps=2)
def halfcheetah_rollout():
    """HalfCheetah-v5 policy rollouts: 200 steps of a random 400-300 tanh actor (gymnasium)."""
    import gymnasium as gym

    env = gym.make("HalfCheetah-v5")
    torch.manual_seed(0)
    actor = Actor(17, 6, (400, 300))
    device = torch.device("cpu")
    state = {"obs": env.reset(seed=0)[0]}

    def step():
        for _ in range(200):
            act = noise_free_action(actor, state["obs"][None], device)[0]  # (6,)
            obs, _, terminated, truncated, _ = env.step(act)
            state["obs"] = env.reset()[0] if terminated or truncated else obs

    return step


# --- measuring -----------------------------------------------------------------------------------


def matmul_gflops(m: int, k: int, n: int, seconds: float = 0.5) -> float:
    """The fp32 rate of ``torch.mm`` of (m, k) by (k, n) on the current threads, in GFLOP/s."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    for _ in range(3):
        a @ b
    reps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        reps += 1
    return 2.0 * m * k * n * reps / (time.perf_counter() - start) / 1e9


def _counted(step: Callable[[], object], cycle: int = 1) -> tuple[float, float, int]:
    """Per call of ``step``, averaged over ``cycle`` calls: (matmul FLOPs, ATen operator calls,
    peak bytes of the tensors it allocates, the largest of the cycle)."""
    from torch.profiler import ProfilerActivity, profile
    from torch.utils._python_dispatch import TorchDispatchMode
    from torch.utils.flop_counter import FlopCounterMode

    class _Calls(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.calls = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            self.calls += 1
            return func(*args, **(kwargs or {}))

    with FlopCounterMode(display=False) as flops:
        for _ in range(cycle):
            step()
    with _Calls() as calls:
        for _ in range(cycle):
            step()
    peak = 0
    for _ in range(cycle):
        with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
            step()
        changes = []
        for event in prof.events():
            size = (
                event.cpu_memory_usage if event.name == "[memory]" else event.self_cpu_memory_usage
            )
            if size:
                changes.append((event.time_range.start, size))
        live = 0
        for _, size in sorted(changes):
            live += size
            peak = max(peak, live)
    return flops.get_total_flops() / cycle, calls.calls / cycle, int(peak)


def _rate(step: Callable[[], object], n: int, reference: bool) -> float:
    with speed.reference(reference):
        start = time.perf_counter()
        for _ in range(n):
            step()
        return n / (time.perf_counter() - start)


def measure(c: Case, repeats: int, quick: bool, gflops: float) -> dict:
    """Time ``c`` optimised and reference in alternating repeats; count one step of each."""
    n = c.quick_steps if quick else c.steps
    threads = torch.get_num_threads()
    if c.threads is not None:
        torch.set_num_threads(c.threads)
    try:
        load_before = os.getloadavg()
        steps = {}
        for ref in (True, False):
            with speed.reference(ref):
                steps[ref] = c.build()
            _rate(steps[ref], max(1, n // 5), ref)  # warm-up
        rates = {True: [], False: []}
        for r in range(repeats):
            for ref in (True, False) if r % 2 == 0 else (False, True):
                rates[ref].append(_rate(steps[ref], n, ref) * c.items)
        counts = {}
        for ref in (True, False):
            with speed.reference(ref):
                counts[ref] = _counted(steps[ref], c.cycle)
    finally:
        torch.set_num_threads(threads)
    opt, ref = np.array(rates[False]), np.array(rates[True])
    ratios = opt / ref
    flops = counts[False][0]
    flop_bound = flops / (gflops * 1e9)
    step_s = c.items / float(np.median(opt))
    return {
        "note": c.doc,
        "unit": c.unit,
        "items_per_step": c.items,
        "threads": c.threads or threads,
        "steps_per_repeat": n,
        "repeats": repeats,
        "steps_per_s": float(np.median(opt)),
        "steps_per_s_spread": [float(opt.min()), float(opt.max())],
        "reference_steps_per_s": float(np.median(ref)),
        "reference_steps_per_s_spread": [float(ref.min()), float(ref.max())],
        "speedup": float(np.median(ratios)),
        "speedup_spread": [float(ratios.min()), float(ratios.max())],
        "flops_per_step": flops,
        "reference_flops_per_step": counts[True][0],
        "op_calls": counts[False][1],
        "reference_op_calls": counts[True][1],
        "peak_memory_bytes": counts[False][2],
        "reference_peak_memory_bytes": counts[True][2],
        "flop_bound_s": flop_bound,
        "achieved_over_flop_bound": step_s / flop_bound if flop_bound > 0 else None,
        "load_average": {"before": list(load_before), "after": list(os.getloadavg())},
    }


def measure_device(device: str = "cuda", repeats: int = 5) -> dict:
    """The updates of the thesis's agents on ``device`` (a GPU where one exists; the CPU makes
    the same measurement for comparison), optimised kernels, median updates/s over ``repeats``
    (the device is synchronised before each clock read). On a GPU each update is a few dozen
    small kernels, so the rates are bound by launch latency rather than arithmetic."""
    dev = torch.device(device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    td3 = DDPGConfig(td3=True, batch_size=256, critic_hidden=(256, 256), actor_hidden=(256, 256))
    agents = {
        "car-ddacvar": (DDACVaR(2, 1, replace(CAR_AGENT_CONFIG, alpha=0.1), 0, dev), (2, 1), 200),
        "td3-halfcheetah": (DDPG(17, 6, td3, 0, dev), (17, 6), 100),
        "oddacvar-halfcheetah": (ODDACVaR(17, 6, ODDACVaRConfig(alpha=0.1), 0, dev), (17, 6), 40),
    }
    frozen = ODDACVaR(17, 6, ODDACVaRConfig(alpha=0.1), 0, dev)
    frozen.freeze_vae()
    agents["oddacvar-halfcheetah-frozen-vae"] = (frozen, (17, 6), 100)
    out: dict = {"device": str(dev)}
    if dev.type == "cuda":
        out["name"] = torch.cuda.get_device_name(dev)
    for name, (agent, dims, steps) in agents.items():
        step = _updates(agent, _random_buffer(*dims))
        for _ in range(10):  # warm-up: kernels loaded, allocator filled
            step()
        rates = []
        for _ in range(repeats):
            sync()
            start = time.perf_counter()
            for _ in range(steps):
                step()
            sync()
            rates.append(steps / (time.perf_counter() - start))
        out[name] = {
            "updates_per_s": float(np.median(rates)),
            "spread": [float(min(rates)), float(max(rates))],
        }
    return out


def _table(results: dict) -> str:
    lines = [
        f"{'case':24s} {'unit':>9s} {'optimised/s':>12s} {'reference/s':>12s} {'speed-up':>9s} "
        f"{'MFLOP':>8s} {'ops':>9s} {'peak MB':>11s} {'vs FLOPs':>8s}"
    ]
    for name, r in results["cases"].items():
        ratio = r["achieved_over_flop_bound"]
        lines.append(
            f"{name:24s} {r['unit']:>9s} {r['steps_per_s']:12.1f} {r['reference_steps_per_s']:12.1f} "
            f"{r['speedup']:8.2f}× {r['flops_per_step'] / 1e6:8.1f} "
            f"{r['op_calls']:4.0f}/{r['reference_op_calls']:<4.0f} "
            f"{r['peak_memory_bytes'] / 1e6:5.1f}/{r['reference_peak_memory_bytes'] / 1e6:<5.1f} "
            f"{(f'{ratio:7.1f}×' if ratio else '      -')}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Run the chosen cases, print the table and write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and steps (< 1 min)")
    parser.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    parser.add_argument("--repeats", type=int, default=None, help="alternating repeats per case")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--out", type=Path, default=RESULTS, help="where to write the results")
    args = parser.parse_args(argv)
    names = list(CASES) if args.cases is None else [n for n in args.cases.split(",") if n]
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        parser.error(f"unknown case(s) {unknown}; the cases are {sorted(CASES)}")
    if not names:
        parser.error("no case chosen (the one-off studies are benchmarks/studies.py)")
    if args.quick:
        names = [n for n in names if CASES[n].quick_steps > 0]
    repeats = args.repeats or (3 if args.quick else 7)
    torch.set_num_threads(args.threads)
    speed_setup()
    started = time.time()
    results = {
        "machine": {
            "cpu": _cpu_name(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "threads": args.threads,
        },
        "quick": args.quick,
        "uptime": _uptime(),
        "load_average_start": list(os.getloadavg()),
        "settings": "flush denormals; keep freed memory (both paths); torch threads as above",
        "matmul_gflops": {
            "1024x1024x1024": matmul_gflops(1024, 1024, 1024),
            "128x400x300": matmul_gflops(128, 400, 300),
        },
        "cases": {},
    }
    gflops = results["matmul_gflops"]["1024x1024x1024"]
    for name in names:
        results["cases"][name] = measure(CASES[name], repeats, args.quick, gflops)
        print(f"{name}: done ({time.time() - started:.0f} s)", file=sys.stderr)
    if torch.cuda.is_available():  # every run reports the GPU's numbers where there is one
        results["cuda"] = measure_device("cuda", 3 if args.quick else 5)
    else:
        results["cuda"] = {"available": False, "note": "torch sees no GPU on this machine"}
    results["load_average_end"] = list(os.getloadavg())
    results["seconds"] = time.time() - started
    print(_table(results))
    results["cuda"]["measured"] = time.strftime("%Y-%m-%d %H:%M")
    print("cuda", json.dumps(results["cuda"], indent=1))
    print(f"load average {results['load_average_start']} → {results['load_average_end']}")
    write_results(results, args.out)


def write_results(results: dict, out: Path = RESULTS) -> None:
    """Write ``results`` into the results file; the studies recorded there that this run did not
    repeat (``benchmarks/studies.py`` and earlier ones) keep their numbers."""
    previous = json.loads(out.read_text()) if out.exists() else {}
    atomic_write_text(out, json.dumps({**previous, **results}, indent=2) + "\n")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return ""


if __name__ == "__main__":
    main()
