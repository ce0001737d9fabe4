"""Run folders keyed by a hash of the run's config: config, metrics table, artefacts, a done marker.

``runs/<kind>-<hash>/`` holds ``config.json``, ``metrics.jsonl`` (one row per evaluation),
artefacts such as checkpoints, and ``summary.json`` once the run has finished. A run is a pure function
of its config (seed included), so a finished run with the same config is reused instead of retrained.
The hash is taken from the config's identity, which :mod:`thesis_rl.identity` decides field by
field. Every file is written atomically (temporary file, then rename). While a grid's task trains a
run, the folder also holds ``lock`` (:func:`thesis_rl.locks.run_lock`), so that two grids never
train one config at once; a process that lost that lock raises :class:`thesis_rl.locks.LockLost`
before its next write.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import socket
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from ._io import atomic_write, atomic_write_json, atomic_write_text
from .identity import _to_jsonable, canonical_config, config_hash, same_identity
from .locks import LOCK as LOCK  # the lock's name in a run folder, for readers of run folders
from .locks import check_held
from .paths import runs_dir

#: a training run's resumable state, while it trains (the finished run drops it)
CHECKPOINT = "checkpoint.pt"


class NonFiniteLossError(FloatingPointError):
    """A training loss became NaN or infinite; the run stopped and kept its last good checkpoint."""


class TrainingInterrupted(RuntimeError):
    """Raised by a training loop called with ``interrupt_after=n``: a stand-in for a killed process in tests."""


class Run:
    """One run folder. Create it with :func:`get_run`."""

    def __init__(self, path: Path, config: dict):
        self.path = path
        self.config = config

    def __repr__(self) -> str:
        return f"Run({self.path})"

    @property
    def done(self) -> bool:
        """True once :meth:`finish` has written ``summary.json``."""
        return (self.path / "summary.json").exists()

    def file(self, name: str) -> Path:
        """Path of an artefact inside the run folder."""
        return self.path / name

    # --- metrics -------------------------------------------------------------------------------
    def metrics(self) -> list[dict]:
        """All metric rows logged so far (empty if none)."""
        f = self.path / "metrics.jsonl"
        if not f.exists():
            return []
        return [json.loads(line) for line in f.read_text().splitlines() if line.strip()]

    def write_metrics(self, rows: list[dict]) -> None:
        """Replace the metrics table with ``rows`` (atomic)."""
        text = "".join(json.dumps(_to_jsonable(r), sort_keys=True) + "\n" for r in rows)
        check_held(self.path)
        atomic_write_text(self.path / "metrics.jsonl", text)

    def log(self, row: Mapping[str, Any]) -> None:
        """Append one metrics row (rewrites the table atomically; tables are small)."""
        self.write_metrics([*self.metrics(), dict(row)])

    # --- artefacts -----------------------------------------------------------------------------
    def save_json(self, name: str, obj: Any) -> Path:
        """Write a JSON artefact atomically."""
        check_held(self.path)
        return atomic_write_json(self.path / name, _to_jsonable(obj))

    def load_json(self, name: str) -> Any:
        """Read a JSON artefact."""
        return json.loads((self.path / name).read_text())

    def save_torch(self, name: str, obj: Any) -> Path:
        """``torch.save`` an artefact atomically (a checkpoint is never half-written)."""

        def save(tmp: Path) -> None:
            torch.save(obj, tmp)
            check_held(self.path)  # last thing before the rename puts it in place

        return atomic_write(self.path / name, save)

    def load_torch(self, name: str, map_location: Any = "cpu") -> Any:
        """``torch.load`` an artefact written by :meth:`save_torch`."""
        return torch.load(self.path / name, map_location=map_location, weights_only=False)

    # --- resuming ------------------------------------------------------------------------------
    def resume(self, restore: Callable[[Any], int]) -> bool:
        """Go on from the checkpoint where there is one: ``restore`` gets its state, puts it back
        and returns how many metric rows it covers; rows logged after it are dropped (training
        logs them again). Without a checkpoint the metrics table starts empty. True if resumed."""
        if not self.file(CHECKPOINT).exists():
            self.write_metrics([])
            return False
        n_rows = restore(self.load_torch(CHECKPOINT))
        self.write_metrics(self.metrics()[:n_rows])
        return True

    def checkpoint(self, state: Any) -> None:
        """Save the training state :meth:`resume` reads (atomically)."""
        self.save_torch(CHECKPOINT, state)

    def drop_checkpoint(self) -> None:
        """Remove the checkpoint once the run has finished (it keeps only its final artefacts)."""
        self.file(CHECKPOINT).unlink(missing_ok=True)

    def progress_bar(self, total: int, initial: int, progress: bool, unit: str = "step") -> tqdm:
        """The training loop's bar, named after the run folder (hidden unless ``progress``)."""
        return tqdm(
            total=total, initial=initial, disable=not progress, desc=self.path.name, unit=unit,
            mininterval=1.0,
        )  # fmt: skip

    def finish(self, summary: Mapping[str, Any], device: Any = None) -> None:
        """Mark the run finished with its summary; a later :func:`find_run` will reuse it.
        ``device``: the device it trained on; given, the summary also records its
        :func:`provenance`."""
        extra = {} if device is None else {"provenance": provenance(device)}
        self.save_json("summary.json", {**summary, **extra})

    def summary(self) -> dict:
        """The summary written by :meth:`finish`."""
        if not self.done:
            raise FileNotFoundError(f"run {self.path} has not finished (no summary.json)")
        return self.load_json("summary.json")


def cpu_model() -> str:
    """The CPU's model name (Linux's ``/proc/cpuinfo``; elsewhere what :mod:`platform` says)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def provenance(device: Any) -> dict[str, Any]:
    """Where a run trained: its device (with the GPU's name on CUDA), torch's version, the host
    and its CPU model, for its summary (the numbers of another device or torch may differ in
    their last bits)."""
    dev = torch.device(device)
    out = {
        "device": str(dev),
        "torch": torch.__version__,
        "host": socket.gethostname(),
        "cpu": cpu_model(),
    }
    if dev.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(dev)
    return out


def run_path(kind: str, config: Any, root: str | os.PathLike | None = None) -> Path:
    """Where the run of ``kind`` with ``config`` lives."""
    if not kind or "/" in kind or kind.startswith("."):
        raise ValueError(f"run kind must be a plain name like 'car-ddacvar', got {kind!r}")
    return Path(root or runs_dir()) / f"{kind}-{config_hash(config)}"


def get_run(kind: str, config: Any, root: str | os.PathLike | None = None) -> Run:
    """The run folder for ``config``, created (with ``config.json``) if new."""
    data = canonical_config(config)
    path = run_path(kind, config, root)
    cfg_file = path / "config.json"
    if cfg_file.exists():
        stored = json.loads(cfg_file.read_text())
        if stored != data and not same_identity(config, stored):
            raise RuntimeError(
                f"run folder {path} holds a different config (hash collision or edited file); "
                "delete the folder to start afresh"
            )
    else:
        path.mkdir(parents=True, exist_ok=True)
        atomic_write_json(cfg_file, data)
    return Run(path, data)


def find_run(kind: str, config: Any, root: str | os.PathLike | None = None) -> Run | None:
    """The finished run for ``config``, or ``None`` if it has not been run to the end."""
    path = run_path(kind, config, root)
    if (path / "summary.json").exists():
        return Run(path, canonical_config(config))
    return None
