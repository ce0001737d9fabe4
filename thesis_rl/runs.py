"""Run folders keyed by a hash of the run's config: config, metrics table, artefacts, a done marker.

``runs/<kind>-<hash>/`` holds ``config.json``, ``metrics.jsonl`` (one row per evaluation),
artefacts such as checkpoints, and ``summary.json`` once the run has finished. A run is a pure function
of its config (seed included), so a finished run with the same config is reused instead of retrained.
Every file is written atomically (temporary file, then rename). While a grid's task trains a run, the
folder also holds ``lock`` (:func:`thesis_rl.locks.run_lock`), so that two grids never train one
config at once; a process that lost that lock raises :class:`thesis_rl.locks.LockLost` before its
next write.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ._io import atomic_write, atomic_write_json, atomic_write_text
from .locks import LOCK as LOCK  # the lock's name in a run folder, for readers of run folders
from .locks import check_held
from .paths import runs_dir


def _to_jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {k: _to_jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, Mapping):
        return {str(k): _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy / torch scalars
        return obj.item()
    if isinstance(obj, float | int | str | bool) or obj is None:
        return obj
    raise TypeError(f"config value {obj!r} of type {type(obj).__name__} is not JSON-serialisable")


def canonical_config(config: Any) -> dict:
    """The config (a dataclass or mapping) as plain JSON data."""
    data = _to_jsonable(config)
    if not isinstance(data, dict):
        raise TypeError(
            f"a run config must be a dataclass or a mapping, got {type(config).__name__}"
        )
    return data


#: Rules that map a config's canonical data to the layout its run hash was first defined on. When a
#: field moves (say from the run's config into the agent's), its module registers a rule that puts
#: it back for hashing, so finished runs keep their folders and results files keep naming them.
_HASH_LAYOUTS: list[Callable[[dict], dict]] = []


def register_hash_layout(rule: Callable[[dict], dict]) -> Callable[[dict], dict]:
    """Register ``rule``: it receives every (nested) mapping of a config's canonical data, inner
    ones first, and returns it unchanged unless it recognises it. Usable as a decorator."""
    if rule not in _HASH_LAYOUTS:
        _HASH_LAYOUTS.append(rule)
    return rule


def hash_layout(data: Any) -> Any:
    """``data`` (canonical config data) in the layout the run hashes are defined on."""
    if isinstance(data, dict):
        out = {k: hash_layout(v) for k, v in data.items()}
        for rule in _HASH_LAYOUTS:
            out = rule(out)
        return out
    if isinstance(data, list):
        return [hash_layout(v) for v in data]
    return data


def config_hash(config: Any, length: int = 12) -> str:
    """A stable hex digest of the config: key order and tuple-vs-list do not matter, and fields
    that moved since hashing began count where they were (:func:`register_hash_layout`)."""
    data = hash_layout(canonical_config(config))
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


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
        import torch

        def save(tmp: Path) -> None:
            torch.save(obj, tmp)
            check_held(self.path)  # last thing before the rename puts it in place

        return atomic_write(self.path / name, save)

    def load_torch(self, name: str, map_location: Any = "cpu") -> Any:
        """``torch.load`` an artefact written by :meth:`save_torch`."""
        import torch

        return torch.load(self.path / name, map_location=map_location, weights_only=False)

    def finish(self, summary: Mapping[str, Any]) -> None:
        """Mark the run finished with its summary; a later :func:`find_run` will reuse it."""
        self.save_json("summary.json", dict(summary))

    def summary(self) -> dict:
        """The summary written by :meth:`finish`."""
        if not self.done:
            raise FileNotFoundError(f"run {self.path} has not finished (no summary.json)")
        return self.load_json("summary.json")


def run_parallel(
    fn: Callable[[Any], Any],
    items: list,
    workers: int = 2,
    progress: bool = False,
    desc: str = "runs",
) -> list:
    """``[fn(item) for item in items]`` as one grid of :func:`thesis_rl.executors.run_grid` on the
    executor ``$THESIS_RL_EXECUTOR`` names (default: ``workers`` local processes; 1: this process),
    with an optional bar counting finished items. ``fn`` and the items must be picklable, and a
    script calling this needs the usual ``if __name__ == "__main__":`` guard (notebooks do not)."""
    from .executors import run_grid

    return run_grid(fn, items, workers=workers, progress=progress, desc=desc)


def run_path(kind: str, config: Any, root: str | os.PathLike | None = None) -> Path:
    """Where the run of ``kind`` with ``config`` lives."""
    if not kind or "/" in kind or kind.startswith("."):
        raise ValueError(f"run kind must be a plain name like 'car-ddacvar', got {kind!r}")
    return Path(root or runs_dir()) / f"{kind}-{config_hash(config)}"


def get_run(kind: str, config: Any, root: str | os.PathLike | None = None) -> Run:
    """The run folder for ``config``, created (with ``config.json``) if new."""
    data = canonical_config(config)
    path = run_path(kind, data, root)
    cfg_file = path / "config.json"
    if cfg_file.exists():
        stored = json.loads(cfg_file.read_text())
        if hash_layout(stored) != hash_layout(data):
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
