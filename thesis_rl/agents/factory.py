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
Each DDACVaR config class declares the fields it no longer has (``RETIRED_FIELDS``, read by
:mod:`thesis_rl.identity`): their old defaults, and ``objective`` as what the class is. So every run
keeps its folder, the identity of a DDACVaR config is its settings in the flat vocabulary
(:func:`flat_settings`), and config files written before the split load as they are.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from ..identity import identity
from .bc import BC, BCConfig
from .ddacvar import SINGLE_CONFIG_DEFAULTS, DDACVaR, DDACVaRConfig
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
LEGACY_DEFAULTS: dict[str, Any] = SINGLE_CONFIG_DEFAULTS

#: The DDACVaR config classes: the thesis's, this project's options, the static objective.
_DDACVAR_CLASSES = (DDACVaRConfig, DDACVaROptionsConfig, StaticCVaRConfig)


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
    classes = _DDACVAR_CLASSES if issubclass(cls, DDACVaRConfig) else [cls]
    return {f.name: f for c in classes for f in dataclasses.fields(c)}


def ddacvar_config(base: DDACVaRConfig | None = None, **settings) -> DDACVaRConfig:
    """A DDACVaR config: ``base`` (default: the thesis's defaults) with ``settings`` changed, of the
    class the settings need. ``objective="static"`` gives a
    :class:`~thesis_rl.agents.static.StaticCVaRConfig`; any of the options of
    :class:`~thesis_rl.agents.options.DDACVaROptionsConfig` away from its default gives one of those;
    otherwise the thesis's :class:`~thesis_rl.agents.ddacvar.DDACVaRConfig`."""
    data = identity(base) if base is not None else dict(LEGACY_DEFAULTS)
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
    :func:`ddacvar_config`: its identity (:mod:`thesis_rl.identity`), which names every option, at
    its default where the class has no such field, and ``objective`` saying which objective it is.
    Other configs and mappings come back as their identity, the plain data of a mapping."""
    if isinstance(config, Mapping) and _is_ddacvar_data(config):
        config = config_from_data(DDACVaRConfig, config)
    return identity(config)


def config_from_data(cls: type, data: Mapping[str, Any]):
    """The config of ``cls``'s kind stored as ``data`` (a run folder's ``agent_config``), in the
    layout it was written in, old or new: the DDACVaR configs through :func:`ddacvar_config`
    (stored data of the static objective's class is known by its thresholds)."""
    if issubclass(cls, DDACVaRConfig):
        data = dict(data)
        data.setdefault("objective", "static" if "threshold_low" in data else "thesis")
        return ddacvar_config(**data)
    return cls(**data)


def _is_ddacvar_data(data: Mapping[str, Any]) -> bool:
    """Whether ``data`` is a DDACVaR config's stored data, in the single config's layout or a
    class's: every field of the thesis's config and no setting no DDACVaR config has."""
    known = set(config_fields(DDACVaRConfig)) | set(LEGACY_DEFAULTS)
    return _field_names(DDACVaRConfig) <= data.keys() <= known
