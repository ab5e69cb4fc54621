"""Preference-based RL for control: environments, the learned-reward VecEnv wrapper,
segment/pair construction and the PPO loop around them. Needs the ``control`` extra."""
