"""The submitit executor: one Slurm job array per grid whose jobs requeue on preemption, any
Slurm parameter, and grids a driver leaves running and collects later
(:mod:`thesis_rl.executors`)."""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from .._io import atomic_write_text
from ..locks import pid_alive
from ..paths import runs_dir
from .settings import DEFAULT_TIME_LIMIT, INSTALL, Detached, Executor, ExecutorError
from .tasks import (
    RunFailed,
    _check_answers,
    _expected,
    _failure_file,
    _outcome,
    _preflight_task,
    _SubmititTask,
    _Task,
)


def _slurm_minutes(text: str) -> int | None:
    """A Slurm time (``2-00:00:00``, ``4:00:00``, ``30:00``, ``90``, ``1-12``) in whole minutes;
    None for ``UNLIMITED``, ``NONE`` or anything else."""
    days, sep, rest = text.strip().partition("-")
    if not sep:
        days, rest = "0", days
    try:
        d, nums = int(days), [int(x) for x in rest.split(":")]
    except ValueError:
        return None
    if sep:  # days-hours[:minutes[:seconds]]
        h, m, sec = (nums + [0, 0])[:3]
    else:  # minutes, minutes:seconds, hours:minutes:seconds
        h, m, sec = {1: (0, *nums, 0), 2: (0, *nums), 3: tuple(nums)}.get(len(nums), (0, 0, 0))
    minutes = d * 1440 + h * 60 + m + (1 if sec else 0)
    return minutes if minutes > 0 and len(nums) <= 3 else None


def partition_time_limit(partition: str | None) -> int | None:
    """The time limit, in minutes, a job on ``partition`` (else the default partition) gets when it
    asks for none: the partition's DefaultTime, else its MaxTime, as ``scontrol`` reports them
    (Slurm's own rule); None when Slurm does not say or the partition has no limit."""
    cmd = ["scontrol", "--oneliner", "show", "partition", *([partition] if partition else [])]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    for line in out.splitlines():
        fields = dict(tok.split("=", 1) for tok in line.split() if "=" in tok)
        if partition is None and fields.get("Default") != "YES":
            continue
        for key in ("DefaultTime", "MaxTime"):
            minutes = _slurm_minutes(fields.get(key, ""))
            if minutes is not None:
                return minutes
        return None
    return None


