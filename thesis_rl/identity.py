"""A config's identity: the data a run folder's hash is taken from, decided field by field.

A run folder is named by a hash of its config (:mod:`thesis_rl.runs`): a finished run is found
again by its config, and the results files name the runs they came from. Configs change after runs
are made: fields are added, fields move from one config into another. Each such change is declared
on the config class itself, where the field is, and this module alone reads the declarations:

* A field without a declaration counts with its value.
* A field made with :func:`added` was added after runs had been made with what is now its
  default: it is left out of the identity while at that default, so those runs keep their hashes,
  and a config that sets it to anything else gets a folder of its own.
* ``RETIRED_FIELDS``, a class attribute (a mapping), names fields the class no longer has that its
  hashes still count, each with the value it had: a constant, or a function of the config (a field
  that moved elsewhere), which may return :data:`ABSENT` to count nothing. Each class declares its
  own (a subclass does not inherit them: it is a config of another kind).

A nested config (a field holding a dataclass) counts by its own declarations; plain data (a mapping,
such as a run key made by hand) counts as it is. Adding a field with a default *without* a
declaration changes every hash of its class, so every run of it would be trained again
(``tests/test_identity.py`` shows both cases).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from typing import Any

#: The key of a field's metadata that holds its declaration.
IDENTITY = "identity"
#: The declaration of :func:`added`: left out of the identity while at its default.
ADDED = "added at its default"


class _Absent:
    def __repr__(self) -> str:
        return "ABSENT"


#: What a ``RETIRED_FIELDS`` function returns for a config whose hashes never counted the field.
ABSENT = _Absent()


class _Missing:
    """A field a stored config lacks: unequal to every value."""

    def __eq__(self, other) -> bool:
        return False

    def __hash__(self) -> int:
        return id(self)

    def __repr__(self) -> str:
        return "<missing>"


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
    """The config (a dataclass or mapping) as plain JSON data: every field, as stored in a run
    folder's ``config.json``."""
    data = _to_jsonable(config)
    if not isinstance(data, dict):
        raise TypeError(
            f"a run config must be a dataclass or a mapping, got {type(config).__name__}"
        )
    return data


def added(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING, **kw):
    """A dataclass field added after runs were made with ``default``: the identity leaves it out
    while it holds its default. Takes :func:`dataclasses.field`'s arguments."""
    metadata = {**kw.pop("metadata", {}), IDENTITY: ADDED}
    return dataclasses.field(
        default=default, default_factory=default_factory, metadata=metadata, **kw
    )


def _is_config(obj: Any) -> bool:
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"field {f.name!r} is declared added() but has no default")


def retired_fields(cls: type) -> Mapping[str, Any]:
    """The ``RETIRED_FIELDS`` that ``cls`` declares for itself (empty if none), checked not to
    name one of its fields."""
    retired = vars(cls).get("RETIRED_FIELDS", {})
    clash = sorted(set(retired) & {f.name for f in dataclasses.fields(cls)})
    if clash:
        raise TypeError(
            f"{cls.__name__}.RETIRED_FIELDS names {clash}, which the class has as fields: a field "
            "the class has counts with its value; drop them from RETIRED_FIELDS"
        )
    return retired


def identity(config: Any, stored: Mapping[str, Any] | None = None) -> Any:
    """The data the run hash of ``config`` is taken from (the module docstring says how).

    ``stored``: a run folder's ``config.json`` of a config of ``config``'s kind; its values are
    read instead of ``config``'s, with ``config``'s declarations, so that stored data written in
    an older layout has the identity of the config it holds (a field it lacks counts as unequal
    to everything, unless it is one declared :func:`added`)."""
    if not _is_config(config):
        return _plain(config if stored is None else stored)
    cls = type(config)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        declared = f.metadata.get(IDENTITY)
        if stored is not None and f.name not in stored:
            if declared != ADDED:  # stored before the field existed: it held its default
                out[f.name] = _Missing()
            continue
        raw = value if stored is None else stored[f.name]
        if _is_config(value) and (stored is None or isinstance(raw, Mapping)):
            data = identity(value, None if stored is None else raw)
        else:
            data = _plain(raw)
        if declared == ADDED and data == _plain(_default(f)):
            continue
        out[f.name] = data
    for name, rule in retired_fields(cls).items():
        if stored is not None and name in stored:
            out[name] = _plain(stored[name])  # an older layout that still had the field
            continue
        value = rule(config) if callable(rule) else rule
        if value is not ABSENT:
            out[name] = _plain(value)
    if stored is not None:  # what the class has no word for makes the configs differ
        names = {f.name for f in dataclasses.fields(config)} | set(retired_fields(cls))
        out.update({k: _plain(v) for k, v in stored.items() if k not in names})
    return out


def _plain(obj: Any) -> Any:
    """Plain data (dataclasses inside it by their identity) as JSON data."""
    if _is_config(obj):
        return identity(obj)
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return _to_jsonable(obj)


def config_hash(config: Any, length: int = 12) -> str:
    """A stable hex digest of the config's :func:`identity`: key order and tuple-vs-list do not
    matter."""
    data = identity(config)
    if not isinstance(data, dict):
        raise TypeError(
            f"a run config must be a dataclass or a mapping, got {type(config).__name__}"
        )
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def same_identity(config: Any, stored: Mapping[str, Any]) -> bool:
    """True when the stored data ``stored`` holds ``config`` (in its layout or an older one)."""
    return identity(config, stored) == identity(config)
