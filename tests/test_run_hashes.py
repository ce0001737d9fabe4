"""The committed results name run folders by config hash: the chapters' quick grids, as the code
builds them now, must hash to exactly those folders, or a cached run is silently retrained and the
results files name runs the code no longer makes."""

from __future__ import annotations

import dataclasses

import pytest

from thesis_rl.car import grid as cg
from thesis_rl.car import records as crec
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.paths import project_root
from thesis_rl.runs import run_path


def _recorded(name: str) -> set[str]:
    path = project_root() / "results" / name
    return {r["run"] for r in crec.load_results(path)["records"]}


def test_the_car_quick_grids_name_the_committed_runs():
    grid = [c for configs in cg.chapter_grids("quick").values() for c in configs]
    names = {run_path(c.kind, c).name for c in grid}
    assert _recorded("car.json") == names


def test_the_halfcheetah_quick_grid_names_the_committed_runs(monkeypatch):
    results = hc.load_results(project_root() / "results" / "halfcheetah.json")
    if not all("selected_mean" in r for r in results["records"]):
        # runs with model selection compute more, so they hash apart from the committed ones
        pytest.skip("results/halfcheetah.json predates model selection and 5 seeds at quick: "
                    "regenerate it (notebooks/06_results_halfcheetah.ipynb at quick)")  # fmt: skip
    fingerprint = results["dataset"]["fingerprint"]

    def fill(config, base=None):  # the dataset itself is not in the repository
        return dataclasses.replace(config, dataset_hash=fingerprint)

    monkeypatch.setattr(hc, "with_fingerprint", fill)
    names = {run_path(f"offline-{c.agent}", c).name for c in hc.halfcheetah_grid("quick")}
    assert _recorded("halfcheetah.json") == names
