"""Fixed trajectory pools for ``r3m bench``: per-step features and true rewards of policies of
graded quality, split into train / validation / test by trajectory, cached by content hash.

A pool is generated once from its :class:`PoolConfig` and is deterministic given it:

- ``env`` a MuJoCo id (``HalfCheetah-v5``, ``Hopper-v5``, ...): a uniform-random policy and
  snapshots of PPO (the paper's PPO settings) trained on the true reward, taken after each
  budget of ``budgets``; each policy rolls out ``steps`` steps of stochastic episodes.
- ``env = "linear"``: a synthetic pool whose true per-step reward is a fixed linear function
  of ``dim`` Gaussian features; built in milliseconds, it serves the tests and ``--quick``.
- ``env = "text"``: the fixed pairs of the preference file ``data`` (the HH harmless file, or
  any file ``r3m data check`` reads) with the audit's encoder features of each side
  (``encoder``, MiniLM by default; the same cache). Each pair is a "trajectory" of two steps,
  chosen then rejected, with true rewards 1 and 0: the file's own label is the true order
  (itself noisy: HH's labels are crowd judgements), so only noise that flips labels applies.

Features of a step are the observation followed by the action. The cache folder
``<cache>/<key>`` (``key`` hashes the config) holds ``pool.npz`` (plain arrays, read with
``allow_pickle=False``) and ``pool.json`` (the config, sizes, generation time and the
SHA-256 of ``pool.npz``, written last): a torn or altered pool is detected and rebuilt.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from r3m.config import check_positive_ints, check_seed
from r3m.console import show_progress
from r3m.control.config import ControlConfig
from r3m.control.segments import Segments, cut_segments
from r3m.data import DataError, load_pairs, load_records
from r3m.errors import InputError
from r3m.runs import (
    atomic_write_bytes,
    atomic_write_json,
    claim_output,
    default_cache_dir,
    file_sha256,
    read_json,
    to_jsonable,
)
from r3m.seeding import generator, pool_policy_seed, pool_split_seed

__all__ = ["Pool", "PoolConfig", "default_cache", "load_pool", "pool_folder", "pool_summary"]

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class PoolConfig:
    """What a pool holds; its hash names the cache folder."""

    env: str = "HalfCheetah-v5"
    """A Gymnasium id with a Box action space, or 'linear' (synthetic, for tests)."""
    budgets: tuple[int, ...] = (20_000, 60_000, 200_000)
    """PPO timesteps on the true reward after which a policy snapshot rolls out (besides a
    uniform-random policy); ignored for 'linear'."""
    steps: int = 4000
    """Steps each policy rolls out, in episodes of at most ``max_steps`` (the last one is
    cut at the total)."""
    max_steps: int = 1000
    """Steps an episode is cut at."""
    dim: int = 8
    """Feature size of the 'linear' pool (ignored otherwise)."""
    data: str = ""
    """The preference file of the 'text' pool (ignored otherwise)."""
    encoder: str = "minilm"
    """The audit's encoder for the 'text' pool: minilm, smollm2@20, ... (ignored otherwise)."""
    precision: str = "auto"
    """The 'text' pool encoder's arithmetic, as ``r3m audit --precision`` (auto: bfloat16
    where the CPU runs it natively); resolved once here, so the pool's key names the
    arithmetic its features came from (ignored otherwise)."""
    seed: int = 0
    """Seeds PPO, the rollouts and the split."""

    def __post_init__(self) -> None:
        if not isinstance(self.env, str) or not self.env:
            raise InputError(f"pool env must be a Gymnasium id or 'linear', got {self.env!r}")
        check_positive_ints(self, ("steps", "max_steps", "dim"))
        check_seed(self)
        budgets = tuple(self.budgets)
        if any(isinstance(b, bool) or not isinstance(b, int) or b < 1 for b in budgets):
            raise InputError(f"pool budgets must be positive integers, got {self.budgets!r}")
        if list(budgets) != sorted(set(budgets)):
            raise InputError(f"pool budgets must increase strictly, got {self.budgets!r}")
        object.__setattr__(self, "budgets", budgets)
        if self.env == "text":
            if not self.data:
                raise InputError("text pool: data must name a preference source (text:DATA)")
            try:
                sha = load_records(self.data).sha256()[0]
            except DataError as err:
                raise InputError(f"text pool: data must be preference data ({err})") from None
            object.__setattr__(self, "_data_sha256", sha)  # what identity() names it by
            from r3m.audit.features import resolve_precision  # lazy: tqdm

            object.__setattr__(self, "precision", resolve_precision(self.precision))
        elif self.env != "linear":
            from r3m.control.envs import check_env_id  # lazy: gymnasium

            check_env_id(self.env)

    def identity(self) -> dict[str, Any]:
        """What the pool's content depends on: the config, a text pool's data by its
        content (SHA-256 of a file's bytes, else of its records) rather than its name."""
        identity = to_jsonable(self)
        assert isinstance(identity, dict)
        identity["data"] = getattr(self, "_data_sha256", "")
        if self.env != "text":  # only a text pool's features depend on it
            del identity["precision"]
        return identity

    def key(self) -> str:
        """12 hex digits of the SHA-256 of :meth:`identity` as canonical JSON."""
        text = json.dumps(self.identity(), sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]


