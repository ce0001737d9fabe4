"""What a grid runs on: the executors' names, options and their variables, the errors a grid
raises, and the device of its runs (:mod:`thesis_rl.executors`)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

EXECUTORS = ("local", "ray", "submitit")
#: The variable naming the executor when a grid is not given one.
EXECUTOR_ENV = "THESIS_RL_EXECUTOR"
#: When set, the number of workers of every grid (the chapters otherwise ask for their profile's).
WORKERS_ENV = "THESIS_RL_WORKERS"
#: When set, the device of every grid's runs (cpu, cuda, cuda:N; default cpu).
DEVICE_ENV = "THESIS_RL_DEVICE"
#: Each executor option and the variable that sets it when a grid is not given it.
OPTION_ENV = {
    "address": "THESIS_RL_RAY_ADDRESS",
    "cluster": "THESIS_RL_SUBMITIT_CLUSTER",
    "partition": "THESIS_RL_SLURM_PARTITION",
    "time_limit": "THESIS_RL_SLURM_TIME",
    "gpus_per_task": "THESIS_RL_GPUS_PER_TASK",
    "folder": "THESIS_RL_SUBMITIT_FOLDER",
    "retries": "THESIS_RL_RAY_RETRIES",
    "slurm_set": "THESIS_RL_SLURM_SET",
    "slurm_setup": "THESIS_RL_SLURM_SETUP",
    "detach": "THESIS_RL_SUBMITIT_DETACH",
}
#: The options each executor takes.
OPTIONS = {
    "local": (),
    "ray": ("address", "gpus_per_task", "retries"),
    "submitit": (
        "cluster", "partition", "time_limit", "gpus_per_task", "folder", "slurm_set", "slurm_setup",
        "detach",
    ),
}  # fmt: skip
#: Variables a remote task receives from this process when they are set here (the paths resolved).
PASSED_ENV = ("THESIS_RL_DEVICE", "HF_HUB_OFFLINE")
#: A job's time limit, in minutes, when none is given and Slurm does not say its partition's (and
#: for submitit's local jobs, which submitit would otherwise stop after 2 minutes).
DEFAULT_TIME_LIMIT = 24 * 60
#: How often Ray reruns a run task whose worker died (the run resumes from its checkpoint).
DEFAULT_RAY_RETRIES = 2
#: sbatch options that have flags of their own (or that the array sets).
_OWN_FLAGS = {
    "time": "--time-limit", "partition": "--partition", "array": "the grid (one array per grid)",
    "cpus_per_task": "the grid (one CPU per run)", "gpus_per_node": "--device cuda",
    "job_name": "the grid",
}  # fmt: skip
#: Seconds the preflight waits for the Ray workers' answers.
PREFLIGHT_TIMEOUT = 300.0
INSTALL = {
    "ray": "pip install 'ray>=2.60,<3' (or the project's extra: pip install -e '.[cluster]')",
    "submitit": "pip install 'submitit>=1.5.4,<2' (or the project's extra: pip install -e '.[cluster]')",
}
_TOKEN = ".thesis-rl-preflight-"


class ExecutorError(RuntimeError):
    """The executor cannot run a grid (a missing package, an unreachable cluster, workers that do
    not see the shared folders); raised before any task starts, with what to install or start."""


@dataclass
class Failure:
    """One failed task of a grid: its position, label, exception (None when it could not travel
    back), the traceback as text and the host it ran on."""

    index: int
    label: str
    error: BaseException | None
    traceback: str
    host: str

    def line(self) -> str:
        """The label and the traceback's last line."""
        lines = self.traceback.strip().splitlines()
        return f"{self.label} (on {self.host}): {lines[-1] if lines else repr(self.error)}"


class Detached(RuntimeError):
    """The grid's jobs were submitted and this process left them running (submitit's ``detach``):
    the same command run again reuses the runs they finished and waits for the others."""


class GridError(RuntimeError):
    """Some tasks of a grid failed (the others finished); ``failures`` lists them and ``results``
    holds every task's result in order (None for the failed ones)."""

    def __init__(self, message: str, failures: list[Failure], results: list | None = None):
        super().__init__(message)
        self.failures = failures
        self.results = results


@dataclass(frozen=True)
class Executor:
    """A resolved choice: the executor's name, its number of workers and its options."""

    name: str
    workers: int
    options: dict = dataclasses.field(default_factory=dict)


def _number(value: Any, what: str, cast: Callable, low: float) -> Any:
    try:
        number = cast(value)
    except (TypeError, ValueError):
        number = None
    if number is None or number < low or isinstance(value, bool):
        raise ValueError(f"{what} must be a number ≥ {low:g}, got {value!r}")
    return number


