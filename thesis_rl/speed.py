"""Which implementation the update's building blocks run: the optimised one or the plain reference.

The quantile-Huber TD loss (:func:`thesis_rl.quantile.quantile_td_loss`), the IQN critic's head and
features (:class:`thesis_rl.nets.IQNCritic`), the optimisers, target updates and noise-free actions
(:mod:`thesis_rl.agents.common`) and the Car evaluation (:mod:`thesis_rl.car.evaluate`) each have two
implementations of the same maths:

* the **reference**: the plain formulas, written as the thesis states them and differentiated by
  autograd; the numerical ground truth, which the tests pin against closed forms;
* the **optimised** one (the default): fewer passes over memory, hand-written gradients where
  autograd would keep many intermediate tensors, one flat buffer per network for the soft target
  updates, less per-step bookkeeping in Adam, and an allocator that keeps freed memory. It runs
  the same operators on the same numbers, so the tests pin it against the reference bit for bit
  on the same batch and seed (on the CPU, at the agents' shapes).

Inside ``with reference():`` every block runs its reference implementation (networks and
optimisers built inside the block are plain too), so any agent assembled from these blocks can be
run either way without a change to its code. Outside it the optimised path is used.
"""

from __future__ import annotations

import contextlib
import threading

_mode = threading.local()


def use_reference() -> bool:
    """True inside :func:`reference`: the building blocks run their plain implementations."""
    return getattr(_mode, "reference", False)


@contextlib.contextmanager
def reference(on: bool = True):
    """Run the plain reference implementations inside the block (``on=False``: the optimised ones)."""
    before = use_reference()
    _mode.reference = bool(on)
    try:
        yield
    finally:
        _mode.reference = before


def resolve(reference_flag: bool | None) -> bool:
    """An explicit ``reference=`` argument wins; None follows the current mode."""
    return use_reference() if reference_flag is None else bool(reference_flag)
