"""Where a grid's tasks run: local processes, a Ray cluster, or Slurm jobs through submitit.

Every grid of the chapters (the Car runs, the VAEs, the offline runs, and the dataset stage before
them) goes through :func:`run_grid`, so the same call trains on one machine or on a cluster:

- ``local`` (the default): ``workers`` processes started with "spawn", or this process with
  ``workers=1`` (or a single task); a worker killed mid-task (the OOM killer's SIGKILL) fails only
  that task, and a fresh worker takes the next;
- ``ray``: tasks on a Ray cluster, a local one started here (``ray.init(num_cpus=workers)``) or an
  existing one joined at ``address``; a task whose worker died is retried (``retries``, default
  :data:`DEFAULT_RAY_RETRIES`; the run resumes from its checkpoint), one whose run raised is not;
  the environment travels as the tasks' ``runtime_env``;
- ``submitit``: one Slurm job array per grid (``partition``; ``time_limit`` in minutes, default the
  partition's own limit; any other sbatch option in ``slurm_set``, shell lines before the run in
  ``slurm_setup``), at most ``workers`` array tasks running; a job preempted or timed out is
  requeued and its run resumes from its checkpoint. With ``cluster="local"`` the jobs are processes
  of this machine (what the tests use).

A task whose run raised is a failed task or job as the engine sees it (a failed Ray task, a FAILED
Slurm job); the grid still records the run's exception, traceback and host.

The executor is the argument, else ``$THESIS_RL_EXECUTOR`` (set by ``thesis-rl figures --executor``
for the chapters it runs), else ``local``; each option likewise has its variable (:data:`OPTION_ENV`).
A bad name fails at once; a missing package, an unreachable cluster, or workers that cannot see the
run folders fail before any task starts, saying what to install or start. Remote workers must see the
run folders and datasets at the same paths as this process (shared storage; ``THESIS_RL_RUNS``,
``THESIS_RL_DATASETS``): a preflight task on the workers reads a token file written here into each
shared folder and compares their ``thesis_rl`` code and torch with this process's, and every task
checks the tokens again before it starts. Each task can hold a run folder's lock
(:func:`thesis_rl.locks.run_lock`), so that two grids never train one config at once. A failing task
prints its traceback while the others go on; the grid then raises one :class:`GridError` naming
every failure. A bar counts finished tasks whatever the executor.

Which executor trained a run never enters its config: a run's folder and numbers are the same
everywhere (the tests train one grid with each executor and compare).

The package holds one module a part: :mod:`~thesis_rl.executors.settings` (names, options,
errors, devices), :mod:`~thesis_rl.executors.tasks` (what runs on a worker),
:mod:`~thesis_rl.executors.local`, :mod:`~thesis_rl.executors.ray_cluster` and
:mod:`~thesis_rl.executors.slurm` (the executors), and here the grid runner.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from ..paths import datasets_dir, runs_dir
from ..runs import find_run, run_path
from .local import WorkerDied as WorkerDied
from .local import _Local as _Local
from .ray_cluster import _probe as _probe
from .ray_cluster import _Ray as _Ray
from .settings import DEFAULT_RAY_RETRIES as DEFAULT_RAY_RETRIES
from .settings import DEFAULT_TIME_LIMIT as DEFAULT_TIME_LIMIT
from .settings import DEVICE_ENV as DEVICE_ENV
from .settings import EXECUTOR_ENV as EXECUTOR_ENV
from .settings import EXECUTORS as EXECUTORS
from .settings import INSTALL as INSTALL
from .settings import OPTION_ENV as OPTION_ENV
from .settings import OPTIONS as OPTIONS
from .settings import PASSED_ENV as PASSED_ENV
from .settings import PREFLIGHT_TIMEOUT as PREFLIGHT_TIMEOUT
from .settings import WORKERS_ENV as WORKERS_ENV
from .settings import Detached as Detached
from .settings import Executor as Executor
from .settings import ExecutorError as ExecutorError
from .settings import Failure as Failure
from .settings import GridError as GridError
from .settings import _option_text as _option_text
from .settings import config_device as config_device
from .settings import executor_from as executor_from
from .settings import on_device as on_device
from .settings import run_device as run_device
from .settings import slurm_settings as slurm_settings
from .slurm import LEFT_RUNNING as LEFT_RUNNING
from .slurm import _failed as _failed
from .slurm import _slurm_minutes as _slurm_minutes
from .slurm import _Submitit as _Submitit
from .slurm import partition_time_limit as partition_time_limit
from .tasks import RunFailed as RunFailed
from .tasks import _expected as _expected
from .tasks import _run_task as _run_task
from .tasks import _SubmititTask as _SubmititTask
from .tasks import _Task as _Task
from .tasks import _task_env as _task_env
from .tasks import _tokens as _tokens
from .tasks import code_fingerprint as code_fingerprint

_BACKENDS = {"local": _Local, "ray": _Ray, "submitit": _Submitit}


def _connected(ex: Executor, shared: Sequence) -> Any:
    backend = _BACKENDS[ex.name](ex, shared)
    backend.start()
    return backend


# --- the grid runner -----------------------------------------------------------------------------


def run_grid(
    fn: Callable[[Any], Any],
    items: Sequence,
    executor: str | Executor | None = None,
    workers: int = 2,
    progress: bool = False,
    desc: str = "runs",
    *,
    labels: Sequence[str] | None = None,
    locks: Sequence[str | os.PathLike | None] | None = None,
    shared: Sequence[str | os.PathLike] = (),
    report: bool = True,
    **options: Any,
) -> list:
    """``[fn(item) for item in items]`` on ``executor`` (local, ray or submitit; see the module's
    docstring), in the order given. ``fn`` and the items must be picklable (``fn`` a module-level
    function), and a script calling this needs the usual ``if __name__ == "__main__":`` guard.

    ``progress``: a bar counting finished items, titled ``desc``. ``labels``: the items' names in
    messages. ``locks``: per item a run folder whose lock the task holds while it runs (None: no
    lock). ``shared``: folders a remote executor's workers must see (checked by the preflight).
    A failing item's traceback is printed (``report``) while the others finish; then a
    :class:`GridError` lists every failure. ``options``: the executor's (:data:`OPTIONS`)."""
    ex = executor if isinstance(executor, Executor) else executor_from(executor, workers, **options)
    items = list(items)
    labels = (
        [str(x) for x in labels]
        if labels is not None
        else [f"{desc}[{i}]" for i in range(len(items))]
    )
    locks = list(locks) if locks is not None else [None] * len(items)
    if not len(labels) == len(locks) == len(items):
        raise ValueError("labels and locks need one entry per item")
    if not items:
        return []
    backend = _connected(ex, shared)
    out: list = [None] * len(items)
    failures: list[Failure] = []

    with contextlib.ExitStack() as stack:
        env = tokens = expected = None
        if backend.remote:
            left = ex.options.get("detach")  # detached jobs check the tokens when they start
            tokens = stack.enter_context(_tokens(shared, keep=True) if left else _tokens(shared))
            backend.preflight(tokens)
            env, expected = _task_env(), _expected()
        tasks = [
            _Task(
                fn,
                item,
                None if lock is None else str(Path(lock).absolute()),
                env,
                tokens,
                expected,
            )  # fmt: skip
            for item, lock in zip(items, locks, strict=True)
        ]
        bar = stack.enter_context(
            tqdm(total=len(items), disable=not progress, desc=desc, unit="run")
        )
        for i, outcome in backend.run(tasks):
            if outcome[0] == "ok":
                out[i] = outcome[1]
            else:
                failure = Failure(i, labels[i], *outcome[1:])
                failures.append(failure)
                if report:
                    tqdm.write(
                        f"{desc}: {failure.label} failed on {failure.host}:\n{failure.traceback}",
                        file=sys.stderr,
                    )
            bar.update(1)
    if failures:
        failures.sort(key=lambda f: f.index)
        lines = "\n  ".join(f.line() for f in failures)
        raise GridError(
            f"{len(failures)} of {len(items)} {desc} failed (the others finished; tracebacks "
            f"above):\n  {lines}",
            failures,
            out,
        ) from failures[0].error
    return out