@dataclass(frozen=True)
class Pool:
    """Trajectories of a pool: steps concatenated, trajectory ``i`` at
    ``starts[i]:starts[i + 1]``."""

    config: PoolConfig
    """What was generated."""
    features: NDArray[np.float32]
    """``(steps, d)`` observation + action of each step."""
    rewards: NDArray[np.float64]
    """``(steps,)`` true reward of each step."""
    starts: NDArray[np.int64]
    """``(trajectories + 1,)`` offsets."""
    policy: NDArray[np.int64]
    """``(trajectories,)`` index of the policy that rolled it out (0 = random)."""
    split: NDArray[np.int64]
    """``(trajectories,)`` 0 train, 1 validation, 2 test."""

    @property
    def fixed_pairs(self) -> bool:
        """Whether the pool holds fixed pairs (a text pool) rather than trajectories."""
        return self.config.env == "text"

    def pair_segments(self, split: str) -> tuple[Segments, Segments]:
        """A text pool's pairs of ``split``: (chosen, rejected) as one-step segments."""
        code = SPLITS.index(split)
        starts = self.starts[:-1][self.split == code]
        d = self.features.shape[1]
        return (
            Segments(self.features[starts].reshape(-1, 1, d), self.rewards[starts].reshape(-1, 1)),
            Segments(
                self.features[starts + 1].reshape(-1, 1, d), self.rewards[starts + 1].reshape(-1, 1)
            ),
        )

    def runs(self, split: str) -> list[tuple[NDArray[np.float32], NDArray[np.float64]]]:
        """The ``(features, rewards)`` of every trajectory of ``split``."""
        code = SPLITS.index(split)
        return [
            (self.features[a:b], self.rewards[a:b])
            for a, b, s in zip(self.starts[:-1], self.starts[1:], self.split, strict=True)
            if s == code
        ]

    def segments(self, split: str, length: int, rng: np.random.Generator) -> Segments:
        """Segments of ``length`` steps cut from the trajectories of ``split``."""
        return cut_segments(self.runs(split), length, rng)


def default_cache() -> Path:
    """``pools`` in r3m's cache (:func:`r3m.runs.default_cache_dir`)."""
    return default_cache_dir() / "pools"


def _split(policy: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.int64]:
    """Each policy's trajectories dealt to train / val / test in the ratio 3 : 1 : 1
    (shuffled within the policy), so every split sees every quality level."""
    split = np.zeros(policy.shape, np.int64)
    pattern = np.array([0, 1, 2, 0, 0])
    for p in np.unique(policy):
        index = np.flatnonzero(policy == p)
        split[rng.permutation(index)] = pattern[np.arange(index.size) % pattern.size]
    return split


def _linear(
    config: PoolConfig,
) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float64]], list[int]]:
    rng = generator(config.seed)
    weights = rng.standard_normal(config.dim)
    feats, rewards = [], []
    for start in range(0, config.steps, config.max_steps):
        length = min(config.max_steps, config.steps - start)
        x = rng.standard_normal((length, config.dim)).astype(np.float32)
        feats.append(x)
        rewards.append(x.astype(np.float64) @ weights)
    return feats, rewards, [0] * len(feats)


def _rollouts(
    env: Any, act: Any, total: int, max_steps: int, seed: int
) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float64]]]:
    feats, rewards = [], []
    collected, episode = 0, 0
    while collected < total:
        obs, _ = env.reset(seed=seed + episode)
        episode += 1
        steps, values = [], []
        for _ in range(min(max_steps, total - collected)):
            action = act(obs)
            steps.append(np.concatenate([obs, action]).astype(np.float32))
            obs, reward, terminated, truncated, _ = env.step(action)
            values.append(float(reward))
            if terminated or truncated:
                break
        feats.append(np.stack(steps))
        rewards.append(np.asarray(values, np.float64))
        collected += len(values)
    return feats, rewards


