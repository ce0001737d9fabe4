"""Online agents: DDPG (scalar critic) and DDACVaR (IQN critic, risk-distorted actor)."""

from .common import OUNoise, actor_action, make_adam, smoothed_target_action, soft_update
from .ddacvar import DDACVaR, DDACVaRConfig
from .ddpg import DDPG, DDPGConfig

__all__ = [
    "DDACVaR",
    "DDACVaRConfig",
    "DDPG",
    "DDPGConfig",
    "OUNoise",
    "actor_action",
    "make_adam",
    "smoothed_target_action",
    "soft_update",
]
