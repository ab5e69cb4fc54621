"""The learned-reward VecEnv wrapper: PPO sees r_hat(s, a), the true reward is kept.

``LearnedRewardVecEnv`` replaces every step's reward by ``reward_fn(obs, actions)``, scored
for all environments in one batch, puts the environment's own reward in
``info["true_reward"]`` (for labelling and evaluation, never for PPO), and appends each
transition ``(s_t, a_t, r*_t)`` to a :class:`TransitionBuffer` from which segments are cut.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

__all__ = ["LearnedRewardVecEnv", "RewardFn", "TransitionBuffer", "step_features"]

FloatArray = NDArray[np.float32]
RewardFn = Callable[[FloatArray], NDArray[np.floating]]
"""Maps step features ``(batch, obs_dim + act_dim)`` to rewards ``(batch,)``."""


def step_features(obs: NDArray[np.floating], actions: NDArray[np.floating]) -> FloatArray:
    """Features of a step for the reward model: observation and action, concatenated.

    Args:
        obs: ``(batch, obs_dim)``.
        actions: ``(batch, act_dim)``.

    Returns:
        ``(batch, obs_dim + act_dim)`` float32.
    """
    batch = obs.shape[0]
    return np.concatenate([obs.reshape(batch, -1), actions.reshape(batch, -1)], axis=1).astype(
        np.float32
    )


class TransitionBuffer:
    """Per-environment runs of consecutive steps, split at episode ends.

    Each finished or ongoing run holds step features ``(T, d)`` and true rewards ``(T,)``;
    a segment is cut only inside one run, so it never spans an episode boundary.
    """

    def __init__(self, n_envs: int) -> None:
        """Create an empty buffer for ``n_envs`` environments."""
        self.n_envs = n_envs
        self._open: list[tuple[list[FloatArray], list[float]]] = [([], []) for _ in range(n_envs)]
        self.runs: list[tuple[FloatArray, NDArray[np.float64]]] = []

    def add(
        self, features: FloatArray, true_rewards: NDArray[np.floating], dones: NDArray[np.bool_]
    ) -> None:
        """Append one vectorized step; a ``done`` closes that environment's run."""
        for env in range(self.n_envs):
            steps, rewards = self._open[env]
            steps.append(features[env])
            rewards.append(float(true_rewards[env]))
            if dones[env]:
                self._close(env)

    def _close(self, env: int) -> None:
        steps, rewards = self._open[env]
        if steps:
            self.runs.append((np.stack(steps), np.asarray(rewards, dtype=np.float64)))
        self._open[env] = ([], [])

    def drain(self) -> list[tuple[FloatArray, NDArray[np.float64]]]:
        """All runs so far (open ones closed at the current step), emptying the buffer."""
        for env in range(self.n_envs):
            self._close(env)
        runs, self.runs = self.runs, []
        return runs

    def __len__(self) -> int:
        return sum(len(r) for _, r in self.runs) + sum(len(r) for _, r in self._open)


class LearnedRewardVecEnv(VecEnvWrapper):
    """Replace the reward with ``reward_fn(features)`` and keep the true one in ``info``."""

    def __init__(
        self, venv: VecEnv, reward_fn: RewardFn | None, buffer: TransitionBuffer | None = None
    ) -> None:
        """Wrap ``venv``; transitions go to ``buffer`` (a new one if None).

        ``reward_fn=None`` passes the true reward through (the oracle run), still recording
        it in ``info`` and the buffer, so both runs share one code path.
        """
        super().__init__(venv)
        self.reward_fn = reward_fn
        self.buffer = buffer if buffer is not None else TransitionBuffer(venv.num_envs)
        self._last_obs: NDArray[np.floating] | None = None
        self._actions: NDArray[np.floating] | None = None

    def reset(self) -> VecEnvObs:
        """Reset all environments and remember the first observations."""
        obs = self.venv.reset()
        self._last_obs = np.asarray(obs)
        return obs

    def step_async(self, actions: NDArray[np.floating]) -> None:
        """Remember the actions (the features need them), then step."""
        self._actions = np.asarray(actions)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step, score ``(s_t, a_t)`` for all environments in one batch, record."""
        obs, true_rewards, dones, infos = self.venv.step_wait()
        if self._last_obs is None or self._actions is None:
            raise RuntimeError("step_wait called before reset/step_async")
        features = step_features(self._last_obs, self._actions)
        if self.reward_fn is None:
            learned = np.asarray(true_rewards, dtype=np.float32)
        else:
            learned = np.asarray(self.reward_fn(features), dtype=np.float32).reshape(-1)
        for info, true_reward in zip(infos, true_rewards, strict=True):
            info["true_reward"] = float(true_reward)
        self.buffer.add(features, true_rewards, dones)
        self._last_obs = np.asarray(obs)
        return obs, learned, dones, infos
