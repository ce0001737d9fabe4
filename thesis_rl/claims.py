"""Claims as data: every comparison a chapter states about its own runs, evaluated from the results.

A chapter does not type "the CVaR agent speeds at most half as often as the Mean agent"; it builds a
:class:`Claim` from its results, which carries the sentence, the numbers it rests on, the profile that
produced them and whether it holds there. The chapter then shows the verdict in its prose through
:func:`thesis_rl.display.glue_claim`, and the figure batch collects every chapter's claims in
``results/claims.json`` (:func:`write_claims`).

A verdict has three values. ``True``: the claim holds at this profile. ``False``: it does not.
``None``: the runs cannot tell, for instance because a confidence interval of the difference straddles
"no difference" or because too few seeds ran; the chapters read it as "not resolved at this profile".
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ._io import atomic_write_json
from .paths import check_profile, results_dir

#: Name of the file in ``results/`` (``build/results/`` at smoke) that holds every chapter's claims.
CLAIMS_FILE = "claims.json"

#: The words the chapters use for a verdict.
VERDICT_WORDS = {True: "holds", False: "does not hold", None: "is not resolved at this profile"}


@dataclass(frozen=True)
class Claim:
    """One comparison a chapter states about its runs.

    ``chapter`` is the notebook's two-digit number (``"06"``); ``name`` is unique within the chapter
    (lowercase words joined by ``-``); ``sentence`` is the claim as the chapter states it, in the
    affirmative ("the CVaR agent speeds in at most half the steps of the Mean agent"); ``values`` are
    the numbers it rests on, by name; ``holds`` is the verdict (``None``: not resolved); ``detail``
    says in a few words how the verdict was reached (the threshold, the interval, the seeds).
    """

    chapter: str
    name: str
    sentence: str
    values: Mapping[str, float | int | str | None]
    holds: bool | None
    profile: str
    detail: str = ""
    seeds: int | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (len(self.chapter) == 2 and self.chapter.isdigit()):
            raise ValueError(
                f"a claim's chapter is a two-digit number like '06', got {self.chapter!r}"
            )
        if not self.name or any(not (c.islower() or c.isdigit() or c == "-") for c in self.name):
            raise ValueError(
                f"a claim's name is lowercase words and digits joined by '-', got {self.name!r}"
            )
        if self.holds not in (True, False, None):
            raise ValueError(f"a claim's verdict is True, False or None, got {self.holds!r}")
        check_profile(self.profile)

    @property
    def key(self) -> str:
        """``"<chapter>-<name>"``: unique across the project, the key the chapters glue under."""
        return f"{self.chapter}-{self.name}"

    @property
    def verdict(self) -> str:
        """``holds``, ``does not hold`` or ``is not resolved at this profile``."""
        return VERDICT_WORDS[self.holds]

    def to_json(self) -> dict[str, Any]:
        """The claim as a JSON object (non-finite numbers become ``null``)."""
        data = asdict(self)
        data["values"] = {k: _finite(v) for k, v in self.values.items()}
        data["verdict"] = self.verdict
        return data


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def claims_path(profile: str) -> Path:
    """``results/claims.json`` at quick and full, ``build/results/claims.json`` at smoke."""
    return results_dir(profile) / CLAIMS_FILE


def read_claims(profile: str) -> list[dict[str, Any]]:
    """Every claim recorded at ``profile`` (an empty list when none has been written)."""
    path = claims_path(profile)
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    if data.get("profile") != profile:
        raise ValueError(
            f"{path} holds claims of profile {data.get('profile')!r}, not {profile!r}: "
            f"run `thesis-rl figures --profile {profile}` again"
        )
    return list(data["claims"])


def write_claims(claims: Iterable[Claim], profile: str) -> Path:
    """Record one chapter's ``claims`` at ``profile``: the chapter's earlier claims are replaced,
    every other chapter's kept; written atomically. All claims must share one chapter and the
    profile, and their names must be unique."""
    claims = list(claims)
    if not claims:
        raise ValueError("write_claims needs at least one claim")
    chapters = {c.chapter for c in claims}
    if len(chapters) != 1:
        raise ValueError(f"write_claims records one chapter at a time, got {sorted(chapters)}")
    wrong = [c.key for c in claims if c.profile != profile]
    if wrong:
        raise ValueError(f"claims {wrong} were evaluated at another profile than {profile!r}")
    keys = [c.key for c in claims]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise ValueError(f"claim names must be unique within a chapter; repeated: {repeated}")
    (chapter,) = chapters
    kept = [c for c in read_claims(profile) if c["chapter"] != chapter]
    out = sorted(kept + [c.to_json() for c in claims], key=lambda c: (c["chapter"], c["name"]))
    return atomic_write_json(claims_path(profile), {"profile": profile, "claims": out})


def claims_by_key(claims: Iterable[Mapping[str, Any] | Claim]) -> dict[str, Mapping[str, Any]]:
    """The claims (as read from the file, or :class:`Claim` objects) keyed by ``chapter-name``."""
    out = {}
    for c in claims:
        data = c.to_json() if isinstance(c, Claim) else c
        out[f"{data['chapter']}-{data['name']}"] = data
    return out
