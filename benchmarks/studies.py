"""Studies beside the throughput benchmark: measurements made once to settle a question.

Run from the repository root::

    python benchmarks/studies.py --compile      # the compiled Car update against eager (~2 min)
    python benchmarks/studies.py --allocator    # glibc's allocator setting (~1 min)

Each study writes its numbers under its own key of ``benchmarks/results.json`` (beside the cases of
``benchmarks/throughput.py``, which keeps them), and ``docs/throughput.md`` reads them. Two earlier
studies are gone, their numbers kept in ``docs/throughput.md`` and in the results file: the
ten-run Car grids trained eager and compiled (``compile_grid``), and one whole quick Car run with
the reference and the optimised building blocks (its bit-for-bit equality is
``tests/test_train.py``'s to keep).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from throughput import RESULTS, _random_buffer, _rate, car_ddacvar, write_results

from thesis_rl import compiled, speed
from thesis_rl.agents import DDACVaR
from thesis_rl.agents.common import speed_setup
from thesis_rl.car.grid import CAR_AGENT_CONFIG


def measure_compile(repeats: int = 10, steps: int = 200) -> dict:
    """The Car's DDACVaR update compiled (:mod:`thesis_rl.compiled`) against eager (the optimised
    kernels): steady-state updates/s, interleaved in this process after both warmed up, the
    speed-up as the median of the per-repeat ratios; and the compile time of a worker process,
    in two fresh processes sharing one new inductor cache (cold: nothing cached; warm: the
    second process finds the first one's code)."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
        first = []
        for _ in range(2):
            out = subprocess.run(
                [sys.executable, __file__, "--child-compile", "1"], env=env,
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            first.append(json.loads(out.stdout.strip().splitlines()[-1]))
    buffer = _random_buffer(2, 1)
    eager = DDACVaR(2, 1, CAR_AGENT_CONFIG, seed=0, device="cpu")
    agent = DDACVaR(2, 1, CAR_AGENT_CONFIG, seed=0, device="cpu")
    fns = {"eager": lambda: eager.update(buffer.sample(128))}
    update = compiled.compiled_update(agent)
    fns["compiled"] = lambda: update(buffer.sample(128))
    rates, ratios = {"eager": [], "compiled": []}, []
    for name in ("eager", "compiled"):
        _rate(fns[name], 50, False)  # warm-up (and this process's compile)
    for r in range(repeats):
        order = ("eager", "compiled") if r % 2 == 0 else ("compiled", "eager")
        got = {name: _rate(fns[name], steps, False) for name in order}
        for name, rate in got.items():
            rates[name].append(rate)
        ratios.append(got["compiled"] / got["eager"])
    eager_rate, compiled_rate = (float(np.median(rates[k])) for k in ("eager", "compiled"))
    cold, warm = first[0]["compile_seconds"], first[1]["compile_seconds"]
    saving = 1.0 / eager_rate - 1.0 / compiled_rate  # seconds per update
    return {
        "note": "DDACVaR Car update (batch 128, N = N' = 32, K = 8), eager optimised vs "
        "thesis_rl.compiled, one thread, alternating repeats",
        "eager_updates_per_s": eager_rate,
        "compiled_updates_per_s": compiled_rate,
        "eager_spread": [float(min(rates["eager"])), float(max(rates["eager"]))],
        "compiled_spread": [float(min(rates["compiled"])), float(max(rates["compiled"]))],
        "speedup": float(np.median(ratios)),
        "speedup_spread": [float(min(ratios)), float(max(ratios))],
        "compile_seconds_cold": cold,
        "compile_seconds_warm": warm,
        "break_even_updates_cold": cold / saving if saving > 0 else None,
        "load_average": list(os.getloadavg()),
    }


def _child_compile(_: str) -> None:
    """One fresh process: the seconds its first compiled updates spend compiling."""
    torch.set_num_threads(1)
    speed_setup()
    agent, buffer = DDACVaR(2, 1, CAR_AGENT_CONFIG, seed=0, device="cpu"), _random_buffer(2, 1)
    update = compiled.compiled_update(agent)
    start = time.perf_counter()
    for _ in range(2):  # a critic step, then a critic and an actor step
        update(buffer.sample(128))
    print(json.dumps({"compile_seconds": compiled.compile_seconds(),
                      "first_updates_seconds": time.perf_counter() - start}))  # fmt: skip


def measure_allocator(repeats: int = 4) -> dict:
    """The reference Car update in fresh processes with glibc's default allocator settings and with
    :func:`thesis_rl.speed.keep_freed_memory`, alternating (a process setting, so it cannot
    be switched inside one process like the implementations)."""
    rates = {"default": [], "keep_freed_memory": []}
    for r in range(repeats):
        order = ("default", "keep_freed_memory") if r % 2 == 0 else ("keep_freed_memory", "default")
        for name in order:
            out = subprocess.run(
                [sys.executable, __file__, "--child-allocator", name],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            rates[name].append(float(out.stdout.split()[-1]))
    return {
        "note": "reference DDACVaR Car update (updates/s), fresh process each, alternating",
        **{f"{k}_steps_per_s": float(np.median(v)) for k, v in rates.items()},
        **{f"{k}_spread": [float(min(v)), float(max(v))] for k, v in rates.items()},
    }


def _child_allocator(name: str) -> None:
    torch.set_num_threads(1)
    with speed.reference():
        speed_setup()  # denormals only: the reference leaves the allocator alone
        if name == "keep_freed_memory":
            speed.keep_freed_memory()
        step = car_ddacvar()
        _rate(step, 40, True)
        print(_rate(step, 300, True))


def main(argv: list[str] | None = None) -> None:
    """Run the chosen studies and add their numbers to the results file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--compile", action="store_true",
        help="time the compiled Car update against eager, and its compile time",
    )  # fmt: skip
    parser.add_argument("--allocator", action="store_true", help="time the allocator setting")
    parser.add_argument("--out", default=str(RESULTS), help="the results file to add to")
    parser.add_argument("--child-allocator", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--child-compile", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child_allocator:
        return _child_allocator(args.child_allocator)
    if args.child_compile:
        return _child_compile(args.child_compile)
    if not (args.compile or args.allocator):
        parser.error("choose a study: --compile and/or --allocator")
    results = {}
    if args.compile:
        results["compile"] = measure_compile()
    if args.allocator:
        results["allocator"] = measure_allocator()
    for key, numbers in results.items():
        numbers["measured"] = time.strftime("%Y-%m-%d %H:%M")
        print(key, json.dumps(numbers, indent=1))
    write_results(results, Path(args.out))


if __name__ == "__main__":
    main()
