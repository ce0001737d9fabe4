"""The Ray executor: tasks on a Ray cluster that retry when their worker dies (the runs resume)
(:mod:`thesis_rl.executors`)."""

from __future__ import annotations

import dataclasses
import socket
from collections.abc import Iterator, Sequence

from .settings import INSTALL, PREFLIGHT_TIMEOUT, Executor, ExecutorError
from .tasks import _check_answers, _expected, _outcome, _preflight_task, _run_task, _Task


def _probe(address: str) -> None:
    """Fail fast when nothing listens at a Ray address (``ray.init`` retries for minutes)."""
    if address == "auto":
        return
    client = address.startswith("ray://")
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep:
        host, port = hostport, "10001" if client else "6379"
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except (OSError, ValueError) as exc:
        raise ExecutorError(
            f"no Ray cluster answers at {address} ({exc}): start its head with "
            "`ray start --head --port=6379` and each worker with `ray start --address=HEAD:6379`, "
            "or leave out the address to start a local cluster"
        ) from exc


class _Ray:
    """Tasks on a Ray cluster, at most ``workers`` in flight, one CPU each. A task whose worker
    died (a lost node, the OOM killer) is retried up to ``retries`` times and its run resumes
    from its checkpoint; an exception in the run fails the task, with no retry. The environment
    (:func:`_task_env`) is the tasks' ``runtime_env``."""

    remote = True

    def __init__(self, ex: Executor, shared: Sequence):
        self.ex = ex

    def start(self):
        try:
            import ray
        except ImportError as exc:
            raise ExecutorError(f"the ray executor needs Ray: {INSTALL['ray']}") from exc
        self.ray = ray
        if ray.is_initialized():
            return
        address = self.ex.options.get("address")
        try:
            if address:
                _probe(address)
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.ex.workers, include_dashboard=False, log_to_driver=False)
        except ExecutorError:
            raise
        except Exception as exc:
            what = f"join the Ray cluster at {address}" if address else "start a local Ray cluster"
            raise ExecutorError(f"could not {what}: {exc}") from exc

    def preflight(self, tokens: dict) -> None:
        ray = self.ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        nodes = [n for n in ray.nodes() if n.get("Alive") and n["Resources"].get("CPU", 0) >= 1]
        if not nodes:
            raise ExecutorError("the Ray cluster has no live node with a CPU: start a worker")
        gpus = self.ex.options.get("gpus_per_task") or 0
        have = ray.cluster_resources().get("GPU", 0)
        if gpus > have:
            raise ExecutorError(
                f"each run asks for {gpus:g} GPU but the Ray cluster has {have:g}: start GPU "
                "workers (`ray start --num-gpus=N ...`), or train on the CPU (--device cpu)"
            )
        probe = ray.remote(_preflight_task)
        refs = [
            probe.options(
                num_cpus=0, max_retries=0,
                scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False),
            ).remote(tokens)
            for n in nodes
        ]  # fmt: skip
        try:
            answers = ray.get(refs, timeout=PREFLIGHT_TIMEOUT)
        except Exception as exc:
            raise ExecutorError(
                f"the preflight task failed on the Ray workers ({type(exc).__name__}: {exc}); every "
                "node needs this project installed, the same version as here"
            ) from exc
        _check_answers(answers, tokens, _expected())

    def run(self, tasks: list[_Task]) -> Iterator[tuple[int, tuple]]:
        ray = self.ray
        gpus = self.ex.options.get("gpus_per_task") or 0
        env = next((t.env for t in tasks if t.env), None)
        remote = ray.remote(_run_task).options(
            num_cpus=1, num_gpus=gpus, max_retries=self.ex.options.get("retries") or 0,
            retry_exceptions=False, **({"runtime_env": {"env_vars": env}} if env else {}),
        )  # fmt: skip
        queue, pending = list(enumerate(tasks))[::-1], {}
        try:
            while queue or pending:
                while queue and len(pending) < self.ex.workers:
                    i, task = queue.pop()
                    pending[remote.remote(dataclasses.replace(task, env=None))] = i
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    yield pending.pop(ref), _outcome(lambda ref=ref: ray.get(ref))
        finally:
            for ref in pending:
                ray.cancel(ref)