def run_one(
    fn: Callable[[Any], Any],
    item: Any,
    executor: str | Executor | None = None,
    desc: str = "task",
    *,
    lock: str | os.PathLike | None = None,
    shared: Sequence[str | os.PathLike] = (),
    **options: Any,
) -> Any:
    """``fn(item)`` as a grid of one task on ``executor`` (locally: in this process); a failure is
    raised as the task's own exception, the remote traceback added as a note."""
    try:
        return run_grid(
            fn, [item], executor, 1, False, desc, labels=[desc], locks=[lock], shared=shared,
            report=False, **options,
        )[0]  # fmt: skip
    except GridError as err:
        (failure,) = err.failures
        if failure.error is None:
            raise
        if failure.host != "the executor" and failure.error.__traceback__ is None:
            failure.error.add_note(f"traceback on {failure.host}:\n{failure.traceback}")
        raise failure.error from None


def grid_executor(
    executor: str | None = None, workers: int = 2, device: Any = None, **options: Any
) -> tuple[Executor, str]:
    """The :class:`Executor` (:func:`executor_from`) and device (:func:`run_device`) of a grid of
    runs. On CUDA, a local grid needs a GPU here, and a remote task asks for one (Ray hides the
    GPUs from a task that does not): ``gpus_per_task``, default 1."""
    ex = executor_from(executor, workers, **options)
    device = run_device(device)
    if device.startswith("cuda"):
        if ex.name == "local":
            if not torch.cuda.is_available():
                raise ValueError(
                    f"device {device} asked for (--device, or ${DEVICE_ENV}), but torch sees no GPU"
                )
        elif ex.options.get("gpus_per_task") is None:
            ex = dataclasses.replace(ex, options={**ex.options, "gpus_per_task": 1.0})
    return ex, device


