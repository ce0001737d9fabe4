"""What the agents share: saving and restoring their training state, and the steps of an
actor-critic update (the critic's step with the actor's turn, the soft target updates)."""

from __future__ import annotations

from dataclasses import asdict

import torch

from .common import gradient_step, soft_update


class Checkpointed:
    """``state_dict``/``load_state_dict`` for an agent: its config, the networks and optimisers
    named in ``checkpointed``, its generator (where it has one) and its update counter. An agent
    with more to save extends both methods through ``super()``."""

    #: the attributes whose own ``state_dict`` is saved under their name
    checkpointed: tuple[str, ...] = ()

    def state_dict(self) -> dict:
        """Everything needed to resume: config, networks, targets, optimisers, generator, counter."""
        state = {"config": asdict(self.config)}
        state.update({name: getattr(self, name).state_dict() for name in self.checkpointed})
        if getattr(self, "generator", None) is not None:
            state["generator"] = self.generator.get_state()
        state["n_updates"] = self.n_updates
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        for name in self.checkpointed:
            getattr(self, name).load_state_dict(state[name])
        if getattr(self, "generator", None) is not None:
            self.generator.set_state(state["generator"])
        self.n_updates = int(state["n_updates"])


def critic_step(agent, loss: torch.Tensor, delay: int) -> bool:
    """One optimiser step of ``agent``'s critic on ``loss``, counted in ``agent.n_updates``; True
    when the actor's turn has come: every ``delay`` critic steps (TD3's delayed policy updates)."""
    gradient_step(agent.critic_opt, loss)
    agent.n_updates += 1
    return agent.n_updates % delay == 0


def update_targets(agent, polyak: float) -> None:
    """The soft updates of ``agent``'s two targets, the critic's first, then the actor's."""
    soft_update(agent.critic, agent.critic_targ, polyak)
    soft_update(agent.actor, agent.actor_targ, polyak)
