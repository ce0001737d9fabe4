"""Agents: DDPG (scalar critic) and the thesis's DDACVaR (IQN critic, risk-distorted actor) online,
O-DDACVaR (VAE behaviour model, perturbation actor, IQN critic) offline, and beside them this
project's options (:mod:`.options`) and static-CVaR agent (:mod:`.static`), behaviour cloning
(:mod:`.bc`, the offline baseline) and SAC (:mod:`.sac`, the learner of the offline dataset's
behaviour policy). :func:`build_agent` makes the agent a config describes."""

from .bc import BC, BCConfig
from .common import OUNoise, actor_action, make_adam, smoothed_target_action, soft_update
from .ddacvar import DDACVaR, DDACVaRConfig
from .ddpg import DDPG, DDPGConfig
from .factory import build_agent, config_from_data, ddacvar_config
from .offline import ODDACVaR, ODDACVaRConfig
from .options import DDACVaROptions, DDACVaROptionsConfig
from .sac import SAC, SACConfig
from .static import StaticCVaR, StaticCVaRConfig

__all__ = [
    "BC",
    "BCConfig",
    "DDACVaR",
    "DDACVaRConfig",
    "DDACVaROptions",
    "DDACVaROptionsConfig",
    "DDPG",
    "DDPGConfig",
    "ODDACVaR",
    "ODDACVaRConfig",
    "OUNoise",
    "SAC",
    "SACConfig",
    "StaticCVaR",
    "StaticCVaRConfig",
    "actor_action",
    "build_agent",
    "config_from_data",
    "ddacvar_config",
    "make_adam",
    "smoothed_target_action",
    "soft_update",
]
