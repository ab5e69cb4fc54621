"""r3m's learned reward in plain Stable-Baselines3 code: a Gymnasium wrapper and an SB3
callback, through their public interfaces only.

```python
import gymnasium as gym
from stable_baselines3 import PPO
from r3m.control import LearnedReward, LearnedRewardWrapper, TrueRewardLogger
from r3m.reward import RewardMLP

reward = LearnedReward(RewardMLP(4))                      # Pendulum: 3 obs + 1 action
env = LearnedRewardWrapper(gym.make("Pendulum-v1"), reward)
PPO("MlpPolicy", env).learn(2048, callback=TrueRewardLogger())
```
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from r3m.control.wrapper import RewardFn, step_features

__all__ = ["LearnedRewardWrapper", "TrueRewardLogger"]


class LearnedRewardWrapper(gym.Wrapper[Any, Any, Any, Any]):
    """One environment whose reward is ``reward_fn(step features)`` (observation and action
    concatenated, as r3m's reward models read them); the environment's own reward goes to
    ``info["true_reward"]``, for evaluation only. Vectorize it as any Gymnasium env (SB3's
    ``make_vec_env(lambda: LearnedRewardWrapper(...))``)."""

    def __init__(self, env: gym.Env[Any, Any], reward_fn: RewardFn) -> None:
        """Wrap ``env``; ``reward_fn`` maps ``(batch, features)`` to ``(batch,)`` rewards
        (e.g. :class:`r3m.control.loop.LearnedReward`)."""
        super().__init__(env)
        self.reward_fn = reward_fn
        self._obs: Any = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset and remember the first observation."""
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step; the reward is the learned one of ``(s_t, a_t)``."""
        if self._obs is None:
            raise RuntimeError("step called before reset")
        features = step_features(np.asarray(self._obs)[None], np.asarray(action)[None])
        obs, true_reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "true_reward": float(true_reward)}
        self._obs = obs
        learned = float(np.asarray(self.reward_fn(features)).reshape(-1)[0])
        return obs, learned, terminated, truncated, info


class TrueRewardLogger(BaseCallback):
    """Logs the mean true return of the episodes finished in each rollout as
    ``rollout/true_ep_rew_mean`` (SB3's logger; TensorBoard too), from the
    ``info["true_reward"]`` that r3m's wrappers add."""

    def __init__(self, verbose: int = 0) -> None:
        """Create the callback."""
        super().__init__(verbose)
        self._running: np.ndarray | None = None
        self._finished: list[float] = []

    def _on_step(self) -> bool:
        infos: list[dict[str, Any]] = self.locals.get("infos", [])
        dones = np.asarray(self.locals.get("dones", np.zeros(len(infos), bool)))
        if self._running is None:
            self._running = np.zeros(len(infos))
        for index, info in enumerate(infos):
            self._running[index] += float(info.get("true_reward", 0.0))
            if dones[index]:
                self._finished.append(float(self._running[index]))
                self._running[index] = 0.0
        return True

    def _on_rollout_end(self) -> None:
        if self._finished:
            self.logger.record("rollout/true_ep_rew_mean", float(np.mean(self._finished)))
            self._finished = []