class _Submitit:
    """The grid's runs as one Slurm job array through submitit (at most ``workers`` array tasks
    running, ``slurm_array_parallelism``); with ``cluster="local"``, which has no arrays, at most
    ``workers`` local jobs at a time. Each job is a :class:`_SubmititTask`: requeued when
    preempted or timed out, its run resuming from its checkpoint."""

    remote = True

    def __init__(self, ex: Executor, shared: Sequence):
        self.ex = ex
        folder = ex.options.get("folder")  # job files and logs: on the shared storage too
        if folder:
            self.folder = Path(folder).absolute()
        else:
            self.folder = Path(shared[0] if shared else runs_dir()).absolute() / ".submitit"

    def start(self) -> None:
        try:
            import submitit
        except ImportError as exc:
            raise ExecutorError(
                f"the submitit executor needs submitit: {INSTALL['submitit']}"
            ) from exc
        o = self.ex.options
        self.slurm = o["cluster"] == "slurm"
        if self.slurm and shutil.which("sbatch") is None:
            raise ExecutorError(
                "the submitit executor submits Slurm jobs, but there is no `sbatch` here: run "
                "from a Slurm login node, or set THESIS_RL_SUBMITIT_CLUSTER=local to run the jobs "
                "as processes of this machine"
            )
        self.executor = submitit.AutoExecutor(folder=str(self.folder / "%j"), cluster=o["cluster"])
        limit = o.get("time_limit")
        if limit is None and self.slurm:
            limit = partition_time_limit(o.get("partition"))
            if limit is None:
                print(
                    f"Slurm does not say a time limit for partition {o.get('partition') or '(default)'}"
                    f": each job asks for {DEFAULT_TIME_LIMIT} minutes (--time-limit to change)",
                    file=sys.stderr,
                )
        params: dict[str, Any] = {"name": "thesis-rl", "timeout_min": limit or DEFAULT_TIME_LIMIT}
        params["cpus_per_task"] = 1
        if o.get("gpus_per_task"):
            params["gpus_per_node"] = math.ceil(o["gpus_per_task"])
        if self.slurm:
            params["slurm_array_parallelism"] = self.ex.workers
            if o.get("partition"):
                params["slurm_partition"] = o["partition"]
            if o.get("slurm_set"):
                params["slurm_additional_parameters"] = dict(o["slurm_set"])
            if o.get("slurm_setup"):
                params["slurm_setup"] = list(o["slurm_setup"])
        self.executor.update_parameters(**params)
        self.poll = 0.2 if not self.slurm else 5.0

    def preflight(self, tokens: dict) -> None:
        if not self.slurm:
            return  # this machine's processes (each task checks its view again anyway)
        job = self.executor.submit(_preflight_task, tokens)
        print(f"waiting for the preflight job {job.job_id} (Slurm's queue)", file=sys.stderr)
        try:
            answer = job.result()
        except Exception as exc:
            raise ExecutorError(
                f"the preflight job failed ({type(exc).__name__}: {exc}); its log is under "
                f"{self.folder}"
            ) from exc
        _check_answers([answer], tokens, _expected())

    def run(self, tasks: list[_Task]) -> Iterator[tuple[int, tuple]]:
        detach = bool(self.ex.options.get("detach"))
        if detach and any(t.lock is None for t in tasks):
            raise ValueError("a detached grid needs a run folder per task (its locks)")
        left = self._left_running()  # an earlier command's: waited for, never cancelled here
        pending = {left[t.lock]: i for i, t in enumerate(tasks) if t.lock in left}
        theirs = set(pending)
        new = [(i, _SubmititTask(t)) for i, t in enumerate(tasks) if t.lock not in left]
        if pending:
            print(
                f"waiting for {len(pending)} jobs an earlier command left running", file=sys.stderr
            )
        queue = []
        if self.slurm or detach:  # one array (Slurm starts at most `workers` of its tasks at once)
            jobs = self.executor.submit_array([job for _, job in new]) if new else []
            pending.update({job: i for job, (i, _) in zip(jobs, new, strict=True)})
        else:  # submitit's local executor has no arrays: at most `workers` jobs at a time
            queue = new[::-1]
        if detach:
            self._note_left({tasks[i].lock: str(job.job_id) for job, i in pending.items()})
            ids = sorted({str(job.job_id).split("_")[0] for job in pending})
            raise Detached(
                f"{len(pending)} jobs left running (job {', '.join(ids)}; logs under "
                f"{self.folder}): run the same command again to collect them"
            )
        collected: set = set()
        try:
            while queue or pending:
                while queue and len(pending) < self.ex.workers:
                    i, job = queue.pop()
                    pending[self.executor.submit(job)] = i
                done = [job for job in pending if job.done()]
                if not done:
                    time.sleep(self.poll)
                for job in done:
                    i = pending.pop(job)
                    yield i, _outcome(job.result, functools.partial(_failed, job))
                    collected.add(tasks[i].lock)
        finally:
            for job in set(pending) - theirs:
                with contextlib.suppress(Exception):
                    job.cancel(check=False)
            if left:
                self._note_left({}, collected)

    # --- jobs left running by a detached grid: <folder>/left-running.json, {run folder: job id} --
    def _read_left(self) -> dict[str, str]:
        try:
            left = json.loads((self.folder / LEFT_RUNNING).read_text())
        except (OSError, ValueError):
            return {}
        return left if isinstance(left, dict) else {}

    def _left_running(self) -> dict[str, Any]:
        """The jobs an earlier detached grid left, that have not ended: {run folder: job}."""
        import submitit

        left, jobs = self._read_left(), {}
        for lock, job_id in left.items():
            if self.slurm:
                job = submitit.SlurmJob(folder=self.folder / "%j", job_id=job_id)
            else:
                job = _LocalJobLeft(submitit.LocalJob(folder=self.folder / "%j", job_id=job_id))
            if not job.done():
                jobs[lock] = job
        return jobs

    def _note_left(self, jobs: dict[str, str], collected: set = frozenset()) -> None:
        """Add ``jobs`` to the file of jobs left running, and drop the runs ``collected``."""
        left = {k: v for k, v in {**self._read_left(), **jobs}.items() if k not in collected}
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.folder / LEFT_RUNNING, json.dumps(left, indent=1, sort_keys=True))


#: The file in the submitit folder naming the jobs a detached grid left running.
LEFT_RUNNING = "left-running.json"


class _LocalJobLeft:
    """A job of submitit's local executor that an earlier process started: its controller's pid
    is its id, so it runs while that pid lives (the job object of another process cannot poll it)."""

    def __init__(self, job: Any):
        self.job, self.paths, self.job_id = job, job.paths, job.job_id

    def done(self) -> bool:
        return self.paths.result_pickle.exists() or not pid_alive(int(self.job_id))

    def result(self) -> Any:
        return self.job.result()

    def cancel(self, check: bool = False) -> None:
        with contextlib.suppress(OSError):
            os.kill(int(self.job_id), signal.SIGINT)


def _failed(job: Any) -> RunFailed | None:
    """The :class:`RunFailed` a failed job left beside its result file, if any."""
    try:
        failed = pickle.loads(_failure_file(job.paths.result_pickle).read_bytes())
    except Exception:
        return None
    return failed if isinstance(failed, RunFailed) else None
