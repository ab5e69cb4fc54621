"""r3m: robust reinforcement learning from corrupted human feedback (R^3M).

Bukharin et al., "Robust Reinforcement Learning from Corrupted Human Feedback",
NeurIPS 2024. The top-level package imports nothing heavy; import the submodules
(``r3m.losses``, ``r3m.noise``, ``r3m.data``, ``r3m.reward``, ``r3m.bandit``).
"""

__version__ = "0.1.0"
