"""Preference-based RL for control: environments, the learned-reward wrappers, segment/pair
construction and the PPO loop around them. Needs the ``control`` extra.

For plain Stable-Baselines3 code: ``from r3m.control import LearnedRewardWrapper,
LearnedReward, TrueRewardLogger``, and ``load_reward`` / ``load_policy`` for what a run
folder learned (imported on first use, so importing a submodule stays light)."""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "LearnedReward",
    "LearnedRewardVecEnv",
    "LearnedRewardWrapper",
    "TrueRewardLogger",
    "load_policy",
    "load_reward",
]

_HOMES = {
    "LearnedReward": "r3m.control.loop",
    "LearnedRewardVecEnv": "r3m.control.wrapper",
    "LearnedRewardWrapper": "r3m.control.integrations",
    "TrueRewardLogger": "r3m.control.integrations",
    "load_policy": "r3m.control.loop",
    "load_reward": "r3m.control.loop",
}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'r3m.control' has no attribute {name!r}")

    return getattr(importlib.import_module(_HOMES[name]), name)
