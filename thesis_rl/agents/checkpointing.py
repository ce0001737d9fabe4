"""Saving and restoring an agent's training state, the same way for every agent."""

from __future__ import annotations

from dataclasses import asdict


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
