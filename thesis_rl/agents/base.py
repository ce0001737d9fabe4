"""What the agents share: saving and restoring their training state, and the steps of an
actor-critic update (the critic's step with the actor's turn, the soft target updates)."""

from __future__ import annotations

from dataclasses import asdict

import torch

from .common import default_device, gradient_step, make_adam, make_target, soft_update


class Checkpointed:
    """``state_dict``/``load_state_dict`` for an agent: its config, the networks and optimisers
    named in ``checkpointed``, its generator (where it has one) and its update counter. An agent
    with more to save extends both methods through ``super()``."""

    #: the attributes whose own ``state_dict`` is saved under their name
    checkpointed: tuple[str, ...] = ()

    def _begin(self, config, seed: int, device) -> None:
        """Keep ``config``, settle the device (the CPU unless one is given), zero the update
        counter and seed torch for the networks' initialisation, which the caller builds next."""
        self.config = config
        self.device = torch.device(device) if device is not None else default_device()
        self.n_updates = 0
        torch.manual_seed(seed)

    def _seed_generator(self, seed: int) -> None:
        """The agent's own generator for its draws, on the CPU (the same draws on any device)."""
        self.generator = torch.Generator()
        self.generator.manual_seed(seed + 1)

    def _targets_and_optimisers(self, critic: str, seed: int) -> None:
        """For an actor and the critic(s) named ``critic``, built on the device: their soft
        targets (``actor_targ``, ``<critic>_targ``), their Adam optimisers and the generator."""
        nets = getattr(self, critic)
        self.actor_targ = make_target(self.actor)
        setattr(self, f"{critic}_targ", make_target(nets))
        self.actor_opt = make_adam(self.actor.parameters(), self.config.actor_lr)
        self.critic_opt = make_adam(nets.parameters(), self.config.critic_lr)
        self._seed_generator(seed)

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
