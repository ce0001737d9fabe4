"""The run cache as a user sees it: list the runs, show one, export their curves.

Every run lives in a folder ``<kind>-<hash>`` under ``runs/`` (``build/runs/`` for the smoke profile;
:mod:`thesis_rl.runs`), holding ``config.json``, ``metrics.jsonl`` (one row per evaluation),
checkpoints and, once finished, ``summary.json``. This module reads that layout and nothing else:

- :func:`list_runs` gives each run's kind, hash, status (``finished``, ``partial`` or ``locked``: a
  process holds its lock now), training seconds and the config fields that tell it apart from the
  other runs of its kind;
- :func:`find_cached_run` resolves a folder name, a hash or a unique prefix of one;
- :func:`export_tensorboard` writes a run's curves as TensorBoard event files into the run folder
  (``tensorboard/``), with the config as text and hyperparameters, so that ``tensorboard --logdir
  runs/`` shows every exported run; :func:`export_csv` writes ``metrics.csv`` beside the metrics.

Export, not logging during training: the metrics file is the record the chapters and the resumable
loops read, the event files are derived from it at any time (finished or partial runs alike), and
the training loops stay free of a second writer.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch.utils.tensorboard import SummaryWriter

from ._io import atomic_write_text
from .paths import check_profile, runs_dir, runs_root
from .runs import LOCK

#: Folder inside a run that :func:`export_tensorboard` writes.
TENSORBOARD_DIR = "tensorboard"
#: Metric rows' keys that are the x axis of the curves, in order of preference.
STEP_KEYS = ("updates", "step")


class RunNotFound(LookupError):
    """No run, or more than one, matches what the user named."""


@dataclass(frozen=True)
class CachedRun:
    """One run folder as :func:`list_runs` reads it."""

    path: Path
    kind: str
    hash: str
    status: str
    train_seconds: float | None
    config: Mapping[str, Any]

    @property
    def name(self) -> str:
        """The folder's name, ``<kind>-<hash>``."""
        return self.path.name


def cache_root(profile: str | None = None) -> Path:
    """Where the runs of ``profile`` are cached: ``build/runs`` at smoke, ``runs/`` (or
    ``$THESIS_RL_RUNS``) at quick and full, which share it (their runs differ by their budgets)."""
    if profile is None:
        return runs_dir()
    return runs_root(check_profile(profile)) or runs_dir()


def _split_name(name: str) -> tuple[str, str]:
    kind, _, digest = name.rpartition("-")
    return kind, digest


def _status(path: Path) -> str:
    if (path / "summary.json").exists():
        return "finished"
    if (path / LOCK).exists():
        return "locked"
    return "partial"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _read_run(path: Path) -> CachedRun | None:
    config = _read_json(path / "config.json")
    if not isinstance(config, dict):
        return None  # not a run folder (or one whose creation was interrupted)
    kind, digest = _split_name(path.name)
    summary = _read_json(path / "summary.json") if (path / "summary.json").exists() else None
    seconds = summary.get("train_seconds") if isinstance(summary, dict) else None
    return CachedRun(path, kind, digest, _status(path), seconds, config)


def list_runs(root: str | Path | None = None, kind: str | None = None) -> list[CachedRun]:
    """Every run folder under ``root`` (default ``runs/``), sorted by kind then hash; ``kind``
    keeps the runs whose kind is it or starts with it (``car`` keeps ``car-ddacvar``)."""
    root = Path(root) if root is not None else runs_dir()
    if not root.is_dir():
        return []
    runs = [r for p in sorted(root.iterdir()) if p.is_dir() and (r := _read_run(p)) is not None]
    if kind is not None:
        runs = [r for r in runs if r.kind == kind or r.kind.startswith(kind + "-")]
    return sorted(runs, key=lambda r: (r.kind, r.hash))


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{"agent_config.alpha": 0.1, ...}``; lists stay values."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def distinguishing_fields(runs: Sequence[CachedRun]) -> dict[str, dict[str, Any]]:
    """For each run (by folder name), the config fields whose values differ among the runs of its
    kind in ``runs``: what tells it apart (a kind with one run shows none)."""
    by_kind: dict[str, list[CachedRun]] = {}
    for run in runs:
        by_kind.setdefault(run.kind, []).append(run)
    out = {}
    for group in by_kind.values():
        flat = [flatten(r.config) for r in group]
        keys = sorted(set().union(*flat))
        varying = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flat}) > 1]
        for run, f in zip(group, flat, strict=True):
            out[run.name] = {k: f.get(k) for k in varying}
    return out


