"""A config's identity (thesis_rl.identity): what adding a field does to the run hashes, with and
without its declaration; fields that moved; stored configs of older layouts; round trips of the
DDACVaR configs through their stored data and the flat vocabulary."""

from __future__ import annotations

import dataclasses
import json

import pytest

from thesis_rl.agents.bc import BCConfig
from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.agents.ddpg import DDPGConfig
from thesis_rl.agents.factory import config_from_data, ddacvar_config, flat_settings
from thesis_rl.agents.options import DDACVaROptionsConfig
from thesis_rl.agents.static import StaticCVaRConfig
from thesis_rl.car import grid as cg
from thesis_rl.car import loop as car_loop
from thesis_rl.car.loop import CarRunConfig
from thesis_rl.identity import ABSENT, added, identity, same_identity
from thesis_rl.offline import loop as offline_loop
from thesis_rl.runs import Run, canonical_config, config_hash, get_run, run_path


def _with_new_field(declared: bool) -> type:
    """CarRunConfig as it would be with one more field, ``new_option`` defaulting to 0, declared
    :func:`added` or not (its retired fields kept, as the class itself would keep them)."""
    new = ("new_option", int, added(0) if declared else dataclasses.field(default=0))
    return dataclasses.make_dataclass(
        "CarRunConfig", [new], bases=(CarRunConfig,), frozen=True,
        namespace={"RETIRED_FIELDS": CarRunConfig.RETIRED_FIELDS},
    )  # fmt: skip


def _quick_car_configs() -> list[CarRunConfig]:
    return [c for configs in cg.chapter_grids("quick").values() for c in configs]


def test_a_field_added_with_its_declaration_keeps_every_hash():
    """The chapter's quick grid (the runs results/car.json names) built with a class that has one
    more field: declared added(), every run keeps its folder, and setting the field makes a new one."""
    grown = _with_new_field(declared=True)
    for c in _quick_car_configs():
        same = grown(**{f.name: getattr(c, f.name) for f in dataclasses.fields(c)})
        assert "new_option" in canonical_config(same)  # stored in config.json all the same
        assert run_path(c.kind, same).name == run_path(c.kind, c).name
        assert config_hash(dataclasses.replace(same, new_option=1)) != config_hash(c)


def test_a_field_added_without_its_declaration_changes_every_hash():
    """The same field without the declaration: every run of the grid would get a new folder and be
    trained again, and the results files would name runs the code no longer makes."""
    grown = _with_new_field(declared=False)
    configs = _quick_car_configs()
    moved = [
        c for c in configs
        if config_hash(grown(**{f.name: getattr(c, f.name) for f in dataclasses.fields(c)}))
        != config_hash(c)
    ]  # fmt: skip
    assert moved == configs


def test_an_added_field_away_from_its_default_counts():
    @dataclasses.dataclass(frozen=True)
    class Config:
        seed: int = 0
        late: str = added("old")

    assert identity(Config()) == {"seed": 0}
    assert identity(Config(late="new")) == {"seed": 0, "late": "new"}
    assert config_hash(Config(seed=3)) == config_hash({"seed": 3})


def test_retired_fields_count_with_their_values_and_may_be_absent():
    @dataclasses.dataclass(frozen=True)
    class Config:
        inner: float = 0.5
        RETIRED_FIELDS = {"old": 1, "moved": lambda c: c.inner, "never": lambda c: ABSENT}

    assert identity(Config()) == {"inner": 0.5, "old": 1, "moved": 0.5}

    @dataclasses.dataclass(frozen=True)
    class Sub(Config):  # a subclass declares its own: nothing is inherited
        pass

    assert identity(Sub()) == {"inner": 0.5}


def test_a_retired_field_that_is_also_a_field_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Config:
        inner: float = 0.5
        RETIRED_FIELDS = {"inner": 1.0}

    with pytest.raises(TypeError, match="has as fields"):
        identity(Config())


def test_a_stored_config_without_an_added_field_is_the_same_run(tmp_path):
    """A run folder written before ``compile`` existed (its config.json lacks the field) is reused;
    one whose config.json lacks an undeclared field, or differs, is refused."""
    config = CarRunConfig(total_steps=100, warmup_steps=10)
    run = get_run(config.kind, config, tmp_path)
    stored = {k: v for k, v in canonical_config(config).items() if k != "compile"}
    (run.path / "config.json").write_text(json.dumps(stored))
    assert get_run(config.kind, config, tmp_path).path == run.path
    assert not same_identity(config, {k: v for k, v in stored.items() if k != "seed"})
    (run.path / "config.json").write_text(json.dumps(stored | {"seed": 1}))
    with pytest.raises(RuntimeError, match="different config"):
        get_run(config.kind, config, tmp_path)


def test_the_identity_of_a_ddacvar_config_is_its_flat_settings():
    """Every DDACVaR class hashes as the single config it replaced: all options named."""
    for config in (
        DDACVaRConfig(alpha=0.1),
        ddacvar_config(target="nested"),
        ddacvar_config(objective="static", threshold_init=5.0),
    ):
        flat = identity(config)
        assert flat == flat_settings(config) == flat_settings(canonical_config(config))
        assert set(flat) == set(flat_settings(DDACVaRConfig()))


@pytest.mark.parametrize(
    "config",
    [
        DDACVaRConfig(alpha=0.1, reward_scale=0.01),
        DDACVaROptionsConfig(search_candidates=4),
        StaticCVaRConfig(alpha=0.2, threshold_update=False),
        ddacvar_config(actor_gradient="straight_through"),
    ],
    ids=["thesis", "options", "static", "straight-through"],
)
def test_ddacvar_configs_come_back_from_their_stored_data_and_their_settings(config):
    stored = json.loads(json.dumps(canonical_config(config)))  # as config.json holds it
    assert config_from_data(DDACVaRConfig, stored) == config
    assert config_from_data(DDACVaRConfig, flat_settings(config)) == config  # the old layout
    assert ddacvar_config(**flat_settings(config)) == config
    assert flat_settings(stored) == flat_settings(config)


def test_other_agent_configs_pass_flat_settings_unchanged():
    for config in (DDPGConfig(td3=True), BCConfig()):
        assert flat_settings(config) == canonical_config(config)
        assert flat_settings(canonical_config(config)) == canonical_config(config)


def test_run_configs_come_back_from_their_run_folders(tmp_path):
    car = CarRunConfig(agent_config=ddacvar_config(alpha=0.1, objective="static"), compile=False)
    stored = json.loads(json.dumps(canonical_config(car)))
    assert car_loop.run_config(Run(tmp_path, stored)) == car
    offline = offline_loop.OfflineRunConfig(
        agent="ddacvar-no-vae", agent_config=DDACVaRConfig(alpha=0.2), dataset_hash="ab" * 8
    )
    stored = json.loads(json.dumps(canonical_config(offline)))
    rebuilt = offline_loop.run_config(Run(tmp_path, stored))
    assert rebuilt == offline and config_hash(rebuilt) == config_hash(offline)
