"""Control building blocks: env validation, the reward wrapper, segments and labels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from r3m.control.envs import check_env_id, make_vec_env
from r3m.control.segments import cut_segments, label_pairs, sample_pair_indices
from r3m.control.wrapper import LearnedRewardVecEnv, TransitionBuffer, step_features
from r3m.data import PairStore
from r3m.noise import Rational, Stochastic
from r3m.reward import RewardMLP, RewardTrainer, RewardTrainerConfig, pair_margins

ENV = "Pendulum-v1"  # Box actions, no simulator extra, fast


def test_env_validation() -> None:
    check_env_id(ENV)
    with pytest.raises(ValueError, match=r"unknown environment 'NoSuchEnv-v0'; e\.g\. HalfCheetah"):
        check_env_id("NoSuchEnv-v0")
    with pytest.raises(ValueError, match="Discrete action space; r3m control needs a Box"):
        check_env_id("CartPole-v1")
    with pytest.raises(ValueError, match="Discrete action space; r3m control needs a Box"):
        make_vec_env("CartPole-v1", n_envs=2, seed=0)
    with pytest.raises(ValueError, match="unknown environment 'NoSuchEnv-v0'"):
        make_vec_env("NoSuchEnv-v0", n_envs=2, seed=0)


def test_wrapper_replaces_reward_and_keeps_true_one() -> None:
    venv = make_vec_env(ENV, n_envs=3, seed=0)
    seen: list[np.ndarray] = []

    def reward_fn(features: np.ndarray) -> np.ndarray:
        seen.append(features)
        return features[:, 0] * 0 + 7.0  # a constant learned reward

    wrapped = LearnedRewardVecEnv(venv, reward_fn)
    obs = wrapped.reset()
    reference = make_vec_env(ENV, n_envs=3, seed=0)
    reference.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = rng.uniform(-2, 2, size=(3, 1)).astype(np.float32)
        _, true_rewards, _, _ = reference.step(actions)
        next_obs, rewards, _, infos = wrapped.step(actions)
        np.testing.assert_array_equal(rewards, np.full(3, 7.0, np.float32))
        np.testing.assert_allclose([i["true_reward"] for i in infos], true_rewards, rtol=1e-6)
        # the reward is scored on (s_t, a_t), all environments in one batch
        np.testing.assert_allclose(seen[-1], step_features(obs, actions))
        obs = next_obs
    assert len(wrapped.buffer) == 15


def test_buffer_splits_runs_at_episode_ends() -> None:
    buffer = TransitionBuffer(n_envs=2)
    for t in range(6):
        buffer.add(np.full((2, 3), t, np.float32), np.array([t, 10 + t]), np.array([t == 2, False]))
    runs = buffer.drain()
    lengths = sorted(len(r) for _, r in runs)
    assert lengths == [3, 3, 6]
    assert len(buffer) == 0


def test_segments_stay_inside_runs_and_labels_use_true_rewards() -> None:
    rng = np.random.default_rng(1)
    # runs whose step features encode (run, step) so we can check contiguity
    runs = []
    for run in range(4):
        steps = np.stack([np.full(2, run * 100 + t, np.float32) for t in range(23)])
        runs.append((steps, rng.normal(size=23)))
    segments = cut_segments(runs, 5, rng)
    assert len(segments) == 4 * 4
    codes = segments.features[:, :, 0]
    assert np.all(np.diff(codes, axis=1) == 1)  # consecutive steps
    assert np.all(codes[:, 0] // 100 == codes[:, -1] // 100)  # one run each
    pairs = sample_pair_indices(len(segments), 200, rng)
    assert np.all(pairs[:, 0] != pairs[:, 1])
    store = PairStore((5, 2))
    ids = label_pairs(segments, 300, Rational(), store, rng)
    assert len(ids) == 300 and not store.corrupted.any()
    # rational labels agree with the true returns of the stored sides
    code_to_reward = {
        int(c): r for (steps, rew) in runs for c, r in zip(steps[:, 0], rew, strict=True)
    }

    def true_return(side: np.ndarray) -> np.ndarray:
        return np.array([[code_to_reward[int(c)] for c in seg[:, 0]] for seg in side]).sum(1)

    np.testing.assert_array_equal(
        store.labels, (true_return(store.first) > true_return(store.second)) * 1.0
    )


def test_reward_learned_from_env_pairs_correlates_with_true_reward() -> None:
    rng = np.random.default_rng(2)
    torch.manual_seed(2)
    venv = LearnedRewardVecEnv(make_vec_env(ENV, n_envs=2, seed=2), lambda f: np.zeros(len(f)))
    venv.reset()
    for _ in range(600):
        venv.step(rng.uniform(-2, 2, size=(2, 1)).astype(np.float32))
    segments = cut_segments(venv.buffer.drain(), 1, rng)
    order = rng.permutation(len(segments))
    train, test = segments.take(order[:900]), segments.take(order[900:])
    store = PairStore((1, 4))
    label_pairs(train, 2000, Stochastic(1.0), store, rng)
    model = RewardMLP(4)
    features = torch.from_numpy(test.features[:, 0])
    truth = test.true_rewards[:, 0]

    def correlation() -> float:
        with torch.no_grad():
            predicted = model(features).numpy()
        return float(np.corrcoef(predicted, truth)[0, 1])

    before = correlation()
    RewardTrainer(model, RewardTrainerConfig(loss="r3m", lam=0.7, epochs=5, lr=5e-3)).train(
        store, rng
    )
    after = correlation()
    assert after > 0.8 and after > before + 0.3
    assert pair_margins(
        model, torch.from_numpy(store.first[:2]), torch.from_numpy(store.second[:2])
    ).shape == (2,)