def _train_task(args: tuple) -> str:
    train, config, root, device = args
    return str(train(config, progress=False, root=root, device=device).path)


def train_runs(
    train: Callable[..., Any],
    configs: Sequence,
    root: str | os.PathLike | None = None,
    workers: int = 2,
    progress: bool = False,
    desc: str = "runs",
    kind: str | None = None,
    executor: str | None = None,
    device: Any = None,
    **options: Any,
) -> list:
    """Train, as one grid (:func:`run_grid`), every config whose run has not finished: each task
    calls ``train(config, progress=False, root=root, device=device)`` while holding the lock of
    the config's run folder. ``kind``: the run kind (default: each config's ``kind``); ``device``:
    :func:`run_device`, every run's (:func:`on_device`). Remote workers must see ``root`` and, if
    it exists, the datasets folder. Returns every config's finished run
    (:class:`thesis_rl.runs.Run`, its config on that device) in the order given."""
    ex, device = grid_executor(executor, workers, device, **options)
    configs = [on_device(c, device) for c in configs]
    base = Path(root).absolute() if root is not None else runs_dir()
    todo: dict[Path, Any] = {}
    for c in configs:
        k = kind or c.kind
        if find_run(k, c, base) is None:
            todo.setdefault(run_path(k, c, base), c)
    shared = [base] + ([datasets_dir()] if datasets_dir().exists() else [])
    run_grid(
        _train_task, [(train, c, str(base), device) for c in todo.values()], ex,
        progress=progress, desc=desc, labels=[p.name for p in todo], locks=list(todo),
        shared=shared,
    )  # fmt: skip
    return [find_run(kind or c.kind, c, base) for c in configs]


def batch_environment(
    executor: str | None = None,
    workers: int | None = None,
    device: Any = None,
    shared: Sequence[str | os.PathLike] = (),
    **options: Any,
) -> dict[str, str]:
    """Check that ``executor`` can run the chapters' grids (its package, its cluster, the workers'
    view of ``shared``) and return the variables that make every grid of the chapters use it
    (:data:`EXECUTOR_ENV`, :data:`WORKERS_ENV`, :data:`DEVICE_ENV`, :data:`OPTION_ENV`). With
    ``ray`` and no address, a local cluster is started in this process and the chapters join it."""
    ex = executor_from(executor, workers or 2, **options)
    env = {EXECUTOR_ENV: ex.name}
    if workers is not None:
        env[WORKERS_ENV] = str(ex.workers)
    if device is not None:
        env[DEVICE_ENV] = run_device(device)
        if env[DEVICE_ENV].startswith("cuda") and ex.name == "local":
            if not torch.cuda.is_available():
                raise ValueError(f"--device {device}: torch sees no GPU on this machine")
    env.update(
        {
            OPTION_ENV[k]: _option_text(k, v)
            for k, v in ex.options.items()
            if v not in (None, {}, ())
        }
    )
    if ex.name != "local":
        backend = _connected(ex, shared)
        with _tokens(shared) as tokens:
            backend.preflight(tokens)
        if ex.name == "ray" and not ex.options.get("address"):
            env[OPTION_ENV["address"]] = backend.ray.get_runtime_context().gcs_address
    return env