def _mujoco(
    config: PoolConfig, progress: bool
) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float64]], list[int]]:
    import torch  # lazy: torch

    from r3m.control.envs import route_mujoco_warnings  # lazy: gymnasium

    route_mujoco_warnings()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # PPO's small MLPs: one thread is faster, and pools build in parallel
    try:
        return _mujoco_rollouts(config, progress)
    finally:
        torch.set_num_threads(threads)


def _mujoco_rollouts(
    config: PoolConfig, progress: bool
) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float64]], list[int]]:
    import gymnasium as gym  # lazy: gymnasium
    from tqdm.auto import tqdm  # lazy: tqdm

    from r3m.control.envs import make_vec_env  # lazy: gymnasium
    from r3m.control.loop import build_ppo  # lazy: torch

    env = gym.make(config.env)
    env.action_space.seed(config.seed)
    feats, rewards = _rollouts(
        env, lambda _: env.action_space.sample(), config.steps, config.max_steps, config.seed
    )
    policies = [0] * len(feats)
    control = ControlConfig(env_id=config.env, seed=config.seed, oracle=True)
    venv = make_vec_env(config.env, control.ppo.n_envs, config.seed)
    ppo = build_ppo(control, venv)
    done = 0
    bar = tqdm(total=config.budgets[-1], desc=f"pool {config.env}", unit="step",
               disable=not show_progress(progress), leave=False)  # fmt: skip
    for index, budget in enumerate(config.budgets, start=1):
        ppo.learn(total_timesteps=budget - done, reset_num_timesteps=False)
        bar.update(budget - done)
        done = budget

        def act(obs: NDArray[np.floating]) -> NDArray[np.floating]:
            action, _ = ppo.predict(obs, deterministic=False)
            space: Any = env.action_space
            clipped: NDArray[np.floating] = np.clip(action, space.low, space.high)
            return clipped

        first = pool_policy_seed(config.seed, index)
        f, r = _rollouts(env, act, config.steps, config.max_steps, first)
        feats += f
        rewards += r
        policies += [index] * len(f)
    bar.close()
    venv.close()
    env.close()
    return feats, rewards, policies


def _text(
    config: PoolConfig,
) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float64]], list[int]]:
    from r3m.audit.features import encoder_for, pair_features  # lazy: tqdm

    pairs = load_pairs(config.data)
    cache = default_cache_dir()
    encoder = encoder_for(config.encoder, cache, cache / "models", config.precision)
    chosen, rejected = pair_features(pairs, encoder)
    feats = [np.stack([c, r]).astype(np.float32) for c, r in zip(chosen, rejected, strict=True)]
    return feats, [np.array([1.0, 0.0])] * len(feats), [0] * len(feats)


def _generate(config: PoolConfig, progress: bool) -> dict[str, NDArray[Any]]:
    if config.env == "text":
        feats, rewards, policies = _text(config)
    elif config.env == "linear":
        feats, rewards, policies = _linear(config)
    else:
        feats, rewards, policies = _mujoco(config, progress)
    policy = np.asarray(policies, np.int64)
    lengths = np.array([len(r) for r in rewards], np.int64)
    return {
        "features": np.concatenate(feats).astype(np.float32),
        "rewards": np.concatenate(rewards).astype(np.float64),
        "starts": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "policy": policy,
        "split": _split(policy, generator(pool_split_seed(config.seed))),
    }


def _read(folder: Path, config: PoolConfig) -> Pool | None:
    """The cached pool, or None when it is missing or of another config; a torn, altered or
    malformed one is also None, with one line on stderr saying why it is rebuilt."""
    meta_path, data_path = folder / "pool.json", folder / "pool.npz"
    if not meta_path.is_file() or not data_path.is_file():
        return None
    try:
        meta = read_json(meta_path, "pool")
        if not isinstance(meta, dict):
            raise ValueError("pool.json is not a JSON object")
        if meta.get("identity", meta.get("config")) != config.identity():
            return None
        if meta.get("sha256") != file_sha256(data_path):
            raise ValueError("pool.npz does not match the sha256 in pool.json")
        with np.load(data_path, allow_pickle=False) as data:
            arrays = {
                name: data[name] for name in ("features", "rewards", "starts", "policy", "split")
            }
        _check_pool(arrays)
    except (InputError, OSError, ValueError, KeyError) as err:
        print(f"r3m: ignoring the cached pool {folder} ({err}); it is rebuilt", file=sys.stderr)
        return None
    return Pool(config, **arrays)