def runs_table(runs: Sequence[CachedRun]) -> str:
    """The runs as a plain-text table: kind, hash, status, train seconds, distinguishing fields."""
    fields = distinguishing_fields(runs)
    rows = [("kind", "hash", "status", "train s", "config (fields that differ within the kind)")]
    for run in runs:
        seconds = "–" if run.train_seconds is None else f"{run.train_seconds:.0f}"
        shown = " ".join(f"{k.rsplit('.', 1)[-1]}={_short(v)}" for k, v in fields[run.name].items())
        rows.append((run.kind, run.hash, run.status, seconds, shown))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4] for r in rows]
    return "\n".join(line.rstrip() for line in lines)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return json.dumps(value) if isinstance(value, list | dict) else str(value)


def find_cached_run(name: str, root: str | Path | None = None) -> CachedRun:
    """The run named by its folder name, its hash, or a unique prefix of either."""
    runs = list_runs(root)
    exact = [r for r in runs if name in (r.name, r.hash)]
    found = exact or [r for r in runs if r.name.startswith(name) or r.hash.startswith(name)]
    where = Path(root) if root is not None else runs_dir()
    if not found:
        raise RunNotFound(f"no run {name!r} under {where}: `thesis-rl runs list` shows them")
    if len(found) > 1:
        names = ", ".join(r.name for r in found[:6])
        raise RunNotFound(f"{name!r} names {len(found)} runs under {where} ({names}): give more")
    return found[0]


def metrics(run: CachedRun) -> list[dict]:
    """The run's metric rows (empty when it logged none yet)."""
    path = run.path / "metrics.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _scalars(row: Mapping[str, Any]) -> dict[str, float]:
    return {
        k: float(v)
        for k, v in row.items()
        if isinstance(v, int | float) and not isinstance(v, bool) and k not in STEP_KEYS
    }


def _step(row: Mapping[str, Any], index: int) -> int:
    for key in STEP_KEYS:
        if isinstance(row.get(key), int | float):
            return int(row[key])
    return index


def show_run(run: CachedRun) -> str:
    """One run as text: where it is, its status, config, summary (scalars) and last record."""
    summary = _read_json(run.path / "summary.json")
    rows = metrics(run)
    parts = [
        f"run     {run.name}",
        f"folder  {run.path}",
        f"status  {run.status}" + (f", {len(rows)} records" if rows else ", no records yet"),
        "",
        "config:",
        json.dumps(run.config, indent=2, sort_keys=True),
    ]
    if isinstance(summary, dict):
        flat = {k: v for k, v in flatten(summary).items() if not isinstance(v, list)}
        parts += ["", "summary (scalars):", json.dumps(flat, indent=2, sort_keys=True)]
    if rows:
        parts += ["", "last record:", json.dumps(rows[-1], indent=2, sort_keys=True)]
    return "\n".join(parts)


def export_csv(run: CachedRun) -> Path:
    """Write the run's metric rows as ``metrics.csv`` in its folder (atomic); returns the path."""
    rows = metrics(run)
    keys = sorted(set().union(*rows)) if rows else []
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=keys, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(run.path / "metrics.csv", buffer.getvalue())


def export_tensorboard(run: CachedRun) -> Path:
    """Write the run's curves as TensorBoard event files into ``<run>/tensorboard/``: every numeric
    metric as a scalar against its updates (or steps), the config as text, and its scalar fields as
    hyperparameters with the last record's metrics. A second export replaces the first whole (the
    files are written in a temporary folder, then moved into place)."""
    rows = metrics(run)
    target = run.path / TENSORBOARD_DIR
    staging = Path(tempfile.mkdtemp(prefix=f".{TENSORBOARD_DIR}.", dir=run.path))
    try:
        with SummaryWriter(log_dir=str(staging)) as writer:
            for i, row in enumerate(rows):
                step = _step(row, i)
                for key, value in _scalars(row).items():
                    writer.add_scalar(key, value, step)
            text = json.dumps(run.config, indent=2, sort_keys=True)
            writer.add_text("config", "```\n" + text + "\n```")
            hparams = {
                k: v
                for k, v in flatten(run.config).items()
                if isinstance(v, int | float | str | bool)
            }
            final = {f"final/{k}": v for k, v in _scalars(rows[-1]).items()} if rows else {}
            writer.add_hparams(hparams, final, run_name=".")
        old = run.path / f".{TENSORBOARD_DIR}.old"
        if target.exists():
            target.rename(old)
        staging.rename(target)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def export_runs(runs: Iterable[CachedRun], fmt: str) -> list[Path]:
    """:func:`export_tensorboard` or :func:`export_csv` (``fmt``) for each of ``runs``."""
    exporters = {"tensorboard": export_tensorboard, "csv": export_csv}
    if fmt not in exporters:
        raise ValueError(f"unknown export format {fmt!r}: use tensorboard or csv")
    return [exporters[fmt](run) for run in runs]
