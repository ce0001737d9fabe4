"""Atomic writes, paths and profiles, save_figure, run folders and the command line."""

from __future__ import annotations

import json

import matplotlib.pyplot as plt
import pytest

from thesis_rl import _io, paths, plots, runs
from thesis_rl.app import batch
from thesis_rl.app.cli import main


@pytest.fixture
def root(tmp_path, monkeypatch):
    """A throw-away project root, so nothing here touches the real figures/ or runs/."""
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    monkeypatch.delenv("THESIS_RL_RUNS", raising=False)
    return tmp_path


def test_atomic_write_replaces_whole_file(tmp_path):
    target = tmp_path / "a" / "f.txt"
    _io.atomic_write_text(target, "first")
    _io.atomic_write_text(target, "second")
    assert target.read_text() == "second"
    assert [p.name for p in target.parent.iterdir()] == ["f.txt"]


def test_atomic_write_failure_keeps_previous_version(tmp_path):
    target = tmp_path / "f.txt"
    _io.atomic_write_text(target, "good")

    def broken(tmp):
        tmp.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        _io.atomic_write(target, broken)
    assert target.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]  # no temporary left behind


@pytest.mark.parametrize("bad", ["fast", "", "QUICK"])
def test_unknown_profile_is_refused(bad):
    with pytest.raises(ValueError, match="unknown profile"):
        paths.check_profile(bad)


def test_figures_dir_by_profile(root):
    assert paths.figures_dir("smoke") == root / "build" / "figures"
    assert paths.figures_dir("quick") == root / "figures"
    assert paths.figures_dir("full") == root / "figures"


@pytest.fixture
def registered(monkeypatch):
    from thesis_rl import figure_registry

    spec = batch.FigureSpec("test-figure", None, "99_test", "a test figure")
    monkeypatch.setattr(figure_registry, "FIGURES", (*batch.FIGURES, spec))
    monkeypatch.setattr(batch, "FIGURES", (*batch.FIGURES, spec))
    return spec


@pytest.mark.parametrize("profile,sub", [("smoke", "build/figures"), ("quick", "figures")])
def test_save_figure_writes_pdf_and_png(root, registered, profile, sub):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    written = plots.save_figure(fig, "test-figure", profile=profile)
    plt.close(fig)
    assert [p.relative_to(root).as_posix() for p in written] == [
        f"{sub}/test-figure.pdf",
        f"{sub}/test-figure.png",
    ]
    assert written[0].read_bytes().startswith(b"%PDF")
    assert written[1].read_bytes().startswith(b"\x89PNG")
    assert sorted(p.name for p in written[0].parent.iterdir()) == [
        "test-figure.pdf",
        "test-figure.png",
    ]


def test_save_figure_refuses_unregistered_slug(root):
    fig = plt.figure()
    with pytest.raises(KeyError, match="not registered"):
        plots.save_figure(fig, "no-such-figure", profile="smoke")
    plt.close(fig)
    assert not (root / "build").exists()


def test_figure_registry_is_consistent():
    slugs = [s.slug for s in batch.FIGURES]
    assert len(slugs) == len(set(slugs)), "duplicate figure slugs"
    stems = {nb.stem for nb in batch.chapter_notebooks()}
    for spec in batch.FIGURES:
        assert spec.slug == spec.slug.lower() and " " not in spec.slug
        assert spec.notebook in stems, f"{spec.slug}: notebook {spec.notebook} does not exist"
        assert spec.caption


def test_write_index_lists_every_figure(root, registered):
    index = batch.write_index("quick")
    text = index.read_text()
    assert index == root / "figures" / "INDEX.md"
    for spec in batch.FIGURES:
        assert f"`{spec.slug}`" in text


def test_config_hash_ignores_key_order_and_tuple_vs_list():
    a = runs.config_hash({"seed": 0, "sizes": (400, 300), "lr": 1e-3})
    b = runs.config_hash({"lr": 1e-3, "sizes": [400, 300], "seed": 0})
    assert a == b
    assert a != runs.config_hash({"lr": 1e-3, "sizes": [400, 300], "seed": 1})


def test_run_folder_lifecycle(root):
    config = {"agent": "x", "seed": 3}
    run = runs.get_run("test", config)
    assert run.path.parent == root / "runs"
    assert json.loads((run.path / "config.json").read_text()) == config
    assert not run.done and runs.find_run("test", config) is None
    run.log({"step": 1, "ret": 1.5})
    run.log({"step": 2, "ret": 2.5})
    assert run.metrics() == [{"step": 1, "ret": 1.5}, {"step": 2, "ret": 2.5}]
    run.finish({"final": 2.5})
    found = runs.find_run("test", {"seed": 3, "agent": "x"})
    assert found is not None and found.path == run.path
    assert found.summary() == {"final": 2.5}
    assert runs.get_run("test", config).metrics() == run.metrics()  # reopening keeps the table


def test_run_folder_refuses_a_different_config(root):
    run = runs.get_run("test", {"seed": 0})
    (run.path / "config.json").write_text(json.dumps({"seed": 99}))
    with pytest.raises(RuntimeError, match="different config"):
        runs.get_run("test", {"seed": 0})


def test_run_config_must_be_plain_data(root):
    with pytest.raises(TypeError, match="not JSON-serialisable"):
        runs.get_run("test", {"fn": print})
    with pytest.raises(ValueError, match="plain name"):
        runs.get_run("a/b", {"seed": 0})


def test_summary_of_unfinished_run_raises(root):
    with pytest.raises(FileNotFoundError, match="not finished"):
        runs.get_run("test", {"seed": 0}).summary()


def test_cli_list_prints_every_slug(capsys):
    assert main(["figures", "--list"]) == 0
    assert capsys.readouterr().out.split() == [s.slug for s in batch.FIGURES]


def test_cli_unknown_slug_fails_clearly(capsys):
    assert main(["figures", "--only", "no-such-figure"]) == 2
    assert "not registered" in capsys.readouterr().err


def test_cli_unknown_profile_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["figures", "--profile", "huge"])
    assert exc.value.code == 2


def test_readme_names_the_test_command_the_ci_runs():
    readme = (paths.project_root() / "README.md").read_text()
    ci = (paths.project_root() / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert ci in readme, "the CI script must run exactly the README's test command"
    assert ci.endswith("&& .venv/bin/python -m pytest")
