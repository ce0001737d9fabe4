"""Every chapter's training budget at each profile, in one place.

Profiles scale only these numbers (seeds, steps, evaluation episodes, dataset sizes), never the
algorithm. Each budget is a frozen dataclass built with keywords, one per profile.
"""

from __future__ import annotations

from .paths import check_profile

# --------------------------------------------------------------------------------------------------
# The Car (chapter 04) and the critic study (chapter 07)
# --------------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------------
# HalfCheetah (chapters 05 and 06)
# --------------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------------
# Lookup
# --------------------------------------------------------------------------------------------------


def _lookup(table: dict, profile: str):
    """``table[profile]`` after checking the profile's name."""
    return table[check_profile(profile)]
