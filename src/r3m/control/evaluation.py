"""The paper's evaluation protocol: every ``eval_every`` timesteps, ``eval_episodes`` test
episodes on the TRUE reward with deterministic actions.

Episodes run ``n_envs`` at a time in their own DummyVecEnv; episode ``i`` of every
evaluation starts from seed ``seed_base + i``, so all evaluation points, methods and the
oracle of one seed face the same start states (common random numbers).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["EvalCallback", "evaluate_policy"]


def evaluate_policy(
    model: BaseAlgorithm, venv: VecEnv, episodes: int, seed_base: int
) -> NDArray[np.float64]:
    """True returns of ``episodes`` deterministic episodes of ``model`` in ``venv``.

    Args:
        model: anything with SB3's ``predict``.
        venv: evaluation environments (their own reward, unwrapped); ``venv.num_envs``
            episodes run at once.
        episodes: how many episodes.
        seed_base: episode ``i`` is reset with seed ``seed_base + i``.

    Returns:
        ``(episodes,)`` undiscounted true returns.
    """
    n_envs = venv.num_envs
    returns: list[float] = []
    for start in range(0, episodes, n_envs):
        venv.seed(seed_base + start)
        obs = venv.reset()
        total = np.zeros(n_envs)
        running = np.ones(n_envs, dtype=bool)
        while running.any():
            actions, _ = model.predict(obs, deterministic=True)  # type: ignore[arg-type]
            obs, rewards, dones, _ = venv.step(actions)
            total += np.where(running, rewards, 0.0)
            running &= ~dones
        returns.extend(total[: min(n_envs, episodes - start)].tolist())
    return np.asarray(returns, dtype=np.float64)


class EvalCallback(BaseCallback):
    """Evaluates every ``every`` timesteps during ``learn`` and hands each result on.

    ``next_at`` (the next evaluation's timestep) is part of a run's checkpoint.
    """

    def __init__(
        self,
        evaluate: Callable[[], NDArray[np.float64]],
        every: int,
        on_result: Callable[[int, NDArray[np.float64]], None],
        on_steps: Callable[[int], None] | None = None,
    ) -> None:
        """Call ``evaluate()`` at each multiple of ``every`` timesteps, then
        ``on_result(timesteps, returns)``; ``on_steps(n)`` after every vectorized step."""
        super().__init__(verbose=0)
        self.evaluate = evaluate
        self.every = every
        self.on_result = on_result
        self.on_steps = on_steps
        self.next_at = every

    def _on_step(self) -> bool:
        if self.on_steps is not None:
            self.on_steps(self.training_env.num_envs)
        while self.num_timesteps >= self.next_at:
            self.on_result(self.next_at, self.evaluate())
            self.next_at += self.every
        return True

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps."""
        return {"next_at": self.next_at}
