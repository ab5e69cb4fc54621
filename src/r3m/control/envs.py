"""Environments: any gymnasium id with a Box action space, PyBullet ids registered on demand.

PyBullet's HalfCheetahBulletEnv-v0, AntBulletEnv-v0 and HopperBulletEnv-v0 (the paper's
tasks) come from ``pybullet-envs-gymnasium``, whose import registers them; MuJoCo's
HalfCheetah-v5, Ant-v5 and Hopper-v5 come with ``gymnasium[mujoco]``.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import gymnasium as gym
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from r3m.console import MuJoCoWarning, filter_known_warnings
from r3m.errors import InputError

__all__ = [
    "PAPER_ENVS",
    "MuJoCoWarning",
    "check_env_id",
    "check_segment_length",
    "make_vec_env",
    "route_mujoco_warnings",
]

PAPER_ENVS = ("HalfCheetahBulletEnv-v0", "AntBulletEnv-v0", "HopperBulletEnv-v0")
"""The paper's PyBullet tasks."""

_EXAMPLES = "HalfCheetah-v5, Ant-v5, Hopper-v5, " + ", ".join(PAPER_ENVS)


def _mujoco_warning(message: str) -> None:
    warnings.warn(message, MuJoCoWarning, stacklevel=2)


@functools.cache
def route_mujoco_warnings() -> None:
    """Send MuJoCo's warnings through Python's ``warnings`` as :class:`MuJoCoWarning` (the
    known ones filtered by :func:`r3m.console.filter_known_warnings`) instead of its default
    handler, which prints them and appends them to ``MUJOCO_LOG.TXT`` in the current folder,
    outside any run folder."""
    filter_known_warnings()
    try:
        import mujoco
    except ImportError:  # PyBullet-only installs
        return
    mujoco.set_mju_user_warning(_mujoco_warning)


def _register_pybullet(env_id: str) -> None:
    if "Bullet" in env_id:
        try:
            import pybullet_envs_gymnasium  # noqa: F401  (import registers the ids)
        except ImportError as err:  # pragma: no cover - the control extra has it
            raise InputError(
                f"environment {env_id!r} needs pybullet-envs-gymnasium ({err})"
            ) from None


def _check_registered(env_id: str) -> None:
    route_mujoco_warnings()
    _register_pybullet(env_id)
    try:
        gym.spec(env_id)
    except gym.error.Error:
        raise InputError(f"unknown environment {env_id!r}; e.g. {_EXAMPLES}") from None


def _check_action_space(env_id: str, space: gym.Space[Any]) -> None:
    if not isinstance(space, gym.spaces.Box):
        raise InputError(
            f"environment {env_id!r} has a {type(space).__name__} action space; "
            "r3m control needs a Box (continuous) action space"
        )


def check_env_id(env_id: str) -> None:
    """Validate that ``env_id`` is a registered gymnasium id with a Box action space.

    Raises:
        ValueError: ``unknown environment 'X'`` (with examples) or ``... has a Discrete
            action space; r3m control needs a Box (continuous) action space``.
    """
    _check_registered(env_id)
    env = gym.make(env_id)
    try:
        _check_action_space(env_id, env.action_space)
    finally:
        env.close()


def check_segment_length(env_id: str, length: int) -> None:
    """Refuse segments longer than the environment's episodes (no pair could be cut).

    Raises:
        InputError: naming the length and the episode limit.
    """
    limit = gym.spec(env_id).max_episode_steps
    if limit is not None and length > limit:
        raise InputError(
            f"segment_length {length} is longer than an episode of {env_id} "
            f"({limit} steps); choose 1 to {limit}"
        )


def make_vec_env(env_id: str, n_envs: int, seed: int) -> VecEnv:
    """A seeded ``DummyVecEnv`` of ``n_envs`` copies of ``env_id``, validated as in
    :func:`check_env_id` on the environments it builds (no extra instance).

    DummyVecEnv, not SubprocVecEnv: on 2 cores the processes cost more than they save.
    """
    if n_envs < 1:
        raise InputError(f"n_envs must be >= 1, got {n_envs}")
    _check_registered(env_id)
    venv = DummyVecEnv([lambda: gym.make(env_id) for _ in range(n_envs)])
    try:
        _check_action_space(env_id, venv.action_space)
    except InputError:
        venv.close()
        raise
    venv.seed(seed)
    venv.action_space.seed(seed)
    return venv