def _check_pool(arrays: dict[str, NDArray[Any]]) -> None:
    """Raise ValueError unless ``arrays`` form a pool: finite float features and rewards of
    one row a step, trajectory offsets rising from 0 to the step count, one policy and one
    split (0, 1 or 2) a trajectory."""
    features, rewards, starts = arrays["features"], arrays["rewards"], arrays["starts"]
    policy, split = arrays["policy"], arrays["split"]
    if features.ndim != 2 or features.dtype.kind != "f" or features.shape[0] == 0:
        raise ValueError("'features' is not a non-empty float matrix")
    if rewards.shape != (features.shape[0],) or rewards.dtype.kind != "f":
        raise ValueError("'rewards' is not one float a step")
    if not (np.isfinite(features).all() and np.isfinite(rewards).all()):
        raise ValueError("NaN or infinite features or rewards")
    for name, values in (("starts", starts), ("policy", policy), ("split", split)):
        if values.ndim != 1 or values.dtype.kind not in "iu":
            raise ValueError(f"{name!r} is not a vector of integers")
    if len(starts) < 2 or starts[0] != 0 or starts[-1] != len(rewards):
        raise ValueError("'starts' does not run from 0 to the step count")
    if (np.diff(starts) <= 0).any() or not len(policy) == len(split) == len(starts) - 1:
        raise ValueError("'starts', 'policy' and 'split' do not describe the same trajectories")
    if not np.isin(split, (0, 1, 2)).all():
        raise ValueError("'split' holds codes other than 0, 1, 2")


def pool_folder(config: PoolConfig, cache: str | os.PathLike[str] | None = None) -> Path:
    """The cache folder of ``config``'s pool: ``<cache>/<env>-<key>``."""
    root = Path(cache) if cache is not None else default_cache()
    return root / f"{config.env.replace('/', '_')}-{config.key()}"


def load_pool(
    config: PoolConfig, cache: str | os.PathLike[str] | None = None, progress: bool = False
) -> Pool:
    """The pool of ``config`` from the cache, generated (and cached) when missing or bad.

    Raises:
        InputError: an env the pool cannot roll out, or a cache folder r3m did not make.
    """
    target = pool_folder(config, cache)
    pool = _read(target, config)
    if pool is not None:
        return pool
    claim_output(target, "bench-pool", writes=("pool.npz", "pool.json"), cache=True)
    start = time.perf_counter()
    arrays = _generate(config, progress)
    missing = [name for code, name in enumerate(SPLITS) if not (arrays["split"] == code).any()]
    if missing:
        raise InputError(
            f"pool {config.env}: {arrays['policy'].size} trajectories leave no {missing[0]} "
            f"trajectory; raise steps ({config.steps}) to at least 3 episodes of max_steps "
            f"({config.max_steps})"
        )
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    atomic_write_bytes(target / "pool.npz", buffer.getvalue())
    atomic_write_json(
        target / "pool.json",
        {
            "config": dataclasses.asdict(config),
            "identity": config.identity(),
            "steps": int(arrays["features"].shape[0]),
            "trajectories": int(arrays["policy"].size),
            "feature_dim": int(arrays["features"].shape[1]),
            "seconds": round(time.perf_counter() - start, 1),
            "bytes": len(buffer.getvalue()),
            "sha256": file_sha256(target / "pool.npz"),
        },
    )
    return Pool(config, **arrays)


def pool_summary(pool: Pool, cache: str | os.PathLike[str] | None = None) -> str:
    """One line: the pool's folder, steps, trajectories by split, size and generation time."""
    folder = pool_folder(pool.config, cache)
    meta = read_json(folder / "pool.json", "pool")
    splits = ", ".join(
        f"{name} {int((pool.split == code).sum())}" for code, name in enumerate(SPLITS)
    )
    return (
        f"{pool.config.env}: {folder} | {meta['steps']} steps, {meta['trajectories']} "
        f"trajectories ({splits}), feature dim {meta['feature_dim']}, "
        f"{meta['bytes'] / 1e6:.1f} MB, generated in {meta['seconds']} s"
    )
