"""Preference-based RL for control (issue 3, in progress): environments, the learned-reward
VecEnv wrapper and segment/pair construction. Needs the ``control`` extra."""