def executor_from(executor: str | None = None, workers: int = 2, **options: Any) -> Executor:
    """The :class:`Executor` a grid runs on: ``executor`` (else ``$THESIS_RL_EXECUTOR``, else
    ``local``), ``workers`` (``$THESIS_RL_WORKERS`` overrides it when set) and the executor's
    options, each given or read from its variable (:data:`OPTION_ENV`). Checks names and values
    only; nothing is started."""
    name = executor if executor is not None else (os.environ.get(EXECUTOR_ENV) or "local")
    if name not in EXECUTORS:
        raise ValueError(
            f"unknown executor {name!r}: use one of {', '.join(EXECUTORS)} "
            f"(--executor, or ${EXECUTOR_ENV})"
        )
    unknown = sorted(set(options) - set(OPTION_ENV))
    if unknown:
        raise ValueError(
            f"unknown executor options {unknown}: the options are {sorted(OPTION_ENV)}"
        )
    wrong = sorted(k for k, v in options.items() if v is not None and k not in OPTIONS[name])
    if wrong:
        takes = ", ".join(OPTIONS[name]) or "none"
        raise ValueError(f"the {name} executor does not take {wrong} (its options: {takes})")
    if os.environ.get(WORKERS_ENV):
        workers = _number(os.environ[WORKERS_ENV], f"${WORKERS_ENV}", int, 1)
    elif not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    opts = {}
    for key in OPTIONS[name]:
        value = options.get(key)
        opts[key] = value if value is not None else (os.environ.get(OPTION_ENV[key]) or None)
    if opts.get("time_limit") is not None:
        opts["time_limit"] = _number(opts["time_limit"], "the time limit (minutes)", int, 1)
    if "retries" in opts:
        retries = DEFAULT_RAY_RETRIES if opts["retries"] is None else opts["retries"]
        opts["retries"] = _number(retries, "the Ray retries", int, 0)
    if "slurm_set" in opts:
        opts["slurm_set"] = slurm_settings(opts["slurm_set"])
    if "slurm_setup" in opts:
        opts["slurm_setup"] = _setup_lines(opts["slurm_setup"])
    if "detach" in opts:
        opts["detach"] = (
            str(opts["detach"]).lower() in ("1", "true", "yes") if opts["detach"] else None
        )
    if opts.get("gpus_per_task") is not None:
        opts["gpus_per_task"] = _number(opts["gpus_per_task"], "gpus_per_task", float, 0)
    if "cluster" in opts:
        opts["cluster"] = opts["cluster"] or "slurm"
        if opts["cluster"] not in ("slurm", "local"):
            raise ValueError(f"submitit's cluster must be slurm or local, got {opts['cluster']!r}")
    return Executor(name, workers, opts)


def slurm_settings(value: Any) -> dict[str, str]:
    """sbatch options as ``{name: value}`` from a mapping, ``"account=a qos=b"`` or a sequence of
    ``"name=value"`` (names with dashes or underscores, as in ``sbatch --mem-per-cpu``); options
    the grid sets itself are refused, naming the flag to use instead."""
    if not value:
        return {}
    if isinstance(value, str):
        value = value.split()
    pairs = list(value.items()) if isinstance(value, dict) else []
    if not isinstance(value, dict):
        for entry in value:
            name, sep, val = str(entry).partition("=")
            if not sep:
                raise ValueError(
                    f"--slurm-set takes name=value pairs (e.g. account=proj qos=normal), got "
                    f"{entry!r}"
                )
            pairs.append((name, val))
    out = {}
    for name, val in pairs:
        key = str(name).strip().lstrip("-").replace("-", "_")
        if not key or not key.replace("_", "").isalnum() or not str(val):
            raise ValueError(f"bad Slurm option {name}={val!r}: use name=value, e.g. mem=16G")
        if key in _OWN_FLAGS:
            raise ValueError(
                f"the Slurm option {name} is set by {_OWN_FLAGS[key]}, not --slurm-set"
            )
        out[key] = str(val)
    return out


def _setup_lines(value: Any) -> tuple[str, ...]:
    """Shell lines a Slurm job runs before its run: a sequence, or one string of lines."""
    if not value:
        return ()
    lines = value.splitlines() if isinstance(value, str) else [str(v) for v in value]
    return tuple(line for line in lines if line.strip())


def _option_text(key: str, value: Any) -> str:
    """An option's value as its variable holds it (:func:`executor_from` reads it back)."""
    if key == "slurm_set":
        return " ".join(f"{k}={v}" for k, v in value.items())
    if key == "slurm_setup":
        return "\n".join(value)
    return str(value)


def run_device(device: Any = None) -> str:
    """The device of a grid's runs: ``device``, else ``$THESIS_RL_DEVICE``, else ``cpu`` (the
    chapters' recorded results are CPU results; a GPU is asked for, never assumed)."""
    value = device if device is not None else (os.environ.get(DEVICE_ENV) or "cpu")
    try:
        dev = torch.device(value)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"unknown device {value!r}: use cpu, cuda or cuda:N") from exc
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"unknown device {value!r}: use cpu, cuda or cuda:N")
    return str(dev)


def config_device(value: Any) -> str:
    """A run config's ``device`` field checked and normalised: cpu, cuda or cuda:N (unlike
    :func:`run_device`, never read from the environment: the config says where it ran)."""
    if not isinstance(value, str):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'cuda:N', got {value!r}")
    return run_device(value)


def on_device(config: Any, device: str) -> Any:
    """``config`` with its ``device`` field set to ``device`` (the device is part of a run's
    identity: a run on another device has a folder of its own); a config without one as it is."""
    has = dataclasses.is_dataclass(config) and any(
        f.name == "device" for f in dataclasses.fields(config)
    )
    if not has or config.device == device:
        return config
    return dataclasses.replace(config, device=device)
