"""thesis_rl: a literate companion to a thesis on risk-averse reinforcement learning."""

__version__ = "0.1.0"
