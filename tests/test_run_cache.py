"""The run cache as a user sees it (thesis_rl.run_cache, `thesis-rl runs`): listing, showing, and the
curves exported to TensorBoard, read back with TensorBoard's own reader."""

from __future__ import annotations

import csv

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from thesis_rl import run_cache
from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.app.cli import main
from thesis_rl.car.loop import CarRunConfig, TrainingInterrupted, train_car
from thesis_rl.runs import LOCK

torch.set_num_threads(1)


def _config(**kw) -> CarRunConfig:
    """A tiny Car run (seconds): 30-step episodes, small networks."""
    base = dict(
        penalty_prob=0.2, max_steps=30, total_steps=420, warmup_steps=100, eval_every=2,
        eval_episodes=20, final_eval_episodes=50,
        agent_config=DDACVaRConfig(alpha=0.1, batch_size=32, critic_hidden=32, actor_hidden=(32, 32)),
    )  # fmt: skip
    base.update(kw)
    return CarRunConfig(**base)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """Three runs: one finished, one interrupted (partial), one interrupted whose lock is held."""
    root = tmp_path_factory.mktemp("runs")
    finished = train_car(_config(), progress=False, device="cpu", root=root)
    for seed in (1, 2):
        with pytest.raises(TrainingInterrupted):
            train_car(_config(seed=seed), progress=False, device="cpu", root=root,
                      checkpoint_every=2, interrupt_after=3)  # fmt: skip
    locked = next(p for p in root.iterdir() if p.is_dir() and p != finished.path and
                  _config(seed=2).seed == run_cache._read_json(p / "config.json")["seed"])  # fmt: skip
    (locked / LOCK).write_text("{}")
    return root, finished


def test_list_shows_each_run_with_its_status_and_what_tells_it_apart(cache):
    root, finished = cache
    runs = run_cache.list_runs(root)
    assert [r.status for r in sorted(runs, key=lambda r: r.config["seed"])] == [
        "finished", "partial", "locked"
    ]  # fmt: skip
    assert {r.kind for r in runs} == {"car-ddacvar"}
    done = next(r for r in runs if r.status == "finished")
    assert done.path == finished.path and done.train_seconds == finished.summary()["train_seconds"]
    assert run_cache.distinguishing_fields(runs)[done.name] == {"seed": 0}
    table = run_cache.runs_table(runs)
    assert all(r.hash in table for r in runs) and "seed=2" in table
    assert run_cache.list_runs(root, kind="offline") == []
    assert len(run_cache.list_runs(root, kind="car")) == 3


def test_find_and_show(cache, capsys):
    root, finished = cache
    name = finished.path.name
    assert run_cache.find_cached_run(name[-12:-6], root).path == finished.path
    with pytest.raises(run_cache.RunNotFound, match="runs list"):
        run_cache.find_cached_run("no-such-run", root)
    with pytest.raises(run_cache.RunNotFound, match="give more"):
        run_cache.find_cached_run("car", root)
    assert main(["runs", "show", name, "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert name in out and "status  finished" in out and '"penalty_prob": 0.2' in out
    assert '"eval_mean"' in out  # the last record
    assert main(["runs", "show", "zzz", "--root", str(root)]) == 2
    assert "no run 'zzz'" in capsys.readouterr().err


def test_tensorboard_export_reads_back_with_tensorboards_reader(cache, capsys):
    root, finished = cache
    assert main(["runs", "export", finished.path.name, "--root", str(root)]) == 0
    assert "tensorboard --logdir" in capsys.readouterr().out
    events = EventAccumulator(str(finished.path / run_cache.TENSORBOARD_DIR))
    events.Reload()
    rows = finished.metrics()
    assert len(rows) >= 3
    curve = events.Scalars("eval_mean")
    assert [e.step for e in curve] == [r["updates"] for r in rows]
    assert [e.value for e in curve] == pytest.approx([r["eval_mean"] for r in rows], rel=1e-6)
    assert "critic_loss" in events.Tags()["scalars"]
    assert "config/text_summary" in events.Tags()["tensors"]
    # a second export replaces the first whole: one event file with the curves, not two
    run_cache.export_tensorboard(run_cache.find_cached_run(finished.path.name, root))
    again = EventAccumulator(str(finished.path / run_cache.TENSORBOARD_DIR))
    again.Reload()
    assert len(again.Scalars("eval_mean")) == len(rows)


def test_csv_export_and_bad_format(cache):
    root, finished = cache
    run = run_cache.find_cached_run(finished.path.name, root)
    path = run_cache.export_csv(run)
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(finished.metrics())
    assert float(rows[-1]["eval_mean"]) == pytest.approx(finished.metrics()[-1]["eval_mean"])
    with pytest.raises(ValueError, match="tensorboard or csv"):
        run_cache.export_runs([run], "parquet")


def test_runs_list_on_the_smoke_cache_lists_every_run_of_the_smoke_batch(smoke_batch_root, capsys):
    folders = [p for p in run_cache.cache_root("smoke").iterdir() if (p / "config.json").exists()]
    assert folders, "the smoke batch trains runs"
    assert main(["runs", "list", "--profile", "smoke"]) == 0
    out = capsys.readouterr().out
    assert all(p.name.rsplit("-", 1)[1] in out for p in folders)
    assert f"{len(folders)} runs under" in out
