"""One place that makes agents: the agent class a config asks for, the DDACVaR config class a set of
settings needs, and configs back from a run folder's stored data.

* :func:`build_agent` maps each config type to its agent: the thesis's
  :class:`~thesis_rl.agents.ddacvar.DDACVaRConfig` to :class:`~thesis_rl.agents.ddacvar.DDACVaR`,
  this project's :class:`~thesis_rl.agents.options.DDACVaROptionsConfig` to
  :class:`~thesis_rl.agents.options.DDACVaROptions`, the static objective's
  :class:`~thesis_rl.agents.static.StaticCVaRConfig` to :class:`~thesis_rl.agents.static.StaticCVaR`,
  and the DDPG, O-DDACVaR and behaviour-cloning configs to their agents.
* :func:`ddacvar_config` builds a DDACVaR config from settings in the flat vocabulary recipes and the
  command line use (``objective="static"``, ``target="nested"``, ``search_candidates=16``, ...),
  choosing the class the settings need: the thesis's wherever no option is set.
* :func:`config_from_data` rebuilds a config from a run folder's ``config.json``, and
  :func:`flat_settings` gives any DDACVaR config (or its stored data) in that flat vocabulary.

Run hashes. The DDACVaR settings were once one dataclass with every option as a field (``objective``,
``target``, ``search_candidates``, ``search_weight``, ``actor_gradient`` and the static objective's
``threshold_*``), and the run folders of the committed results are named by hashes of that layout.
:func:`_legacy_layout`, registered with :func:`thesis_rl.runs.register_hash_layout`, puts the fields
a config class no longer has back at their old defaults (and ``objective`` to what the class is), so
every run keeps its folder; config files written before the split load as they are.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from ..runs import canonical_config, hash_layout, register_hash_layout
from .bc import BC, BCConfig
from .ddacvar import DDACVaR, DDACVaRConfig
from .ddpg import DDPG, DDPGConfig
from .offline import ODDACVaR, ODDACVaRConfig
from .options import DDACVaROptions, DDACVaROptionsConfig
from .static import StaticCVaR, StaticCVaRConfig

#: The agent class of each config type.
AGENT_CLASSES: dict[type, type] = {
    DDACVaRConfig: DDACVaR,
    DDACVaROptionsConfig: DDACVaROptions,
    StaticCVaRConfig: StaticCVaR,
    DDPGConfig: DDPG,
    ODDACVaRConfig: ODDACVaR,
    BCConfig: BC,
}

#: The settings of the old single DDACVaR config that the thesis's config does not have, at their
#: defaults then (and now): what a run hash counts for a config that leaves them out.
LEGACY_DEFAULTS: dict[str, Any] = {
    "target": "distribution",
    "search_candidates": 0,
    "search_weight": 1.0,
    "actor_gradient": "tanh",
    "objective": "thesis",
    "threshold_low": -100.0,
    "threshold_high": 300.0,
    "threshold_init": 0.0,
    "threshold_update": True,
}

#: The objective each DDACVaR config class stands for, in the old layout's ``objective`` field.
_OBJECTIVES = {DDACVaRConfig: "thesis", DDACVaROptionsConfig: "thesis", StaticCVaRConfig: "static"}


def _field_names(cls: type) -> frozenset[str]:
    return frozenset(f.name for f in dataclasses.fields(cls))


def build_agent(config, obs_dim: int, act_dim: int, seed: int = 0, device=None):
    """The agent ``config`` describes, its networks initialised from ``seed``."""
    cls = AGENT_CLASSES.get(type(config))
    if cls is None:
        raise ValueError(
            f"no agent takes a config of type {type(config).__name__}; known: "
            + ", ".join(sorted(t.__name__ for t in AGENT_CLASSES))
        )
    return cls(obs_dim, act_dim, config, seed=seed, device=device)


def config_fields(cls: type) -> dict[str, dataclasses.Field]:
    """The fields a config of ``cls``'s kind can set by name: for the DDACVaR configs those of the
    thesis's, the options' and the static objective's classes together; else ``cls``'s own."""
    classes = list(_OBJECTIVES) if issubclass(cls, DDACVaRConfig) else [cls]
    return {f.name: f for c in classes for f in dataclasses.fields(c)}


def ddacvar_config(base: DDACVaRConfig | None = None, **settings) -> DDACVaRConfig:
    """A DDACVaR config: ``base`` (default: the thesis's defaults) with ``settings`` changed, of the
    class the settings need. ``objective="static"`` gives a
    :class:`~thesis_rl.agents.static.StaticCVaRConfig`; any of the options of
    :class:`~thesis_rl.agents.options.DDACVaROptionsConfig` away from its default gives one of those;
    otherwise the thesis's :class:`~thesis_rl.agents.ddacvar.DDACVaRConfig`."""
    data = _legacy_layout(dataclasses.asdict(base)) if base is not None else dict(LEGACY_DEFAULTS)
    known = set(config_fields(DDACVaRConfig)) | set(LEGACY_DEFAULTS)
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ValueError(f"DDACVaR configs have no setting {unknown}; known: {sorted(known)}")
    data.update(settings)
    objective = data.pop("objective", "thesis")
    if objective not in ("thesis", "static"):
        raise ValueError(f"objective must be 'thesis' or 'static', got {objective!r}")
    cls = StaticCVaRConfig if objective == "static" else DDACVaROptionsConfig
    own = _field_names(cls)
    other = {
        "thesis": "the static objective (objective='static')",
        "static": "the thesis's objective; the static objective optimises CVaR_alpha with the "
        "distribution target",
    }[objective]
    for name in sorted(set(data) - own):  # settings of the other class must keep their defaults
        if name in LEGACY_DEFAULTS and data[name] != LEGACY_DEFAULTS[name]:
            raise ValueError(f"{name}={data[name]!r} is a setting of {other}")
    data = {k: v for k, v in data.items() if k in own}
    if cls is DDACVaROptionsConfig and all(
        data[name] == LEGACY_DEFAULTS[name] for name in own - _field_names(DDACVaRConfig)
    ):
        cls = DDACVaRConfig  # no option set: the thesis's config
        data = {k: v for k, v in data.items() if k in _field_names(cls)}
    return cls(**data)


def flat_settings(config) -> dict[str, Any]:
    """A DDACVaR config (or its stored data) as one flat dict in the vocabulary of
    :func:`ddacvar_config`: every option named, at its default where the class has no such field,
    and ``objective`` saying which objective it is. Other configs and mappings come back as their
    canonical data."""
    return hash_layout(canonical_config(config))


def config_from_data(cls: type, data: Mapping[str, Any]):
    """The config of ``cls``'s kind stored as ``data`` (a run folder's ``agent_config``), in the
    layout it was written in, old or new: the DDACVaR configs through :func:`ddacvar_config`."""
    if issubclass(cls, DDACVaRConfig):
        return ddacvar_config(**hash_layout(dict(data)))
    return cls(**data)


@register_hash_layout
def _legacy_layout(data: dict) -> dict:
    """A DDACVaR config's canonical data in the layout the run hashes were defined on (the old single
    config): the options a class does not have at their defaults, ``objective`` as the class's.
    Other mappings pass unchanged."""
    keys = frozenset(data)
    for cls, objective in _OBJECTIVES.items():
        if keys == _field_names(cls):
            legacy = {**LEGACY_DEFAULTS, "objective": objective}
            return {**{k: v for k, v in legacy.items() if k not in data}, **data}
    return data
